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
# # 07 · Evaluate the policy, compare with the paper, and watch it in 3D
#
# The last step: measure the policy's success honestly, set it beside the paper, and watch it.
#
# **You will learn**
# 1. how `python -m tsmask_lite.evaluate` measures success, and what a 95% interval and a paired test add;
# 2. Table I (success per suite) beside the paper's, and the three action heads with success beside latency;
# 3. why offline action error does not predict success;
# 4. the ablations (Tables III and IV, and the bridge) as paired differences;
# 5. how ReMask refines one chunk, seen in the 3D viewer, and what went wrong in the failures.
#
# **Time:** about 3.6 min in full; 06 and 07 take about 28 s together in fast mode (two tasks, one episode
# each; the tables are read from `data/results/`). **Needs:** notebook 06's shipped checkpoint and its *header* (the settings
# stored in the checkpoint file beside the weights: decoding iterations $I$, sampling temperature, how many
# actions to execute per chunk), notebook 05's tasks and notebook 04's ReMask.
#
# **Terms.** A *layout* is one random placement of the cubes, drawn from an episode seed. *Held-out* layouts use
# seeds the demonstrations never used. The *validation set* is 10 layouts per task from seed 1000 and the
# *weak-task set* 20 layouts of each of the five weakest tasks, also seed 1000: every setting was chosen on these
# two. Table I uses seed 0 (50 layouts per task) and chose nothing.
#
# **In the paper** (Sec. "Results and Analysis", Table I; Sec. "Ablation Study", Tables III, IV): 95.7% average success on LIBERO with a 0.5B
# backbone; 2D masks beat 1D, most on Long (91.6 against 85.0); $\lambda = 0.5$ beats 0 and 1 on Spatial
# (95.4 against 90.8 and 91.5).

# %%
import html
import json
from pathlib import Path

from tsmask_lite.utils.runtime import configure_rendering, fast_mode, seed_everything

MUJOCO_GL = configure_rendering()       # before dm_control is imported
FAST = fast_mode()                      # TSMASK_FAST=1: two tasks, one episode each; the tables are read from data/results
seed_everything(0)

import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import HTML, display
from matplotlib import animation

from tsmask_lite.course.exercises import check_mcnemar, check_wilson
from tsmask_lite.course.viz import CYCLE
from tsmask_lite.decoding import remask_decode, remask_passes
from tsmask_lite.envs import SUITES, list_tasks
from tsmask_lite.pipeline.data import DemonstrationDataset, load_episode
from tsmask_lite.pipeline.evaluate import (
    chunk_path,
    describe,
    diagnose,
    evaluate,
    failure_kind,
    paired_comparison,
    run_episodes,
)
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.pipeline.viewer import export_html

SHIPPED = Path("../data/checkpoints/policy/tsmask_policy.safetensors")
RESULTS = Path("../data/results")
CACHE = Path("../data/cache/nb07")
PAPER_TABLE_I = {"spatial": 95.4, "object": 99.4, "goal": 96.2, "long": 91.6, "average": 95.7}
print(f"MUJOCO_GL={MUJOCO_GL}, fast mode: {FAST}")

# %% [markdown]
# ## Step 1 · Evaluate the shipped policy here
#
# `evaluate` runs the policy on held-out layouts of each task, several episodes side by side sharing one batched
# decode per chunk. Here a few; Step 2 reads the full run.

# %%
tasks = ["object/red_cube_in_bin", "long/red_in_bin_then_blue_on_plate"] if FAST else [t for s in SUITES for t in list_tasks(s)]
episodes = 1 if FAST else 5
here = evaluate(SHIPPED, tasks, episodes, seed=123, parallel=episodes, rollouts=CACHE / "rollouts", progress=False)
for name, rate in here["tasks"].items():
    print(f"{name:>42}: {rate:.2f} ({here['mean_steps'][name]:.0f} steps on average)")
