# ---
# jupyter:
#   jupytext:
#     formats: ipynb,text//py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 08 · The method on dm_control's own tasks
#
# Every number so far is on LIBERO-mini, a suite this course wrote for itself, with a Cartesian gantry and a
# suction cup. This notebook runs the same method, unchanged in kind, on tasks nobody here designed:
# dm_control's manipulation suite, with a Kinova Jaco arm, a three-finger hand, Duplo bricks and rewards written
# by dm_control's authors.
#
# **You will learn**
# 1. the three `dmc` tasks, their rewards, and how success is defined from a reward;
# 2. what changes for a real arm: 9-D joint-velocity actions, more views (dm_control's front and side views, one on the hand), a three-finger grasp;
# 3. how a scripted expert solves them from privileged state (inverse kinematics, velocity tracking);
# 4. how the policy trained on its demonstrations does, with intervals and episode returns;
# 5. how to watch a rollout, as a video and in 3D.
#
# **Time:** about 20 s (fast mode: one evaluation episode instead of four; tables come from `data/results/`). **Needs:** notebook 05's pipeline (collect, datasets) and notebooks 06-07 (train, evaluate).
#
# **In the paper:** the method is shown on LIBERO only. The `libero` package cannot run here (it downloads its
# scene assets at run time), so dm_control's suite is the course's second, independent benchmark. The code:
# `tsmask_lite/envs/dmc.py`, `tsmask_lite/envs/__init__.py` (`interface`), `configs/dmc_policy.json`.

# %%
import html
import json
from pathlib import Path

from tsmask_lite.utils.runtime import configure_rendering, fast_mode, seed_everything

MUJOCO_GL = configure_rendering()       # before dm_control is imported
FAST = fast_mode()                      # TSMASK_FAST=1: one evaluation episode; the tables are read from data/results
seed_everything(0)

import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import HTML, display
from matplotlib import animation

from tsmask_lite.course.exercises import check_first_success
from tsmask_lite.course.viz import CYCLE
from tsmask_lite.envs import LIBERO_MINI, interface, list_tasks, make
from tsmask_lite.envs.dmc import SUCCESS_REWARD, SUCCESS_STEPS
from tsmask_lite.pipeline.collect import record_episode
from tsmask_lite.pipeline.evaluate import paired_comparison, run_episodes, save_rollout
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.pipeline.viewer import export_html
from tsmask_lite.tokenizer import ActionNormalizer, UniformActionTokenizer

SHIPPED = Path("../data/checkpoints/dmc/policy.safetensors")
RESULTS = Path("../data/results")
CACHE = Path("../data/cache/nb08")
TASKS = list_tasks("dmc")
print(f"MUJOCO_GL={MUJOCO_GL}, fast mode: {FAST}, tasks: {TASKS}")

# %% [markdown]
# ## Step 1 · Three tasks, three cameras, a real arm
#
# `dmc/reach_site`: bring the hand to a red target sphere. `dmc/lift_brick`: lift a Duplo brick. `dmc/place_brick`:
# put the brick on the one standing on a pedestal. Each is dm_control's own `*_vision` task, built by its own
# constructor: the arena, the arm, the props, the `front_close` camera and the reward are dm_control's, and the
# reward is passed through unchanged. The course adds dm_control's own `left_close` camera: from the front alone,
# reach's floating target looks the same nearer and higher as farther and lower; from the side, depth is the
# image's horizontal axis. A third camera rides on the hand (`wrist`): it shows where the brick lies relative to
# the fingers, what a grasp must correct. The suite's default is the two fixed views; the shipped recipe records
# all three (`configs/dmc_policy.json`).
# The course adds an instruction per task, a `proprio` vector, and a success test (Step 2).
#
# What a policy sees and does differs from LIBERO-mini: a property of the suite, `envs.interface(name)`,
# which collection, training and evaluation read.

# %%
VIEWS = (*interface(TASKS[0]).cameras, "wrist")                    # the suite's two, and the hand's
fig, axes = plt.subplots(3, 3, figsize=(10, 9.6))
for column, name in enumerate(TASKS):
    env = make(name, seed=1, image_size=80, cameras=list(VIEWS))
    first = env.reset().observation
    for row, view in enumerate(VIEWS):
        axes[row, column].imshow(first[view])
        axes[row, column].set_title(f"{name}, {view}" + (f"\n\"{env.task.instruction}\"" if row == 0 else ""),
                                    fontsize=8)
        axes[row, column].set_axis_off()
plt.show()
spec = env.action_spec()
for label, suite in [("LIBERO-mini", LIBERO_MINI), ("dmc", interface(TASKS[0]))]:
    print(f"{label:>12}: cameras {suite.cameras}, {suite.action_dim}-D actions, {suite.image_size} px by default")
