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
# # 05 · LIBERO-mini: the dm-control task suites, the experts and their demonstrations
#
# The paper reports LIBERO's four suites. This course mirrors them in miniature in `dm_control.composer`: a
# table, a Cartesian gantry robot with a suction cup, coloured cubes, a bin and a plate, a fixed **front**
# camera and a **wrist** camera, and one instruction per episode. (Built on dm-control's `composer`, it is not
# dm_control's own Jaco-arm manipulation suite, the `dmc/` tasks of notebook 08.)
#
# **You will learn**
# 1. the four suites (`spatial`, `object`, `goal`, `long`), three tasks each, seen from both cameras;
# 2. the observation and action interface a policy gets (64 x 64 images, proprioception, 4-D actions);
# 3. how the scripted experts solve the tasks, and how DART-style demonstrations (noise injected while the expert
#    acts, Step 4) are recorded;
# 4. what the demonstration data look like: action distributions, episode lengths, the tokenizer's error on real
#    actions, and how many $T = 8$ chunks run past an episode end;
# 5. how to replay any episode in 3D in the browser (viser).
#
# **Time:** about 31 s in full, 18 s in fast mode. **Needs:** notebook 00's rendering check and the tokenizer of 01.
#
# **In the paper** (Sec. "Experiment Setup"): LIBERO's four suites "cover object-centric understanding,
# goal-conditioned generalization, spatial reasoning, and long-horizon manipulation"; here, spatial relations,
# object identity, goals in one layout, and two-stage tasks. The code: `tsmask_lite/envs/`,
# `tsmask_lite/pipeline/collect.py`, `tsmask_lite/pipeline/data.py`, `tsmask_lite/pipeline/viewer.py`.

# %%
import html
from pathlib import Path

from tsmask_lite.utils.runtime import configure_rendering, fast_mode, seed_everything

MUJOCO_GL = configure_rendering()       # before dm_control is imported
FAST = fast_mode()                      # TSMASK_FAST=1: shorter rollouts, fewer frames, same steps
seed_everything(0)

import matplotlib.pyplot as plt
import numpy as np
from IPython.display import HTML, display
from matplotlib import animation

from tsmask_lite.course.exercises import check_stage_done
from tsmask_lite.course.viz import CYCLE
from tsmask_lite.envs import SUITES, list_tasks, make
from tsmask_lite.envs.experts import ScriptedExpert
from tsmask_lite.envs.tasks import ACTION_DIM, MAX_STEP
from tsmask_lite.pipeline.data import DemonstrationDataset
from tsmask_lite.tokenizer import UniformActionTokenizer

SAMPLE = Path("../data/sample")         # 12 shipped demonstrations, one per task
print(f"MUJOCO_GL={MUJOCO_GL}, fast mode: {FAST}, {sum(len(list_tasks(s)) for s in SUITES)} LIBERO-mini tasks")

# %% [markdown]
# ## Step 1 · Every task, from both cameras
#
# Each suite changes one thing. **spatial**: three identical yellow cubes; the instruction picks one by where
# it lies. **object**: red, green and blue cubes; the instruction names which goes in the bin. **goal**: the same
# objects, different goals (the plate, stacking). **long**: two stages in one instruction. Layouts are random
# per episode (the seed fixes them).

# %%
fig, axes = plt.subplots(4, 6, figsize=(13, 9.2))
for row, suite in enumerate(SUITES):
    for k, name in enumerate(list_tasks(suite)):
        env = make(name, seed=1, image_size=96)
        obs = env.reset().observation
        for c, camera in enumerate(("front", "wrist")):
            ax = axes[row, 2 * k + c]
            ax.imshow(obs[camera])
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_title(name.split("/")[1].replace("_", " "), fontsize=8, loc="left")
        axes[row, 2 * k].set_ylabel(suite if k == 0 else "", fontsize=10)
fig.suptitle("The 12 LIBERO-mini tasks: front camera (left) and wrist camera (right) of each", fontsize=11)
fig.tight_layout()
plt.show()

assert [len(list_tasks(s)) for s in SUITES] == [3, 3, 3, 3]
assert obs["front"].shape == (96, 96, 3) and obs["front"].dtype == np.uint8

# %% [markdown]
# ## Step 2 · What a policy sees and does
#
# Observations: `front` and `wrist` images (64 x 64 RGB by default), `proprio` = the end-effector position and the
# suction state. Actions: 4 numbers in $[-1, 1]$: the end-effector's move $(dx, dy, dz)$, scaled by
# `MAX_STEP` = 2 cm per control step (0.05 s), and the suction command (on when $> 0$). A NaN action is an
# error, not a silent jump.