print(f"average {here['average_success']:.2f} over {here['episodes']} episodes in {here['wall_s']:.0f} s")
assert set(here["tasks"]) == set(tasks) and here["episodes"] == len(tasks) * episodes
assert all(0 <= r <= 1 for r in here["tasks"].values())

# %% [markdown]
# ## Step 2 · Table I at course scale
#
# A success rate from $n$ episodes is a binomial estimate, so each comes with a 95% Wilson interval (you write it
# in the exercise). With 150 episodes per suite the intervals are still up to 10 points wide.
#
# **What it shows.** 96.2% on average: every spatial and object episode, fewer on goal and long (mostly
# stacking failures). The paper used a 0.5B pretrained backbone; ours has 607k parameters trained from
# scratch on two CPU cores: a sanity check at small scale, not a reproduction.
#
# Two runs on the *same* layouts are compared layout by layout (`paired_comparison`, an exact McNemar test):
# only the layouts one run solved and the other did not say which is better; the printout compares decoding
# settings of the seed-0 weights. The last lines are five training seeds of the recipe (validation chose seed 4
# to ship): a policy you retrain lands anywhere in that spread.

# %%
table1 = json.loads((RESULTS / "table1.json").read_text())
print("command:", table1["command"])
rows = [*SUITES, "average"]
ours = [table1["suites"][s] for s in SUITES] + [table1["average_success"]]
intervals = [table1["intervals"][s] for s in SUITES] + [table1["intervals"]["average"]]
print(f"{'':>10} {'course':>8} {'95% interval':>16} {'paper':>7}")
for name, rate, (lo, hi) in zip(rows, ours, intervals):
    print(f"{name:>10} {100 * rate:7.1f}% {100 * lo:7.1f}-{100 * hi:5.1f}% {PAPER_TABLE_I[name]:6.1f}%")
seed0 = json.loads((RESULTS / "replicates" / "seed0" / "table1.json").read_text())
for name, label in [("shipped_decoding/temperature_2.0_execute_4_table1.json", "execute 4, temperature 2.0"),
                    ("shipped_decoding/temperature_1.6_execute_4_table1.json", "execute 4, temperature 1.6")]:
    paired = paired_comparison(seed0, json.loads((RESULTS / name).read_text()))   # the same 600 layouts
    print(f"seed 0, header against {label}: layouts solved only with the header {paired['a_only']}, "
          f"only with the other {paired['b_only']}, exact McNemar p = {paired['p_value']:.3f}")
replicates = json.loads((RESULTS / "replicates.json").read_text())
seeds = [run for run in replicates["runs"] if run["replicate"]]
for key in ("average_success", "long_success"):
    print(f"{key} over {len(seeds)} training seeds of {replicates['recipe']}:",
          ", ".join(f"{100 * run[key]:.1f}%" for run in seeds))
shipped = next(run for run in seeds if run["name"] == replicates["chosen"])
assert len(seeds) == replicates["replicates"] >= 5 and shipped["average_success"] == table1["average_success"]

x = np.arange(len(rows))
fig, ax = plt.subplots(figsize=(8, 3.6))
err = np.array([[r - lo, hi - r] for r, (lo, hi) in zip(ours, intervals)]).T * 100
ax.bar(x - 0.2, np.array(ours) * 100, 0.4, yerr=err, capsize=3, color=CYCLE[0], label="TS-Mask-lite, LIBERO-mini")
ax.bar(x + 0.2, [PAPER_TABLE_I[r] for r in rows], 0.4, color=CYCLE[1], label="paper, LIBERO")
ax.set_xticks(x, rows); ax.set_ylabel("success rate (%)"); ax.set_ylim(0, 120)
ax.set_title(f"Table I analogue: {table1['episodes_per_task']} episodes per task, 95% intervals")
ax.legend(fontsize=8, loc="upper center", ncol=2)              # above the bars, clear of them
plt.show()
assert table1["episodes_per_task"] >= 50 and len(table1["tasks"]) == 12
assert abs(table1["average_success"] - np.mean(list(table1["tasks"].values()))) < 1e-9