print("dmc action bounds:", spec.minimum.round(2).tolist(), "to", spec.maximum.round(2).tolist())
assert spec.shape == (9,) and interface(TASKS[0]).cameras == ("front", "left")      # the default; recipes may add wrist

# %% [markdown]
# The action is dm_control's: six arm joint velocities (rad/s, at most 0.63 or 0.84) and three finger
# velocities (closing at +5), every 0.04 s, for 10 s (250 steps). There is no end-effector command: to move the
# hand 1 cm to the left, every joint of the arm moves. The policy uses the three cameras at 80 x 80, rendered,
# not resized: the lite VLM's encoder needs a side that is a multiple of 16 (three stride-2 convolutions, then a
# 2 x 2 grid of cells), and 84 is not.
#
# ## Step 2 · From a reward to success
#
# dm_control gives a reward in [0, 1] at every step and no success test. The course defines one:
# **the reward at least 0.9 for 10 consecutive steps**, at which the episode ends (as LIBERO-mini's end on
# success). For `place_brick` that means the brick held within 5 cm of its target on the pedestal. Beside the
# success rate the course reports the *episode return*, the sum of the rewards.
# It is not dm_control's 250-step return: a successful episode ends early.
#
# Below, one demonstration each of reach and lift (the expert of Step 3, with DART noise `noise=0.1`) and the
# reward at every step. The reward reads the state, so the
# recorded states are replayed in a fresh environment of the same layout. Each curve ends where success is declared: the tenth step in a row at 0.9 or more.

# %%
recorded = {}
for name in TASKS[:2]:
    env = make(name, seed=0, image_size=80)
    recorded[name] = record_episode(env, name, seed=7, noise=0.1, post_success_steps=0)   # layout 7; stop at success
fig, ax = plt.subplots(figsize=(8, 3))
for k, (name, episode) in enumerate(recorded.items()):
    env = make(name, seed=0, image_size=80)
    env.random_state.seed(7)                          # the same layout 7: the target's position is drawn at reset
    env.reset()
    rewards = []
    for qpos in episode["qpos"][1:]:                  # replay the recorded states; the reward reads the state
        env.physics.data.qpos[:] = qpos
        env.physics.forward()
        rewards.append(env.task.get_reward(env.physics))
    ax.plot(rewards, color=CYCLE[k], label=name)
ax.axhline(SUCCESS_REWARD, color="grey", ls="--", lw=1, label=f"{SUCCESS_REWARD}: success after {SUCCESS_STEPS} steps")
ax.set_xlabel("control step (0.04 s)"); ax.set_ylabel("dm_control's reward"); ax.legend(fontsize=8)
plt.show()
for name, episode in recorded.items():
    print(f"{name}: {len(episode['actions'])} steps, success {bool(episode['success'])}")
assert all(bool(e["success"]) for e in recorded.values())

# %% [markdown]
# ## Step 3 · The expert: inverse kinematics, then velocities
#
# The demonstrations come from a scripted expert that reads the state (where the brick is): a *privileged*
# expert, which the policy never sees. Each step it asks `dm_control.utils.inverse_kinematics` for joint angles
# that put the pinch site (between the fingers) at a goal at most 5 cm away (for lift and place also with the
# hand pointing down and turned to the brick; reach sets no orientation), and commands the arm's joint
# velocities towards that solution. With $q_t$ the arm's six joint angles now and $q^\star_t$ the solution, the
# action $a_t$ is
#
# $$v_t = k\,(q^\star_t - q_t), \qquad a_t = \frac{v_t}{\max\big(1,\ \max_j v_{t,j} / \ell_j\big)}, \qquad k = 8\ \mathrm{s}^{-1},$$
#
# where $\ell_j$ is joint $j$'s velocity limit on the side $v_{t,j}$ points to (the actuator's upper bound if
# $v_{t,j} > 0$, its lower bound if not, so the ratio is positive). The whole vector is scaled into the
# actuators' range, so the hand keeps its direction when one joint is at its speed limit.
#
# The phases: above the brick, down, close the fingers, then lift, or carry and lower onto the pedestal, open.
# Until the grasp the fingers are held half closed: an open Jaco hand's fingertips reach about 9 cm from the pinch site.
# A brick looks the same turned half a turn, so of the two wrist turns that grasp it the expert takes the nearer
# one: an expert's choice that no image shows would be a coin flip in its demonstrations.
# Demonstrations add DART noise to the six arm joint velocities (never to the fingers) and record the clean
# command, so the data show recoveries.

# %%
check = json.loads((RESULTS / "dmc_expert_check.json").read_text())
print("command:", check["command"])
for name, row in check["tasks"].items():
    print(f"{name:>16}: {100 * row['success_rate']:5.1f}% of {row['episodes']} layouts, {row['mean_steps']:.0f} steps")
assert set(check["tasks"]) == set(TASKS) and all(r["episodes"] >= 100 for r in check["tasks"].values())