# %%
env = make("object/red_cube_in_bin", seed=0)
timestep = env.reset()
print("instruction:", env.task.instruction)
for key, value in timestep.observation.items():
    print(f"{key:>8}: shape {value.shape}, dtype {value.dtype}")
print("action spec:", env.action_spec().shape, "in", (env.action_spec().minimum[0], env.action_spec().maximum[0]),
      f"| {MAX_STEP * 100:.0f} cm per step at |action| = 1, control step {env.control_timestep()} s")
try:
    env.step(np.array([0.0, np.nan, 0.0, 0.0]))
except ValueError as exc:
    print("NaN action:", exc)
assert env.action_spec().shape == (ACTION_DIM,) and timestep.observation["proprio"].shape == (4,)

# %% [markdown]
# ## Step 3 · An expert rollout
#
# Each task has a scripted expert: above the cube, down until the pad touches, suction on, lift, above the goal,
# down, release, up; the waypoints are recomputed from the physics state at every step, so a cube that slips is
# approached again. The experts' success over 100 layouts per task is measured by
# `python -m tsmask_lite.collect --expert-check --episodes-per-task 100 --seed 0 --json data/results/expert_check.json`
# (table in RESULTS.md). Here one long-suite episode, as a video.

# %%
env = make("long/red_in_bin_then_blue_on_plate", seed=0, image_size=96)
env.random_state.seed(3)
timestep = env.reset()
expert = ScriptedExpert(env.task, np.random.default_rng(3))
frames = [np.concatenate([timestep.observation["front"], timestep.observation["wrist"]], axis=1)]
while not timestep.last():
    timestep = env.step(expert.act(env.physics))
    frames.append(np.concatenate([timestep.observation["front"], timestep.observation["wrist"]], axis=1))
stride = 6 if FAST else 2
fig, ax = plt.subplots(figsize=(6, 3.2))
image = ax.imshow(frames[0])
ax.set_axis_off()
ax.set_title(env.task.instruction, fontsize=9)
movie = animation.FuncAnimation(fig, lambda i: image.set_data(frames[i]) or [image], frames=range(0, len(frames), stride), interval=100)
display(HTML(movie.to_jshtml()))
plt.close(fig)
print(f"{len(frames) - 1} steps ({(len(frames) - 1) * env.control_timestep():.1f} s of robot time), success: {env.task.success(env.physics)}")
assert env.task.success(env.physics)

# %% [markdown]
# ## Exercise · When is a stage done?
#
# The episode above ended the moment `env.task.success(env.physics)` became true: success is a predicate on the
# physics state, every stage of the task done at the same time (so a second stage may not undo the first). Write
# the predicate of one stage, `stage_done(cube, goal, place, suction_on)`. `cube` is the centre of the stage's cube
# (metres, world frame); `goal` is the centre it should have (`task.place_position`: resting on the bin floor, on the
# plate, or on top of another cube); `place` is `"bin"`, `"plate"` or the colour of the cube to stack on; `suction_on`
# says whether the suction cup is on. With $(d_x, d_y, d_z)$ = cube $-$ goal and the sizes of `tsmask_lite.envs.props`:
#
# - never while the suction is on: a cube still held is not placed;
# - bin: $|d_x|$ and $|d_y|$ below `BIN_HALF - BIN_WALL - CUBE_HALF / 2` (inside the walls, with room to spare), and
#   the cube's centre less than one cube height, `2 * CUBE_HALF`, above its goal;
# - plate: the horizontal distance $\sqrt{d_x^2 + d_y^2}$ below `PLATE_RADIUS` and $|d_z| < 1$ cm;
# - on a cube: $|d_x|$ and $|d_y|$ below `CUBE_HALF` and $|d_z| < 1$ cm.
#
# Return True or False. The checker places cubes in a real LIBERO-mini scene (inside, on a wall, above, beside,
# still held) and compares your answer with the task's own `stage_done`.

# %%
# EXERCISE: stage_done
from tsmask_lite.envs.props import BIN_HALF, BIN_WALL, CUBE_HALF, PLATE_RADIUS

print(f"CUBE_HALF {CUBE_HALF} m, BIN_HALF {BIN_HALF} m, BIN_WALL {BIN_WALL} m, PLATE_RADIUS {PLATE_RADIUS} m")


def stage_done(cube, goal, place, suction_on):
    # YOUR CODE HERE: the rules above; cube and goal are numpy arrays (x, y, z) in metres
    raise NotImplementedError


# %%
result = check_stage_done(stage_done)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message

# %% [markdown]
# ## Step 4 · The demonstrations
#
# `python -m tsmask_lite.collect --out DIR --episodes-per-task N --seed S` records demonstrations, one atomic file
# per episode, resuming if interrupted, plus a manifest with the normalisation statistics. They are
# **DART-style**: the robot executes the expert's action plus noise (on the motion dimensions only, never on the
# suction), and the file records the expert's clean action, so the data contain small errors and their corrections, with correct labels. The course ships one
# episode per task in `data/sample/`; the full set goes to the git-ignored `data/cache/`.