# %% [markdown]
# ## Step 3 · Three action heads behind one VLM
#
# An autoregressive head (OpenVLA) predicts one token per pass, a regression head (OpenVLA-OFT) the continuous
# chunk in one pass, discrete diffusion the whole $T \times D$ grid in a few parallel passes. Here all three sit
# behind the same lite VLM, trained with the shipped recipe, each as its family does it: the regression head's
# suction is a binary logit executed by its sign, and each head's decoding and execution length were chosen on
# validation (the L1-only row at the binary head's). All rows are seed-0 runs on the same 600 layouts (TS-Mask
# 93.5%; Step 2's seed 4: 96.2%).
#
# **What it shows.**
# - *TS-Mask leads* both baselines, layout by layout: the paper's ordering.
# - *Executing the whole chunk rescues regression*: re-planning every step or two it hovers over the goal
#   without releasing; executing all 8 actions, as OpenVLA-OFT does, it solves most layouts.
# - *So does the binary gripper*: `regression_l1`, plain L1 on the suction too, never releases.
# - *Sampling matters*: greedy TS-Mask rarely releases.
# - *Offline error does not predict success*: `regression_l1` has the lowest held-out action error.
# - *Cost*: regression is cheapest, autoregressive dearest.

# %%
table = json.loads((RESULTS / "heads.json").read_text())           # python -m tsmask_lite.experiments.heads_table
heads, paired = table["heads"], table["paired"]
offline = json.loads((RESULTS / "heads/shipped_recipe/offline_mae.json").read_text())["checkpoints"]
T, D = 8, 4                                                         # the chunk: 8 steps of 4 action dimensions
passes = {"tsmask": remask_passes(T * D, 8), "autoregressive": T * D, "regression": 1}
print(f"every row: {table['data']}, {table['steps']} steps of training; {heads['tsmask']['episodes']} Table I episodes")
print(f"{'row':>15} {'average':>8} " + " ".join(f"{s:>8}" for s in SUITES)
      + "  execute  ms/chunk  passes  train step  offline MAE  paired with tsmask (layouts only it / only tsmask solved)")
for name, head in heads.items():
    versus = paired.get(f"{name}-tsmask")
    mae = offline.get(head["checkpoint"], {}).get("val_mae", float("nan"))
    print(f"{name:>15} {100 * head['average_success']:7.1f}% " + " ".join(f"{100 * head['suites'][s]:7.1f}%" for s in SUITES)
          + f"  {head['decoding']['execute']:7d}  {head['latency_ms']:8.1f}  {passes[head['head']]:6d}  "
          + f"{head['train_step_ms']:7.0f} ms  {mae:11.3f}  "
          + (f"{100 * versus['average_success']:+.1f} points ({versus['a_only']} / {versus['b_only']})" if versus else "reference"))

fig, (left, right) = plt.subplots(1, 2, figsize=(13, 3.4), gridspec_kw={"width_ratios": [3, 1.3]})
x, width = np.arange(len(SUITES) + 1), 0.8 / len(heads)
for k, (name, head) in enumerate(heads.items()):
    rates = [head["suites"][s] for s in SUITES] + [head["average_success"]]
    spans = [head["intervals"][s] for s in SUITES] + [head["intervals"]["average"]]
    err = np.array([[r - lo, hi - r] for r, (lo, hi) in zip(rates, spans)]).T * 100
    left.bar(x + (k - (len(heads) - 1) / 2) * width, np.array(rates) * 100, width, yerr=err, capsize=2,
             color=CYCLE[k], label=name)