# %% [markdown]
# Placing is the hard one: with the hand open, a fingertip landed on the pedestal beside the brick on a quarter
# of the layouts, and the hand travels to the brick above the pedestal's height. The policy is trained on the
# successful demonstrations only.
#
# ## Step 4 · What the actions look like
#
# The same tokenizer quantises each normalised dimension into 256 bins, so a joint velocity comes back within
# half a bin of itself (notebook 01's bound). The lift demonstration's nine dimensions over time: the arm joints
# move together and smoothly, the fingers switch between open and closed, binary like LIBERO-mini's suction.

# %%
actions = recorded["dmc/lift_brick"]["actions"]
normalizer = ActionNormalizer.fit(actions, method="minmax")       # every action inside the range: no clipping
tokenizer = UniformActionTokenizer(256)
roundtrip = normalizer.unnormalize(tokenizer.decode(torch.from_numpy(tokenizer.encode(normalizer.normalize(actions)))).numpy())
fig, axes = plt.subplots(1, 2, figsize=(10, 3), sharex=True)
for j in range(6):
    axes[0].plot(actions[:, j], lw=1, label=f"joint {j + 1}")
axes[1].plot(actions[:, 6:], lw=1)
axes[0].set_title("arm joint velocities (rad/s)", fontsize=9); axes[1].set_title("finger velocities", fontsize=9)
axes[0].legend(fontsize=6, ncol=3)
for ax in axes:
    ax.set_xlabel("control step")
plt.show()
error = np.abs(roundtrip - actions).max(0)
bound = (normalizer.high - normalizer.low) / 512               # half a bin: (high - low) / 256 / 2
print("largest round-trip error per arm joint (rad/s):", error[:6].round(4), "\nhalf a bin:", bound[:6].round(4))
assert actions.shape[1] == 9 and (error <= bound + 1e-6).all()

# %% [markdown]
# ## Step 5 · Training, on a CPU
#
# The recipe is `configs/dmc_policy.json`: the LIBERO-mini recipe's model and loss (2D masks, $\lambda = 0.5$,
# layer-aligned Bridge Attention), with the three cameras, the suite's proprioception and actions, trained for
# 30,000 steps (LIBERO-mini's policy: 7,500). It trained executing 2 actions per chunk; validation layouts then
# chose 8. Training reads only $I$, so the header carries 8, and the setting it trained with.

# %%
policy, meta = TSMaskPolicy.load(SHIPPED)
training = meta["training"]
print(f"{training['steps']} steps of batch {training['config']['optim']['batch_size']} in "
      f"{training['wall_s'] / 60:.0f} min on {training['torch_threads']} threads, {training['train_episodes']} episodes")
print("cameras", policy.cameras, f"at {policy.image_size} px; chunk T x D = {policy.T} x {policy.normalizer.dim}")
print("decoding:", meta["decoding"], "| trained with:", meta["decoding_chosen_on_validation"]["trained_with"])
log = [json.loads(line) for line in (SHIPPED.parent / "train_log.jsonl").read_text().splitlines()]
fig, ax = plt.subplots(figsize=(6, 2.8))
ax.plot([r["step"] for r in log if "mask_loss" in r], [r["mask_loss"] for r in log if "mask_loss" in r], color=CYCLE[0])
ax.set_xlabel("step"); ax.set_ylabel("masked-token loss")
plt.show()
assert policy.cameras == ("front", "left", "wrist") and policy.normalizer.dim == 9

# %% [markdown]
# ## Step 6 · Success, with intervals and returns
#
# `python -m tsmask_lite.evaluate --checkpoint data/checkpoints/dmc/policy.safetensors` evaluates on held-out
# layouts, 50 per task; its table is read here beside the regression baseline's (`configs/dmc_regression.json`:
# same data and steps), on the same layouts, paired layout by layout.
#
# **What it shows.** Both policies pass the course's targets on reach (90%) and lift (70%), as point estimates
# (TS-Mask: one training seed); neither nears the expert on place (target 70%). Regression places more, unlike on
# LIBERO-mini. What mattered (RESULTS.md): joint velocities in `proprio` made both policies repeat their last
# command; the hand camera raised reach from two layouts in three to over 90%; longer training raised TS-Mask's
# lift from 36% (5,000 steps) to 58% (15,000) and 62% (30,000); at 30,000, executing 8 actions instead of 2 took
# it to 80% (at 15,000 it stayed at 58%).

# %%
tables = {"TS-Mask": json.loads((RESULTS / "dmc_table.json").read_text()),
          "regression": json.loads((RESULTS / "dmc_regression_table.json").read_text())}
for head, table in tables.items():
    print(f"{head}: {table['command']}")