# %%
ds = DemonstrationDataset(SAMPLE, T=8, only_successful=False)
actions = np.concatenate([ep["actions"] for ep in ds.episodes])
lengths = {str(ep["task"]): len(ep["actions"]) for ep in ds.episodes}
names = ["dx", "dy", "dz", "suction"]
fig, axes = plt.subplots(1, 5, figsize=(14, 2.8))
for d in range(4):
    axes[d].hist(actions[:, d], bins=41, color=CYCLE[d])
    axes[d].set_title(f"action {names[d]}", fontsize=9)
    axes[d].set_xlabel("value (clean expert label)")
axes[0].set_ylabel("steps")
axes[4].barh(range(len(lengths)), list(lengths.values()), color=CYCLE[5])
axes[4].set_yticks(range(len(lengths)), [n.split("/")[1][:22] for n in lengths], fontsize=6)
axes[4].set_xlabel("episode length (steps)")
fig.tight_layout()
plt.show()

success = [bool(ep["success"]) for ep in ds.episodes]
print(f"{len(ds.episodes)} episodes, {len(actions)} steps, {sum(success)} successful under the DART noise; "
      f"{len(ds)} training windows")
print("normaliser:", ds.normalizer.to_dict())
assert np.abs(actions).max() <= 1 and len(ds) == len(actions)

# %% [markdown]
# The tokenizer of notebook 01 on these real actions (after normalisation: each dimension's 1st to 99th percentile
# maps to [-1, 1], and values outside that range are clipped), and how many training windows run
# past an episode end, where the chunk is padded with the last action and the loss is masked by `valid`:

# %%
tok = UniformActionTokenizer(256)
normalized = ds.normalizer.normalize(actions.astype(np.float32))
error = np.abs(tok.decode(tok.encode(normalized)) - normalized)
inside = (actions >= ds.normalizer.low) & (actions <= ds.normalizer.high)
raw_error = np.abs(ds.normalizer.unnormalize(tok.decode(tok.encode(normalized)).astype(np.float64)) - actions)
crossing = ds.chunks_crossing_end()
item = ds[len(ds.episodes[0]["actions"]) - 3]
print(f"normalised round-trip error: max {error.max():.5f} (bound 1/256 = {1 / 256:.5f})")
print(f"in metres per step (dx, dy, dz), inside the fitted range: max {raw_error[:, :3][inside[:, :3]].max() * MAX_STEP * 1000:.3f} mm")
print(f"windows crossing an episode end: {crossing:.1%}; e.g. 3 steps before the end, valid = {item['valid'].tolist()}")
assert error.max() <= 1 / 256
assert item["valid"].tolist() == [True] * 3 + [False] * 5

# %% [markdown]
# ## Step 5 · Replay in 3D
#
# Every episode file stores the physics state of each step, so the viewer replays it exactly. In a notebook, a
# static replay is embedded (viser's scene serializer: a self-contained page, about 1 MB); from a terminal,
# one line opens the live viewer on 127.0.0.1 with a timeline, play/pause, speed, an episode picker, the
# instruction, the success flag and both camera images:
#
# ```python
# from tsmask_lite.pipeline.viewer import RolloutViewer
# viewer = RolloutViewer(sorted(Path("../data/sample/episodes").glob("*.npz")))   # open viewer.url; viewer.stop() when done
# ```

# %%
from tsmask_lite.pipeline.viewer import export_html

episode = SAMPLE / "episodes" / "long__red_in_bin_then_blue_on_plate__0000.npz"
replay = export_html(episode, Path("../data/cache/replay_long.html"), stride=6 if FAST else 2)
page = replay.read_text()
display(HTML(f'<iframe srcdoc="{html.escape(page)}" width="800" height="450" style="border:0"></iframe>'))
print(f"wrote {replay} ({replay.stat().st_size / 1e6:.1f} MB)")
assert replay.stat().st_size > 100_000 and "__VISER_EMBED_DATA__" in page

# %% [markdown]
# ## Summary
#
# - LIBERO-mini: 4 suites x 3 tasks in dm-control, random layouts, success predicates on the physics state,
#   64 x 64 front and wrist cameras, 4-D end-effector actions.
# - Scripted experts solve every task; DART-style demonstrations record clean labels under executed noise.
# - Each window is an observation and the next $T = 8$ normalised actions, padded past the episode end with a
#   validity mask; the tokenizer's error on real actions stays within $1/256$.
# - Any episode replays in 3D in the browser.
#
# **Next:** 06 · train the TS-Mask policy on these demonstrations.