left.set_xticks(x, [*SUITES, "average"]); left.set_ylabel("success rate (%)"); left.set_ylim(0, 125)
left.legend(fontsize=7, ncol=len(heads), loc="upper center"); left.set_title("success on Table I's 600 layouts, 95% intervals", fontsize=9)
right.bar(list(heads), [h["latency_ms"] for h in heads.values()], color=CYCLE[:len(heads)])
right.set_ylabel("ms per chunk, one thread"); right.set_title("latency at each row's decoding", fontsize=9)
right.tick_params(axis="x", labelsize=7, rotation=20)
plt.tight_layout()
plt.show()
assert {h["episodes"] for h in heads.values()} == {600} and table["steps"] == 7500
assert {h["head"] for h in heads.values()} == {"tsmask", "regression", "autoregressive"}
assert all(p["average_success"] < 0 for p in paired.values())                   # TS-Mask leads every row
mae = {name: offline[heads[name]["checkpoint"]]["val_mae"] for name in ("tsmask", "regression", "regression_l1")}
assert mae["regression"] < mae["tsmask"] and min(mae, key=mae.get) == "regression_l1"   # ...though not offline
assert heads["regression_l1"]["average_success"] < heads["regression"]["average_success"]

# %% [markdown]
# ## Step 4 · The ablations as paired differences
#
# Each variant is trained at a reduced budget for 3 seeds and scored by the action error on held-out
# demonstrations (RESULTS.md, "Ablations"): after Step 3, read these as "which variant predicts the expert
# better", not "which succeeds more". The seed-to-seed spread is larger than most differences, so the chart
# plots each variant's error minus the reference's, seed by seed, with a 95% t-interval; one that excludes 0 is
# a resolved difference.
#
# **What it shows.** 1D masks are worse than 2D for every seed, not resolved; 1D at a matched masked fraction
# nearly closes the gap. The step unroll ($\lambda$ = 0.5 or 1) is resolved better than none, as in the paper;
# 0.5 and 1 are not told apart. Last-layer-only conditioning is resolved worse, by very little.

# %%
ablations = {name: json.loads((RESULTS / f"ablation_{name}.json").read_text())
             for name in ("masks", "unroll", "bridge", "targets")}
labels, means, spans, points = [], [], [], []
for name, table in ablations.items():
    print(f"{name}: {table['command']}")
    for variant, d in table["paired"].items():
        labels.append(f"{variant} − {d['minus']}")
        means.append(d["mean"]); spans.append(d["interval"]); points.append(d["differences"])
        print(f"  {labels[-1]:>28}: {d['mean']:+.4f} [{d['interval'][0]:+.4f}, {d['interval'][1]:+.4f}] "
              f"({'resolved' if d['interval'][0] > 0 or d['interval'][1] < 0 else 'not resolved'})")
fig, ax = plt.subplots(figsize=(7, 3))
y = np.arange(len(labels))[::-1]
ax.errorbar(means, y, xerr=np.array([[m - lo, hi - m] for m, (lo, hi) in zip(means, spans)]).T, fmt="o", capsize=4,
            color=CYCLE[0], label="mean, 95% t-interval")
for yi, seeds in zip(y, points):
    ax.plot(seeds, [yi] * len(seeds), "x", color=CYCLE[1], label="one seed" if yi == y[0] else None)
ax.axvline(0, color="grey", lw=1)
ax.set_yticks(y, labels, fontsize=8); ax.set_xlabel("difference in held-out action MAE (< 0: the variant is better)")
ax.set_title("Tables III, IV, the bridge and the targets: paired differences over 3 seeds", fontsize=9); ax.legend(fontsize=7)
plt.tight_layout()
plt.show()
for table in ablations.values():
    assert len(table["seeds"]) >= 3 and all(len(rows) == len(table["seeds"]) for rows in table["runs"].values())
    assert set(table["paired"]) == set(table["variants"]) - {next(iter(table["variants"]))}

# %% [markdown]
# **In the paper's metric.** Table III by closed-loop success (one training budget; 50 layouts per long task, 20
# per other task), one value per training seed. Paired over three seeds, 1D at the same r loses 9 points on long
# (lower on every seed, not resolved) and 1D at the matched fraction gains 6: the masked fraction helps, not the
# 2D pattern.