print(f"{'task':>16} " + "".join(f"{head + ' success':>20} {'95% interval':>13} {'return':>7}" for head in tables))
for name in [*TASKS, "average"]:
    row = f"{name:>16} "
    for table in tables.values():
        rate = table["average_success"] if name == "average" else table["tasks"][name]
        lo, hi = table["intervals"][name]
        ret = "" if name == "average" else f"{table['mean_return'][name]:7.1f}"
        row += f"{100 * rate:19.1f}% {100 * lo:5.1f}-{100 * hi:5.1f}% {ret:>7}"
    print(row)
assert all(t["episodes_per_task"] >= 50 and set(t["tasks"]) == set(TASKS) for t in tables.values())
assert tables["TS-Mask"]["seed"] == tables["regression"]["seed"]            # the same held-out layouts
pair = paired_comparison(tables["regression"], tables["TS-Mask"])
print(f"layouts only regression solves: {pair['a_only']}, only TS-Mask: {pair['b_only']}, "
      f"exact McNemar p = {pair['p_value']:.3f}")
for head, table in tables.items():
    lift = [f["best_reward"] for f in table["failures"]["dmc/lift_brick"]]
    print(f"{head}: {sum(b <= 0.01 for b in lift)} of {len(lift)} lift failures never raise the brick")
assert pair["a_only"] + pair["b_only"] + pair["both"] + pair["neither"] == len(TASKS) * tables["TS-Mask"]["episodes_per_task"]

# %% [markdown]
# A few episodes here, on layouts of seed 123; one is kept for the next step.

# %%
here = run_episodes(policy, "dmc/reach_site", [123] if FAST else [123, 124, 125, 126], record=True,
                    generator=torch.Generator().manual_seed(0))
for result in here:
    print(f"layout {result['seed']}: success {result['success']}, {result['steps']} steps, "
          f"return {result['episode_return']:.1f}")
rollout_file = save_rollout(CACHE / "reach_site_rollout.npz", here[0])
assert all(0 < r["steps"] <= 250 for r in here)

# %% [markdown]
# ## Step 7 · A rollout, as a video and in 3D
#
# The three recorded cameras side by side, then the same episode replayed in 3D from its stored physics states, with the first chunk's predicted path of the
# pinch site: the joint velocities integrated for $T$ steps, then forward kinematics. The live viewer draws
# such a path at every step, as in notebook 07:
#
# ```python
# from tsmask_lite.pipeline.viewer import RolloutViewer
# viewer = RolloutViewer.from_policy("data/checkpoints/dmc/policy.safetensors", "dmc/lift_brick",
#                                    seeds=[1, 2], out="data/cache/live_dmc")
# print(viewer.url)      # http://127.0.0.1:8080 ; viewer.stop() when done
# ```

# %%
frames = np.concatenate([here[0][view] for view in policy.cameras], axis=2)     # front | left | wrist, per step
fig, ax = plt.subplots(figsize=(7.5, 2.6))
image = ax.imshow(frames[0])
ax.set_axis_off()
movie = animation.FuncAnimation(fig, lambda i: image.set_data(frames[i]) or [image], frames=range(len(frames)),
                                interval=80)
display(HTML(movie.to_jshtml()))
plt.close(fig)
page = export_html(rollout_file, CACHE / "reach_site_rollout.html", stride=2, paths=[here[0]["predicted_path"][0]])
display(HTML(f'<iframe srcdoc="{html.escape(page.read_text())}" width="100%" height="420"></iframe>'))
assert page.stat().st_size > 10_000

# %% [markdown]
# ## Exercise · Success from a reward
#
# Write `first_success(rewards)`: given one episode's rewards in order (the first may be `None`, as dm_env gives
# on reset), return the step, counted from 1, that completes the first run of 10 consecutive rewards of at
# least 0.9; `None` if there is none. A step below 0.9 starts the count again. The checker compares with
# `envs.dmc.SuccessTracker` on seven reward sequences.

# %%
# EXERCISE: first_success
def first_success(rewards):
    # YOUR CODE HERE: the step (from 1) completing 10 consecutive rewards >= 0.9, or None
    raise NotImplementedError


# %%
result = check_first_success(first_success)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message

# %% [markdown]
# ## Summary
#
# - The same collect, train, evaluate and viewer commands run on dm_control's own Jaco-arm tasks; what differs
#   (default cameras, action size, image size) is a property of the task suite, `envs.interface`; a recipe may
#   add cameras (the shipped one adds the wrist view).
# - Success is defined from dm_control's unchanged reward: at least 0.9 for 10 consecutive steps; the episode
#   return is reported beside it.
# - A privileged expert turns a pinch-site goal into joint velocities with inverse kinematics; both policies
#   trained on its demonstrations pass 90% on reach and 70% on lift, far below it on place (Step 6).
#
# **Next:** RESULTS.md holds every number of this notebook with its command; `docs/design.md` (section 5.1) the
# decisions.