# %%
closed = json.loads((RESULTS / "ablations_closed_loop.json").read_text())
PAPER_TABLE_III = {"2d": (95.7, 91.6), "1d": (93.3, 85.0)}       # average and long, LIBERO
print(f"{closed['command']}\nbudget: {closed['budget']['steps']} steps of batch {closed['budget']['batch_size']}")
print(f"{'variant':>11} {'seeds':>6} {'average (%)':>12} {'long (%)':>12} {'paper average, long':>21}")
for variant, v in closed["variants"].items():
    paper = "{:.1f}, {:.1f}".format(*PAPER_TABLE_III[variant]) if variant in PAPER_TABLE_III else "-"
    per_seed = {key: ", ".join(f"{100 * x:.1f}" for x in v[key]) for key in ("average_success", "long_success")}
    print(f"{variant:>11} {str(v['seeds']):>6} {per_seed['average_success']:>12} {per_seed['long_success']:>12} "
          f"{paper:>21}")
assert all(len(v["average_success"]) == len(v["seeds"]) >= 1 for v in closed["variants"].values())

# %% [markdown]
# ## Step 5 · A rollout, and its predicted chunks in 3D
#
# The rollout recorded in Step 1, from the front and wrist cameras. The live viewer (one line in a terminal)
# replays it in 3D and draws at every step the chunk the policy predicted as the end effector's path:
#
# ```python
# from tsmask_lite.pipeline.viewer import RolloutViewer
# viewer = RolloutViewer.from_policy("data/checkpoints/policy/tsmask_policy.safetensors",
#                                    "long/red_in_bin_then_blue_on_plate", seeds=[1, 2], out="data/cache/live")
# print(viewer.url)      # http://127.0.0.1:8080 ; viewer.stop() when done
# ```

# %%
rollout_file = sorted((CACHE / "rollouts").glob("long__*.npz"))[0]
rollout = load_episode(rollout_file)
frames = np.concatenate([rollout["front"], rollout["wrist"]], axis=2)
stride = 8 if FAST else 2
fig, ax = plt.subplots(figsize=(6, 3.2))
image = ax.imshow(frames[0])
ax.set_axis_off()
ax.set_title(f"{rollout['instruction']}  ({'success' if bool(rollout['success']) else 'failure'})", fontsize=8)
movie = animation.FuncAnimation(fig, lambda i: image.set_data(frames[i]) or [image], frames=range(0, len(frames), stride),
                                interval=100)
display(HTML(movie.to_jshtml()))
plt.close(fig)
print(f"{len(frames)} steps; predicted paths stored per step: {rollout['predicted_path'].shape}")
assert rollout["predicted_path"].shape == (len(frames), 9, 3)


# %% [markdown]
# ## Step 6 · ReMask refining one chunk
#
# On step 20 of a red-cube demonstration (the expert starts to lift the cube), the policy decodes a chunk in
# $I = 8$ iterations. After iteration $i$ the kept tokens are fixed and the rest are the current arg-max
# guesses; each grid gives an end-effector path, drawn beside the expert's (black) and in the 3D scene below.
# With the count $m_i = \lceil \gamma(i/I)\,|\Omega_i| \rceil$ and $\gamma(1/8) = 0.98$, nothing is kept after the
# first iteration, so the second sees the same grid: `remask_decode` reuses its logits and a chunk costs 7 passes.
# The printout adds a greedy decode of the same observation.

# %%
policy, _ = TSMaskPolicy.load(SHIPPED)
sample = DemonstrationDataset("../data/sample", T=8)
episode = [i for i, ep in enumerate(sample.episodes) if str(ep["task"]).startswith("object/red")][0]
frame = int(np.flatnonzero(sample.episode_of == episode)[0]) + 20
obs = sample.batch([frame])
model = policy.model
condition = model.expert.condition(model.backbone(obs))
with torch.no_grad():
    tokens, history = remask_decode(lambda tokens, mask: model.expert(tokens, condition), 1, 8, 4, policy.num_iters,
                                    mask_id=model.mask_id, greedy=False,
                                    temperature=policy.temperature, generator=torch.Generator().manual_seed(0),
                                    return_history=True)
    greedy_tokens = model.decode(obs, num_iters=policy.num_iters, greedy=True)
tcp = sample.frames["proprio"][frame][:3]
paths = [chunk_path(tcp, policy.tokens_to_actions(torch.where(step.mask, step.argmax, step.tokens))[0])
         for step in history]
expert_actions = sample.normalizer.unnormalize(obs["actions"][0].numpy())
expert_path = chunk_path(tcp, expert_actions)

fig = plt.figure(figsize=(11, 4))
ax = fig.add_subplot(1, 2, 1, projection="3d")
for k, path in enumerate(paths):
    ax.plot(*path.T, color=plt.cm.viridis(k / max(1, len(paths) - 1)), label=f"after iteration {k + 1}")
ax.plot(*expert_path.T, color="black", lw=2, ls="--", label="expert")
points = np.concatenate(paths + [expert_path])
centre, half = points.mean(0), max(0.02, float(np.ptp(points, axis=0).max()) / 2)   # one scale on all axes
ax.set_xlim(centre[0] - half, centre[0] + half); ax.set_ylim(centre[1] - half, centre[1] + half)
ax.set_zlim(centre[2] - half, centre[2] + half)
ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)"); ax.set_zlabel("z (m)")
ax.set_title("Predicted end-effector path per ReMask iteration", fontsize=9)
ax.legend(fontsize=6, loc="upper left")
ax2 = fig.add_subplot(1, 2, 2)
ax2.plot(range(1, len(history) + 1), [int(step.mask.sum()) for step in history], "o-", color=CYCLE[1])
ax2.set_xlabel("iteration i"); ax2.set_ylabel("tokens still masked"); ax2.set_title("Masked tokens after each iteration")
plt.tight_layout()
plt.show()

episode_file = sample.root / sample.entries[episode]["file"]
replay = export_html(episode_file, CACHE / "remask_paths.html", stride=4, paths=paths + [expert_path], stop=frame + 1)
page = replay.read_text()
display(HTML(f'<iframe srcdoc="{html.escape(page)}" width="800" height="420" style="border:0"></iframe>'))
error = [np.abs(p - expert_path).mean() for p in paths]
print("mean distance to the expert's path after each iteration (mm):", np.round(np.array(error) * 1000, 1))
n = policy.execute
np.set_printoptions(precision=2, suppress=True)
print(f"first {n} actions (dx, dy, dz, suction), expert:\n{expert_actions[:n]}")
print(f"sampled (the policy's decoding):\n{policy.tokens_to_actions(tokens)[0][:n]}")
print(f"greedy (arg-max):\n{policy.tokens_to_actions(greedy_tokens)[0][:n]}")
assert int(history[-1].mask.sum()) == 0 and (tokens < model.mask_id).all(), "the last iteration fills every token"
assert "__VISER_EMBED_DATA__" in page


# %% [markdown]
# ## Step 7 · Failure cases
#
# `evaluate` diagnoses every failed episode from the physics state at its end: per stage, whether it was done,
# whether its cube was ever lifted and where it ended, and whether another cube was moved. Below they are
# tallied by the first stage not done, and a few are run again. Most leave the right cube off its goal, or put
# the second stage's cube where the first's went: a single-frame policy must read its stage from the scene.

# %%
kinds = {}
for task, listed in table1["failures"].items():
    for failure in listed:
        kinds.setdefault(task, {}).setdefault(failure_kind(failure), []).append(failure["other_cubes_moved"] != [])
print("what went wrong in the full evaluation (count; of which a cube no stage names was moved too):")
for task, counts in kinds.items():
    for kind, moved in sorted(counts.items(), key=lambda kv: -len(kv[1])):
        print(f"  {task:>38}  {len(moved):2d} ({sum(moved):2d})  {kind}")
assert sum(len(m) for c in kinds.values() for m in c.values()) == sum(len(s) for s in table1["failed_seeds"].values())

failures = sorted(((table1["tasks"][t], t, s) for t, seeds in table1["failed_seeds"].items() for s in seeds[:1]))
failures = failures[:1 if FAST else 4]
print(f"{sum(len(s) for s in table1['failed_seeds'].values())} failed episodes in the full evaluation")
for _, task, seed in failures:
    result = run_episodes(policy, task, [seed], record=True, generator=torch.Generator().manual_seed(seed))[0]
    text = describe(diagnose(task, seed, result["qpos"]))
    frames = result["front"][np.linspace(0, len(result["front"]) - 1, 4).astype(int)]
    fig, axes = plt.subplots(1, 4, figsize=(9, 2.6))
    for ax, f in zip(axes, frames):
        ax.imshow(f); ax.set_axis_off()
    fig.suptitle(f"{task} seed {seed} ({'success' if result['success'] else 'failure'} on this rerun): {text}", fontsize=8)
    plt.tight_layout()
    plt.show()
    print(f"{task} seed {seed}: {text}")
    assert text



# %% [markdown]
# ## Exercise · The two statistics behind the tables
#
# First `wilson(successes, n)`: with $\hat p$ = `successes / n` and $z = 1.96$, the interval is
#
# $$\frac{\hat p + \frac{z^2}{2n}}{1 + \frac{z^2}{n}} \;\pm\; \frac{z}{1 + \frac{z^2}{n}}\sqrt{\frac{\hat p(1-\hat p)}{n} + \frac{z^2}{4n^2}},$$
#
# clipped to $[0, 1]$; return `(low, high)`. Unlike the normal interval $\hat p \pm z\sqrt{\hat p(1-\hat p)/n}$, it
# does not shrink to a point at 0% or 100% (50 of 50 episodes does not prove a rate of 1). The checker compares
# with `pipeline.evaluate.wilson_interval` from 1 to 600 episodes.

# %%
# EXERCISE: wilson
def wilson(successes, n):
    # YOUR CODE HERE: the 95% Wilson score interval (low, high), clipped to [0, 1]
    raise NotImplementedError


# %%
result = check_wilson(wilson)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message



# %% [markdown]
# Then `mcnemar(a, b)`: `a` and `b` are two runs' outcomes (True = success) on the same layouts, in the same
# order. Count the layouts only `a` solved, $n_a$, and only `b` solved, $n_b$. If the two runs were equally good,
# each of the $n = n_a + n_b$ discordant layouts would go either way with probability 1/2, so the exact two-sided
# p-value is
#
# $$p = \min\left(1,\; 2 \sum_{j=0}^{\min(n_a, n_b)} \binom{n}{j}\, 2^{-n}\right).$$
#
# Return `(a_only, b_only, p_value)`; `math.comb` gives the binomial coefficients. The checker compares with
# `paired_comparison` (Step 2) on the same outcomes.

# %%
# EXERCISE: mcnemar
def mcnemar(a, b):
    # YOUR CODE HERE: (layouts only a solved, layouts only b solved, exact two-sided p-value)
    raise NotImplementedError


# %%
result = check_mcnemar(mcnemar)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message

# %% [markdown]
# ## Summary
#
# - `python -m tsmask_lite.evaluate` measures success on held-out layouts with 95% Wilson intervals and diagnoses
#   every failure; two runs on the same layouts are compared layout by layout with an exact McNemar test.
# - The shipped policy succeeds in 96.2% of 600 episodes (the paper: 95.7%, a model about 800 times larger;
#   five training seeds: 90.0 to 96.2%); its failures are mostly stacking, and in the two-stage tasks, doing the
#   second stage in the wrong place.
# - Behind one VLM, TS-Mask beats the regression and autoregressive heads; the head best offline is not best in
#   closed loop. Judge a policy in closed loop.
# - Offline, the step unroll is resolved better than none. In closed loop (three seeds), 1D masks lose on
#   long unless they mask as many tokens as 2D; neither is resolved.
#
# **Next:** every result and its command is in RESULTS.md, every deviation from the paper in `docs/design.md`.
# To go further, retrain with a sixth seed (notebook 06) and compare it with the shipped policy using your `mcnemar`.
