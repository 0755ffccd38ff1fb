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
# The last step: run the trained policy in the environment, measure success with honest intervals, set the
# course-scale versions of the paper's tables beside the paper's own numbers, and look at what the policy does,
# including where it fails.
#
# **You will learn**
# 1. how `python -m tsmask_lite.evaluate` measures success (held-out layouts, 95% Wilson intervals);
# 2. the course-scale Table I (success per suite), Table III (2D against 1D masks), Table IV (the step-unroll
#    weight $\lambda$) and one table the paper does not show (layer-aligned bridge against last-layer-only);
# 3. what a rollout looks like, and the predicted chunk drawn as the end effector's path in the 3D viewer;
# 4. how ReMask refines one chunk on a real observation, iteration by iteration;
# 5. what went wrong in the failures.
#
# **In the paper** (Sec. "Experiments", Tables I, III and IV): TS-Mask VLA reaches 95.7% average success on
# LIBERO (Spatial 95.4, Object 99.4, Goal 96.2, Long 91.6) with a 0.5B backbone; 2D masks beat 1D (most on Long,
# 91.6 against 85.0); $\lambda = 0.5$ beats no unroll and $\lambda = 1$ on LIBERO-Spatial (95.4 against 90.8 and
# 91.5). The code: `tsmask_lite/pipeline/evaluate.py`, `tsmask_lite/experiments/ablations.py`, `tsmask_lite/pipeline/viewer.py`.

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
from tsmask_lite.decoding import remask_decode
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
# `evaluate` runs the policy on fresh layouts of each task. Their seeds (`evaluation_seed`) are disjoint from the
# seeds the demonstrations were recorded on, so this measures generalisation to new layouts. Several episodes of a
# task run side by side and share one batched decode per chunk. Here: a few episodes (fast mode: two tasks, one
# episode each); the full evaluation (50 episodes per task) is in `data/results/` and in Step 2.

# %%
tasks = ["object/red_cube_in_bin", "long/red_in_bin_then_blue_on_plate"] if FAST else list_tasks()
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
# The shipped policy on every task, 50 held-out layouts each. The intervals are 95% Wilson score intervals of a
# binomial rate; with 150 episodes per suite they are still several points wide, so differences of a point or two
# between suites mean little. The paper's numbers are on LIBERO with a 0.5B pretrained backbone and many more
# demonstrations; ours are on LIBERO-mini with a 607k-parameter model trained from scratch on two CPU cores by one command,
# `python -m tsmask_lite.train --config configs/policy.json` (7,500 steps; 30 to 53 minutes, depending on what else
# shares the cores: RESULTS.md, "Training time").
#
# **What it shows, plainly:** 93.5% on average (561 of 600): nearly every spatial and object episode, and
# below the paper on goal (89%: the two stacking tasks succeed 86% and 82% of the time) and long (87%, 130 of
# 150: two stages in a row, the second often a stack; `green_on_plate_then_red_on_green`, whose second stage
# stacks on a cube the first stage has just placed, succeeds 82%). The course's targets, 90% on average and 85%
# on long, are met by the point estimates; long's interval (80-91%) still reaches below 85, so 150 episodes do
# not rule out a true rate under the target, and another training run of the same recipe, evaluated the same
# way, scores 90.5% with long 75% (the subsection on training seeds below): this run meets the targets, the
# recipe does not reliably.
#
# The same weights at three decoding settings on these layouts: executing 4 actions per chunk at temperature 1.6
# (91.3%, long 79%, `shipped_decoding/temperature_1.6_execute_4_table1.json`), 4 at 2.0 (89.0%, long 79%,
# `shipped_decoding/temperature_2.0_execute_4_table1.json`), and 2 at 2.0, the shipped header (this table). The
# header was chosen on the validation layouts (seed 1000), never on these. Compared layout
# by layout (the printout below: `paired_comparison`, an exact McNemar test on the layouts one run solved and the
# other did not), execute 2 is resolved better than execute 4 at 2.0 (51 layouts against 24, p = 0.002) but not
# than execute 4 at 1.6 (43 against 30, p = 0.16): between any two of these three runs 73 to 84 of the 600 layouts
# flip, which is why a few points on this table resolve nothing.
#
# What each part of the recipe adds (RESULTS.md, "How the recipe was chosen" and "Layout check: why the first
# policies were blind"): GroupNorm in the image encoder (without it the image features collapse and the policy
# ignores the images: 0 of 600); sampling the tokens instead of taking the arg-max (greedy decoding never releases
# the suction: 0 of 600, `data/results/heads/tsmask_greedy.json`); the sampling temperature (1.6 against 1.0: 67.5%
# against 61.3% for the policy trained on 40 demonstrations per task); more demonstrations: 40, 80 and 160
# per task give 67.5%, 77.5% and 86.8% (long 25%, 45%, 69%), the first two with 6,000 training steps, the last
# with 7,500, while 320 per task with the same 7,500 steps give 84.5%, no better (at this budget the model sees
# each window about once); on top of 160 per task, drawing the windows of the four stacking tasks twice as often
# in training (under the expert's noise only 99-119 of their 160 demonstrations succeed, so they were a third of
# the data): 89.0%, long 74%; with that, a smaller random shift in the image augmentation (2 pixels instead of 4):
# 91.3% at temperature 1.6 and 89.0% at 2.0, long 79% at both; and executing 2 of the 8 predicted actions
# before predicting again instead of 4 (Step 3): 93.5%, long 87%. The amount of data, the weights and the shift
# were each chosen on validation layouts (seed 1000), never on these, and the next subsections show that a second
# training seed moves Table I by about as much as the two training changes do. The chart below draws them: lines
# for every window equally likely, stars for the shipped policy.

# %%
table1 = json.loads((RESULTS / "table1.json").read_text())
print("command:", table1["command"])
rows = [*SUITES, "average"]
ours = [table1["suites"][s] for s in SUITES] + [table1["average_success"]]
intervals = [table1["intervals"][s] for s in SUITES] + [table1["intervals"]["average"]]
print(f"{'':>10} {'course':>8} {'95% interval':>16} {'paper':>7}")
for name, rate, (lo, hi) in zip(rows, ours, intervals):
    print(f"{name:>10} {100 * rate:7.1f}% {100 * lo:7.1f}-{100 * hi:5.1f}% {PAPER_TABLE_I[name]:6.1f}%")
for name, label in [("shipped_decoding/temperature_2.0_execute_4_table1.json", "execute 4, temperature 2.0"),
                    ("shipped_decoding/temperature_1.6_execute_4_table1.json", "execute 4, temperature 1.6")]:
    paired = paired_comparison(table1, json.loads((RESULTS / name).read_text()))   # the same 600 layouts, episode by episode
    print(f"shipped against the same weights at {label}: layouts solved only by the shipped {paired['a_only']}, "
          f"only by the other {paired['b_only']}, exact McNemar p = {paired['p_value']:.3f}")

x = np.arange(len(rows))
fig, ax = plt.subplots(figsize=(8, 3.6))
err = np.array([[r - lo, hi - r] for r, (lo, hi) in zip(ours, intervals)]).T * 100
ax.bar(x - 0.2, np.array(ours) * 100, 0.4, yerr=err, capsize=3, color=CYCLE[0], label="TS-Mask-lite, LIBERO-mini")
ax.bar(x + 0.2, [PAPER_TABLE_I[r] for r in rows], 0.4, color=CYCLE[1], label="paper, LIBERO")
ax.set_xticks(x, rows); ax.set_ylabel("success rate (%)"); ax.set_ylim(0, 120)
ax.set_title(f"Table I analogue: {table1['episodes_per_task']} episodes per task, 95% intervals")
ax.legend(fontsize=8, loc="upper center", ncol=2)              # above the bars, clear of them
plt.show()
by_data = {n: json.loads((RESULTS / name).read_text()) for n, name in
           [(40, "heads/tsmask_sampled.json"), (80, "other_recipes/demos80/table1.json"),
            (160, "other_recipes/demos160/table1.json"), (320, "other_recipes/demos320/table1.json")]}
weights = TSMaskPolicy.load(SHIPPED)[1]["training"]["config"]["data"]["task_weights"]   # the nested TrainConfig
print("shipped policy's task weights:", weights.replace(",", ", "))
fig, ax = plt.subplots(figsize=(6, 3))
def rate(run, name):
    return 100 * (run["average_success"] if name == "average" else run["suites"][name])

for k, name in enumerate([*SUITES, "average"]):
    ax.plot(list(by_data), [rate(run, name) for run in by_data.values()], "o-", color=CYCLE[k],
            lw=2.5 if name == "average" else 1.2, label=name)
    ax.plot([160], [rate(table1, name)], "*", ms=11, color=CYCLE[k])
ax.set_xscale("log", base=2); ax.set_xticks(list(by_data), [str(n) for n in by_data])
ax.set_xlabel("demonstrations per task"); ax.set_ylabel("success, 50 layouts per task (%)"); ax.legend(fontsize=7)
ax.set_title("Table I against the amount of data (seed 0, temperature 1.6; 6,000 steps for 40 and 80, 7,500 beyond)\n"
             "lines: every window equally often; stars: the shipped policy (stacking tasks x2, shift 2, temperature 2.0, execute 2)", fontsize=8)
plt.show()
assert {run["seed"] for run in by_data.values()} == {table1["seed"]} and all(run["episodes"] == 600 for run in by_data.values())
assert table1["episodes_per_task"] >= 50 and len(table1["tasks"]) == 12
assert abs(table1["average_success"] - np.mean(list(table1["tasks"].values()))) < 1e-9

# %% [markdown]
# ### The sampling temperature, chosen on other layouts
#
# The policy samples each token from softmax(logits / $\tau$). $\tau$ is chosen on validation layouts: 120 episodes
# (10 per task, seed 1000, whose layouts are disjoint from seed 0's) and, for the two stacking-weighted policies,
# 20 layouts of each of the five weakest tasks (the weak-task set); Table I (seed 0) is run at the chosen value.
# - 40 demonstrations per task: 1.6 is best; a sharper distribution ($\tau$ = 0.7) moves towards the greedy failure
#   of Step 2 (45.8%), a flatter one helps up to about 1.6 and then adds noise (2.0: 60.8%). The 80-demonstration
#   policy uses the same 1.6.
# - 160 per task, every window equally often: less sensitive, 86.7 / 90.8 / 90.0% at 1.3 / 1.6 / 2.0, so 1.6.
# - Task weights and shift 4: 83.3 / 90.8 / 85.8% at 1.3 / 1.6 / 2.0 (weak-task set 65 / 79 / 67%), so 1.6.
# - The shipped policy (shift 2): 90.0 / 91.7 / 93.3% at 1.3 / 1.6 / 2.0 (weak-task set 81 / 83 / 83%), so the
#   header's 2.0. Its Table I is 91.3% at 1.6 and 89.0% at 2.0 (93.5% with execute 2, Step 3): the header
#   follows validation, not Table I.
#
# Below are those validation runs (`data/results/other_recipes/{demos40,demos160,weighted_shift4}/` and
# `data/results/shipped_decoding/`, each JSON holds its command). The best of several settings on 120 episodes
# flatters that setting by a few points (each interval is about 17 points wide), which is why Table I uses other
# layouts.

# %%
sweeps = {}    # validation runs (seed 1000, execute 4, I = 8) by sampling temperature
for label, folder, pattern in [("40 demonstrations per task", "other_recipes/demos40", "temperature_*_validation.json"),
                               ("160, every window equally often", "other_recipes/demos160", "temperature_*_validation.json"),
                               ("160, stacking tasks x2, shift 4", "other_recipes/weighted_shift4", "temperature_*_validation.json"),
                               ("160, stacking tasks x2, shift 2 (shipped)", "shipped_decoding", "temperature_*_execute_4_validation.json")]:
    runs = {float(path.stem.split("_")[1]): json.loads(path.read_text()) for path in (RESULTS / folder).glob(pattern)}
    if folder.startswith("other_recipes"):    # validation.json: the policy at its own header's temperature, 1.6
        runs[1.6] = json.loads((RESULTS / folder / "validation.json").read_text())
    sweeps[label] = dict(sorted(runs.items()))
    assert all(run["seed"] != table1["seed"] for run in sweeps[label].values()), "the temperature is chosen on other layouts"
fig, ax = plt.subplots(figsize=(6, 3))
for k, (label, sweep) in enumerate(sweeps.items()):
    plain = list(sweep.items())
    temps = [t for t, _ in plain]
    rates = np.array([run["average_success"] for _, run in plain]) * 100
    spans = np.array([run["intervals"]["average"] for _, run in plain]) * 100
    ax.errorbar(np.array(temps) + 0.02 * k, rates, yerr=[rates - spans[:, 0], spans[:, 1] - rates], fmt="o-",
                capsize=3, color=CYCLE[k], label=label)
ax.axvline(TSMaskPolicy.load(SHIPPED)[0].temperature, color="grey", ls="--", lw=1, label="shipped header")
ax.set_xlabel("sampling temperature"); ax.set_ylabel("success, 120 episodes (%)"); ax.legend(fontsize=8)
ax.set_title(f"validation layouts (seed {plain[0][1]['seed']}), execute 4, I = 8", fontsize=9)
plt.show()
for label, sweep in sweeps.items():
    print(label)
    for name, run in sweep.items():
        print(f"{name:>22}: {100 * run['average_success']:5.1f}%  " + " ".join(f"{s} {100 * r:5.1f}" for s, r in run["suites"].items()))
print("40 demonstrations per task, temperature 1.6, other execute / I:")
for name in ("execute_2", "execute_8", "iters_16"):
    run = json.loads((RESULTS / f"other_recipes/demos40/{name}_validation.json").read_text())
    print(f"{name:>22}: {100 * run['average_success']:5.1f}%  " + " ".join(f"{s} {100 * r:5.1f}" for s, r in run["suites"].items()))


# %% [markdown]
# ### How much of Table I is the training seed?
#
# The seed (`--seed`) draws the initial weights, the batches, the masks and the augmentations. Every run below
# is evaluated the same way, validation then Table I, and the code prints each.
#
# *At temperature 1.6, execute 4:* the stacking-weighted recipe with the augmentation's random shift of 4 pixels,
# `--seed 0` and `--seed 1`, and the shipped recipe (shift 2, `--seed 0`). For the two shift-4 seeds, validation
# ranks seed 0 higher and Table I ranks seed 1 higher; the shift-2 run is best on validation (151 of the 170
# distinct validation episodes, against 149 and 142), which is why it is shipped, and also on Table I. Read every
# comparison in this notebook with this spread in mind: these two seeds differ by 1.5 points on Table I (89.0 and
# 90.5%) and on one task (`green_on_plate_then_red_on_green`) by 14; the four runs of the shipped command below
# differ by up to 4.3 points (90.0 to 94.3%) and on long by up to 11.
#
# *At the shipped settings (execute 2, temperature 2.0):* four runs of the shipped command.
# - The shipped run (`--seed 0`): 158 of 170 on validation; Table I 93.5%, long 87%.
# - Under `torchrun`, 2 processes of 32 windows each (the same global batch of 64 and the same window draws; the
#   masks and augmentations come from each process's own generator): 153 of 170; Table I 90.5%, long 75%. Layout
#   by layout the shipped run is better (43 layouts against 25, p = 0.04).
# - `--seed 1`: 155 of 170 (92.5% on the 120 validation episodes, 86% on the weak-task set); Table I 90.0%, long
#   77%. Against the shipped run, 45 layouts against 24 (p = 0.02); against the torchrun run, 40 against 37 (p = 0.8).
# - `--seed 2`: 158 of 170 (95.8% and 88%, a tie with the shipped run); Table I 94.3%, long 86%, the best average of
#   the four. Not told apart from the shipped run (28 layouts against 33, p = 0.6), better than the torchrun and
#   seed-1 runs (p = 0.008 and 0.003).
#
# The shipped run is the one validation selects: torchrun and seed 1 score lower there and seed 2 ties it, and
# choosing among them by Table I would choose on the test layouts. Table I of the four: 93.5, 90.5, 90.0 and
# 94.3%, long 87, 75, 77 and 86%: the average target met by all four, the long target by two of four.
# So the recipe meets the long target about half the time, and the spread between two runs of one
# command (up to 11 points on long) is larger than most of the effects this notebook measures.
#

# %%
def read(name):
    return json.loads((RESULTS / name).read_text())

def read_sets(prefix):    # Table I, validation, weak tasks
    return tuple(read(f"{prefix}{kind}.json") for kind in ("table1", "validation", "weak_tasks"))

runs_by_recipe = {
    "shift 4, seed 0": read_sets("other_recipes/weighted_shift4/"),
    "shift 4, seed 1": read_sets("other_recipes/weighted_shift4_seed1/"),
    "shift 2, seed 0 (shipped), at 1.6": read_sets("shipped_decoding/temperature_1.6_execute_4_"),
}
print(f"{'training':>34} {'validation':>11} {'weak tasks':>11} {'Table I':>8} " + " ".join(f"{s:>8}" for s in SUITES))
for name, (test, validation, weak) in runs_by_recipe.items():
    print(f"{name:>34} {100 * validation['average_success']:10.1f}% {100 * weak['average_success']:10.1f}% "
          f"{100 * test['average_success']:7.1f}% " + " ".join(f"{100 * test['suites'][s]:7.1f}%" for s in SUITES))
weakest = "long/green_on_plate_then_red_on_green"
print(f"{weakest}, Table I: " + ", ".join(f"{name} {100 * runs[0]['tasks'][weakest]:.0f}%" for name, runs in runs_by_recipe.items()))
assert len({runs[0]["seed"] for runs in runs_by_recipe.values()}) == 1
assert all(runs[1]["seed"] == runs[2]["seed"] != table1["seed"] for runs in runs_by_recipe.values())

replicate = {"shift 2, seed 0 (shipped)": (table1, *(read(f"shipped_decoding/temperature_2.0_execute_2_{kind}.json")
                                                     for kind in ("validation", "weak_tasks"))),
             **{name: read_sets(f"replicates/{run}/")
                for name, run in (("shift 2, torchrun 2 x 32", "torchrun"), ("shift 2, seed 1", "seed1"),
                                  ("shift 2, seed 2", "seed2"))}}
print("\nat the shipped settings (execute 2, temperature 2.0):")
for name, (test, validation, weak) in replicate.items():
    assert test["decoding"] == validation["decoding"] == weak["decoding"] == table1["decoding"]
    print(f"{name:>34} {100 * validation['average_success']:10.1f}% {100 * weak['average_success']:10.1f}% "
          f"{100 * test['average_success']:7.1f}% " + " ".join(f"{100 * test['suites'][s]:7.1f}%" for s in SUITES))
shipped_run, *others = replicate
for other in others:
    paired = paired_comparison(replicate[shipped_run][0], replicate[other][0])
    print(f"Table I layouts solved only by the shipped run {paired['a_only']}, only by '{other}' {paired['b_only']}, "
          f"exact McNemar p = {paired['p_value']:.3f}")
recipe_average = ", ".join(f"{100 * runs[0]['average_success']:.1f}%" for runs in replicate.values())
recipe_long = ", ".join(f"{100 * runs[0]['suites']['long']:.1f}%" for runs in replicate.values())
print(f"the {len(replicate)} runs of the shipped recipe on Table I: average {recipe_average}; long {recipe_long}")


# %% [markdown]
# ## Step 3 · Three action heads behind one VLM: autoregressive, regression, discrete diffusion
#
# The paper's framing: an autoregressive token head (OpenVLA, RT-2) needs one pass per token; a continuous
# regression head (VLA-Adapter, OpenVLA-OFT) needs one pass but regresses to the mean of what the demonstrations
# did; discrete diffusion fills the whole T x D grid in a few parallel passes and samples its tokens. Here the
# three heads sit behind the same lite VLM, trained on the same demonstrations (40 per task: the TS-Mask row is
# the 40-demonstration policy, `heads/tsmask_sampled.json`, not the shipped one) with the same budget (6,000 steps
# of batch 64) and evaluated on the same layouts: 10 per task, seed 0 (the TS-Mask row counts the first 10 of its
# 50 episodes per task, which are those layouts; `first_episodes`). Speed is `python -m tsmask_lite.bench` (one
# thread, medians, the four ways timed in turn in each round). The speed numbers in this notebook come from
# `bench/demos80_policy.json`, which was measured on an earlier checkpoint of the same sizes, not on the shipped
# weights: its `checkpoint` field names the shipped path, which held those earlier weights when it ran, and it ran on a faster host: 16.1 ms per chunk for ReMask,
# against 31-39 ms in the shipped checkpoint's own runs on another host (`bench/shipped_policy_run_*.json`, where
# ReMask is 1.7-1.9x faster than autoregressive; RESULTS.md, "Speed"). Compare its ratios, not its milliseconds.

# %%
from tsmask_lite.decoding import remask_passes
from tsmask_lite.pipeline.evaluate import first_episodes

bench = json.loads((RESULTS / "bench/demos80_policy.json").read_text())
runs = {name: json.loads((RESULTS / "heads" / f"{file}.json").read_text())    # all trained on the 40-demonstration data
        for name, file in [("TS-Mask, sampled", "tsmask_sampled"), ("TS-Mask, greedy", "tsmask_greedy"),
                           ("autoregressive, sampled", "autoregressive_sampled"), ("autoregressive, greedy", "autoregressive_greedy"),
                           ("regression (L1)", "regression")]}
n = min(run["episodes_per_task"] for run in runs.values())
heads = {name: first_episodes(run, n) for name, run in runs.items()}          # the same n layouts per task for all
speed = {"TS-Mask": (bench["remask_ms"], remask_passes(bench["T"] * bench["D"], bench["num_iters"])),
         "autoregressive": (bench["ar_ms"], bench["T"] * bench["D"]),
         "regression (L1)": (bench["regression_ms"], 1)}
print(f"{'head, decoding':>24} {'average':>8} " + " ".join(f"{s:>8}" for s in SUITES))
for name, result in heads.items():
    print(f"{name:>24} {100 * result['average_success']:7.1f}% " + " ".join(f"{100 * result['suites'][s]:7.1f}%" for s in SUITES))
print(f"{result['episodes']} episodes per row ({n} layouts per task, seed {table1['seed']})")
for family, (ms, passes) in speed.items():
    print(f"{family:>24}: {ms:5.1f} ms per chunk, {passes:2d} sequential passes")
print(f"ReMask is {bench['remask_vs_ar_speedup']:.2f}x faster than autoregressive decoding; {bench['command']}")

fig, (left, right) = plt.subplots(1, 2, figsize=(12, 3.6), gridspec_kw={"width_ratios": [3, 1.2]})
x, width = np.arange(len(SUITES) + 1), 0.16
for k, (name, result) in enumerate(heads.items()):
    rates = [result["suites"][s] for s in SUITES] + [result["average_success"]]
    spans = [result["intervals"][s] for s in SUITES] + [result["intervals"]["average"]]
    err = np.array([[r - lo, hi - r] for r, (lo, hi) in zip(rates, spans)]).T * 100
    left.bar(x + (k - 2) * width, np.array(rates) * 100, width, yerr=err, capsize=2, color=CYCLE[k], label=name)
left.set_xticks(x, [*SUITES, "average"]); left.set_ylabel("success rate (%)"); left.set_ylim(0, 125)
left.legend(fontsize=7, ncol=3, loc="upper center"); left.set_title(f"success, {n} layouts per task, 95% intervals", fontsize=9)
right.bar(list(speed), [ms for ms, _ in speed.values()], color=[CYCLE[0], CYCLE[2], CYCLE[4]])
right.set_ylabel("ms per chunk, one thread"); right.tick_params(axis="x", labelsize=7); right.set_title("latency", fontsize=9)
plt.tight_layout()
plt.show()
assert {run["seed"] for run in runs.values()} == {table1["seed"]}
assert len({r["episodes"] for r in heads.values()}) == 1 and all(len(r["tasks"]) == 12 for r in heads.values())

# %% [markdown]
# **What it shows.** On the same 120 layouts: TS-Mask sampled 68% (spatial 100, object 93, goal 57, long 23),
# the autoregressive head greedy 43% and sampled at temperature 1 only 4%, the regression head and greedy
# TS-Mask 0%. Three lessons, all at course scale:
# - *Discrete heads can release, the continuous one cannot.* The L1 head learns the mean of "release now" and
#   "release in a few steps" and hovers over the bin with the suction on (96% of its steps); greedy TS-Mask
#   fails the same way, because each token's arg-max is taken on its own. Sampling a coherent chunk (TS-Mask) or
#   conditioning each token on the ones before (autoregressive, greedy) gets the cube released.
# - *Offline error is not success.* The regression head has the lowest held-out action error (0.169, against
#   0.190 for TS-Mask and 0.304 for autoregressive; `data/results/heads/offline_mae.json`) and no successes. That
#   file names the TS-Mask checkpoint by the shipped path, but its 0.190 is the 40-demonstration policy's (the last
#   `val_mae` of `other_recipes/demos40/train_log.jsonl`), not the shipped policy's.
# - *Speed.* ReMask makes 7 passes of the expert over all 32 tokens, autoregressive decoding 32 passes over one
#   token each: here ReMask is about 1.5x faster, not the paper's order of magnitude. From `bench/demos80_policy.json`: a ReMask
#   pass over 32 tokens, with its sampling and re-masking, costs about 2 ms ((29.3 - 7.7) ms for the 11 passes
#   between I = 1 and I = 16), an autoregressive pass over one token about 0.65 ms ((25.0 - 4.3) ms over 32, taking
#   the regression head's 4.3 ms as the backbone's share): 32 times the tokens for 3 times the time, because on a
#   CPU at batch 1 a pass is mostly fixed per-operation overhead. So 7 passes against 32 save less than the pass
#   count suggests, and both share the backbone's fixed cost. The course's target of 3x is not met.
#
# Fairness, stated: TS-Mask's temperature is chosen on validation layouts; the autoregressive head is evaluated
# only at temperature 1 and greedy (its better setting is the row to compare), and the baselines ran 10 layouts
# per task, so their intervals are wide (about 17 points).

# %% [markdown]
# ### Fewer ReMask iterations: faster, and worse
#
# The speed target could be met by decoding in fewer passes: at I = 1 ReMask would be about 3x faster than the
# autoregressive head. Below, the shift-4 policy (task weights and shift 4, `other_recipes/weighted_shift4/`) on the same
# validation layouts at I = 2, 4, 8 (its header) and 16,
# beside the latency of each I from `bench/demos80_policy.json` (`remask_ms_by_iters`, one thread; measured on the
# 80-demonstration weights, which have the same architecture; it is timed in fewer rounds than the headline
# `remask_ms`, so its I = 8 point reads 19.3 ms, not 16.1). Success falls steeply below I = 8 (the five
# stacking and two-stage tasks most), and 16 is no better than 8, so the header uses I = 8.
#

# %%
sweep = {8: runs_by_recipe["shift 4, seed 0"][1:]}    # its header's I = 8: its validation runs, read above
for I in (2, 4, 16):
    sweep[I] = tuple(read(f"other_recipes/weighted_shift4/iters_{I}_{kind}.json") for kind in ("validation", "weak_tasks"))
sweep = dict(sorted(sweep.items()))
assert all(runs[0]["decoding"]["num_iters"] == I and runs[1]["decoding"]["num_iters"] == I for I, runs in sweep.items())
latency = {int(i): ms for i, ms in bench["remask_ms_by_iters"].items()}
fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3))
for k, label in enumerate(["120 validation episodes", "20 layouts of each of the 5 weakest tasks"]):
    rates = np.array([runs[k]["average_success"] for runs in sweep.values()]) * 100
    spans = np.array([runs[k]["intervals"]["average"] for runs in sweep.values()]) * 100
    left.errorbar(list(sweep), rates, yerr=[rates - spans[:, 0], spans[:, 1] - rates], fmt="o-", capsize=3, color=CYCLE[k], label=label)
left.set_xscale("log", base=2); left.set_xticks(list(sweep), [str(i) for i in sweep]); left.set_ylim(0, 100)
left.set_xlabel("ReMask iterations I"); left.set_ylabel("success (%)"); left.legend(fontsize=7)
left.set_title("shift-4 policy, seed 1000 layouts, temperature 1.6", fontsize=9)
right.plot(list(latency), list(latency.values()), "o-", color=CYCLE[0], label="ReMask, cached")
right.axhline(bench["ar_ms"], color=CYCLE[2], ls="--", label="autoregressive (32 passes)")
right.axhline(bench["ar_ms"] / 3, color="grey", ls=":", label="3x faster than autoregressive")
right.set_xscale("log", base=2); right.set_xticks(list(latency), [str(i) for i in latency])
right.set_ylim(0, None); right.set_xlabel("ReMask iterations I"); right.set_ylabel("ms per chunk, one thread"); right.legend(fontsize=7)
right.set_title("latency (bench/demos80_policy.json)", fontsize=9)
plt.tight_layout()
plt.show()
for I, (validation, weak) in sweep.items():
    passes = remask_passes(bench["T"] * bench["D"], I)
    print(f"I = {I:2d} ({passes:2d} passes, {latency[I]:5.1f} ms): validation {100 * validation['average_success']:5.1f}%, "
          f"weak tasks {100 * weak['average_success']:5.1f}%")


# %% [markdown]
# ### How many of the 8 actions to run before predicting again
#
# The policy predicts T = 8 actions and runs the first `execute` of them (a receding horizon, `ChunkController`).
# Running fewer reacts sooner to what the cameras see and costs more decodes per second of robot time. Below, the
# shipped weights at temperature 2.0 and I = 8 on the same two validation sets, executing 1, 2, 3, 4 or 6 actions
# per chunk (`data/results/shipped_decoding/temperature_2.0_execute_*`; the execute-4 point is the temperature sweep's 2.0 run), with the
# real-time factor each implies: `bench/demos80_policy.json`'s one-thread chunk latency divided by the robot time a chunk covers
# (`execute` x 50 ms). Executing 6 fails 41 of the 170 distinct validation episodes (4 fails 17); 2 is the best of the five (158 of the
# 170 distinct validation episodes, against 153 for 4 and 155 for 1 and for 3), so the header executes 2, at twice the decoding
# cost: the chosen setting is the most accurate, not the cheapest, and the course's real-time factor target (0.05) is further away
# with it. (The latency is the earlier checkpoint's, on the faster host, Step 3; the shipped checkpoint's own runs
# read about 0.31-0.39 at execute 2.)
# For the two shift-4 runs (seeds 0 and 1), executing 2 instead of 4 gave 150 against 149 and 151 against 142 of the 170
# (`data/results/other_recipes/weighted_shift4*/execute_2_*.json`): a gain in the same direction for all three runs, small for one.
#

# %%
def sweep_runs(execute):    # execute 4 at 2.0 is the temperature check's run
    return tuple(read(f"shipped_decoding/temperature_2.0_execute_{execute}_{kind}.json") for kind in ("validation", "weak_tasks"))

by_execute = {e: sweep_runs(e) for e in (1, 2, 3, 4, 6)}
assert all(run["decoding"]["execute"] == e and run["decoding"]["temperature"] == 2.0 and run["seed"] != table1["seed"]
           for e, runs in by_execute.items() for run in runs)
weak_tasks = set(by_execute[4][1]["tasks"])
def distinct_successes(validation, weak):    # the 170 distinct episodes: 10 of each other task, 20 of each weak one
    return (sum(round(10 * r) for t, r in validation["tasks"].items() if t not in weak_tasks)
            + sum(round(20 * r) for r in weak["tasks"].values()))
from tsmask_lite.envs.tasks import CONTROL_TIMESTEP  # seconds of robot time per action

fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3))
for k, label in enumerate(["120 validation episodes", "20 layouts of each of the 5 weakest tasks"]):
    rates = np.array([runs[k]["average_success"] for runs in by_execute.values()]) * 100
    spans = np.array([runs[k]["intervals"]["average"] for runs in by_execute.values()]) * 100
    left.errorbar(list(by_execute), rates, yerr=[rates - spans[:, 0], spans[:, 1] - rates], fmt="o-", capsize=3, color=CYCLE[k], label=label)
left.axvline(TSMaskPolicy.load(SHIPPED)[0].execute, color="grey", ls="--", lw=1, label="shipped header")
left.set_xlabel("actions executed per chunk"); left.set_ylabel("success (%)"); left.set_ylim(0, 100); left.legend(fontsize=7)
left.set_title("shipped weights, seed 1000 layouts, temperature 2.0, I = 8", fontsize=9)
factor = {e: bench["remask_ms"] / 1000 / (e * CONTROL_TIMESTEP) for e in by_execute}
right.plot(list(factor), list(factor.values()), "o-", color=CYCLE[0])
right.axhline(0.05, color="grey", ls=":", label="target 0.05")
right.set_xlabel("actions executed per chunk"); right.set_ylabel("compute s per robot s"); right.legend(fontsize=7)
right.set_title(f"real-time factor at {bench['remask_ms']:.1f} ms per chunk (bench/demos80_policy.json)", fontsize=9)
plt.tight_layout()
plt.show()
for e, (validation, weak) in by_execute.items():
    print(f"execute {e}: validation {100 * validation['average_success']:5.1f}%, weak tasks {100 * weak['average_success']:5.1f}%, "
          f"{distinct_successes(validation, weak)} of 170 distinct, real-time factor {factor[e]:.3f}")


# %% [markdown]
# ### Training time against success: shorter runs
#
# The shipped recipe trains for 7,500 steps of 64 windows. Its time is its seconds per step times the steps: 0.22 to
# 0.42 s per step on two cores, depending on what else shares them (RESULTS.md, "Training time"), so 30 to 53
# minutes. The step is mostly matrix products, attention and convolutions at batch 64, so the lever left is fewer
# steps. Below, the same command with `--steps 5000` and with `--steps 6000` (the warm-up and cosine decay fit each
# run's length; `data/results/shorter_runs/`), evaluated at the shipped settings on the same two validation sets,
# beside the four 7500-step runs. Minutes are the training loop's own clock (the logged `elapsed_s`; loading the
# data adds about 25 s); compare the seconds per step, which say how busy the machine was.
#

# %%
from tsmask_lite.pipeline.train import read_log

CHECKPOINTS = SHIPPED.parent
by_length = {
    "7500 steps (shipped)": (read_log(CHECKPOINTS / "train_log.jsonl"), *by_execute[2]),
    "7500 steps, torchrun 2 x 32": (read_log(RESULTS / "replicates/torchrun/train_log.jsonl"),
                                    *replicate["shift 2, torchrun 2 x 32"][1:]),    # its validation runs, read above
    "7500 steps, seed 1": (read_log(RESULTS / "replicates/seed1/train_log.jsonl"), *replicate["shift 2, seed 1"][1:]),
    "7500 steps, seed 2": (read_log(RESULTS / "replicates/seed2/train_log.jsonl"), *replicate["shift 2, seed 2"][1:]),
    "5000 steps": (read_log(RESULTS / "shorter_runs/steps5000/train_log.jsonl"),
                   read("shorter_runs/steps5000/validation.json"), read("shorter_runs/steps5000/weak_tasks.json")),
    "6000 steps": (read_log(RESULTS / "shorter_runs/steps6000/train_log.jsonl"),
                   read("shorter_runs/steps6000/validation.json"), read("shorter_runs/steps6000/weak_tasks.json")),
}
print(f"{'run':>28} {'minutes':>8} {'s/step':>7} {'held-out MAE':>13} {'validation':>11} {'long':>6} {'weak tasks':>11} {'of 170':>7}")
for name, (log, validation, weak) in by_length.items():
    assert validation["decoding"] == weak["decoding"] == table1["decoding"] and validation["seed"] == weak["seed"] != table1["seed"]
    last = log[-1]
    print(f"{name:>28} {last['elapsed_s'] / 60:8.1f} {last['elapsed_s'] / last['step']:7.2f} {last['val_mae']:13.4f} "
          f"{100 * validation['average_success']:10.1f}% {100 * validation['suites']['long']:5.0f}% "
          f"{100 * weak['average_success']:10.1f}% {distinct_successes(validation, weak):7d}")
stacking = ["long/green_on_plate_then_red_on_green", "long/blue_in_bin_then_green_on_red"]    # the second step stacks cubes
for task in stacking:
    print(f"{task}, weak-task set: " + ", ".join(f"{name} {100 * runs[2]['tasks'][task]:.0f}%" for name, runs in by_length.items()))

short_test = read("shorter_runs/steps6000/table1.json")    # Table I was run for the 6000-step run only, for the record
assert short_test["decoding"] == table1["decoding"] and short_test["seed"] == table1["seed"]
paired = paired_comparison(table1, short_test)
print(f"6000 steps on Table I's layouts: {100 * short_test['average_success']:.1f}%, long {100 * short_test['suites']['long']:.1f}% "
      f"(shipped {100 * table1['average_success']:.1f}%, long {100 * table1['suites']['long']:.1f}%); layouts solved only by the shipped "
      f"run {paired['a_only']}, only by the 6000-step run {paired['b_only']}, exact McNemar p = {paired['p_value']:.3f}")


# %% [markdown]
# **What it shows.** Both shorter runs reach the held-out action error of the 7500-step runs (0.186 and 0.184
# against 0.186 and 0.184; the seed-1 run's 0.193 is over other held-out windows, drawn with its seed from the same held-out episodes), but closed-loop success does not follow it. The 5000-step run solved 141 of the 170
# validation episodes against 158 and 153 for the shipped and torchrun 7500-step runs: the two tasks that stack a cube after a first
# placement fell to about half. The 6000-step run solved 154, within the range of the four 7500-step runs (153-158), with the same weak
# spot smaller. At the same seconds per step they take two thirds and four fifths of the 7500-step run's time. On Table I (recorded for reference: validation ranks it below the shipped
# run) the 6000-step run scored 90.3% with long 75%, like the torchrun replicate (90.5%, 75%) and below the shipped
# 93.5% and 87% (42 layouts against 23, p = 0.02): at 6000 steps the average target holds and the long one does
# not, as for two of the four 7500-step runs. One run per length, and four runs of one recipe differ by up to 5 episodes (153-158), so
# this is a trend, not a measurement of the loss. The shipped policy stays the 7500-step run (best on validation);
# 6000 steps is the shortest run here that validates like the 7500-step ones.
#

# %% [markdown]
# ## Step 4 · The ablations: Tables III and IV, and the bridge
#
# Each variant is trained with the current recipe (the `TrainConfig` defaults, GroupNorm encoder included) at a
# reduced budget, 800 steps of batch 32 (7% of the samples of a 6,000 x 64 run), for 3 seeds, and scored on held-out
# demonstration episodes: the mean absolute error of greedily decoded actions (normalised units, lower is
# better) and the share of tokens within 2 bins of the expert's. These are offline metrics, not success rates
# (rollouts of every variant and seed did not fit the budget; `--episodes-per-task` adds them), and Step 3 shows
# why that matters: the regression head has the lowest offline error of all and succeeds in no episode. Read
# them as "which variant predicts the expert's next actions better at this budget".
#
# Two kinds of interval: the bars show each variant's mean with a 95% t-interval over its 3 seeds (wide: with
# 2 degrees of freedom t = 4.30); the printout also gives the **paired** difference from the table's first
# variant, seed by seed (the runs of one seed share data order, initial weights and held-out windows, so
# seed-to-seed variation cancels), with its 95% t-interval. A paired interval that excludes 0 is a resolved
# difference.
#
# **What they show.** Every variant lies between always predicting the median action (0.41) and the TS-Mask
# policy trained on the same 40 demonstrations per task for 6,000 steps of batch 64 (0.19,
# `data/results/heads/offline_mae.json`).
# - *Masks (Table III)*: 2D 0.257, 1D at the same r 0.272, 1D at a matched masked fraction 0.260. The paper's
#   order, and 1D is worse than 2D for all three seeds, but the paired interval (+0.015, [-0.012, +0.042])
#   includes 0; matching 1D's masked fraction closes most of the gap (+0.003), which suggests that at this scale
#   much of what 2D masks buy is simply masking more tokens per step.
# - *Step unroll (Table IV)*: lambda 0 gives 0.270; 0.5 gives 0.257 and 1 gives 0.254, both resolved better
#   than no unroll (paired -0.013 [-0.021, -0.005] and -0.015 [-0.022, -0.008]). The paper finds 0.5 clearly
#   better than 1 (95.4 against 91.5 on Spatial); here 0.5 and 1 are not told apart.
# - *Bridge (not in the paper)*: last-layer-only conditioning is worse for all three seeds, resolved but tiny
#   (+0.002 [+0.002, +0.003]): with 3 layers the two variants differ in only two blocks' keys.

# %%
def show_table(path, title, paper=None):
    table = json.loads(path.read_text())
    variants = list(table["variants"])
    print(f"{title}\n  command: {table['command']}\n  scored on {table['scored_on']}, seeds {table['seeds']}")
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    for ax, metric, label in ((axes[0], "val_mae", "action MAE (lower is better)"),
                              (axes[1], "val_within_2", "tokens within 2 bins")):
        means = [table["variants"][v][metric]["mean"] for v in variants]
        spans = [table["variants"][v][metric]["interval"] or [m, m] for v, m in zip(variants, means)]
        ax.bar(variants, means, yerr=np.array([[m - lo, hi - m] for m, (lo, hi) in zip(means, spans)]).T,
               capsize=4, color=[CYCLE[k] for k in range(len(variants))])
        ax.set_ylabel(label)
        for v, m, (lo, hi) in zip(variants, means, spans):
            print(f"  {v:>14} {metric:>12}: {m:.4f}  [{lo:.4f}, {hi:.4f}]")
    for v, d in table["paired"].items():
        print(f"  paired {v} - {d['minus']}, seed by seed: {np.round(d['differences'], 4)}, "
              f"mean {d['mean']:+.4f} [{d['interval'][0]:+.4f}, {d['interval'][1]:+.4f}]")
    fig.suptitle(title + (f"  (paper: {paper})" if paper else ""), fontsize=10)
    plt.tight_layout()
    plt.show()
    return table


masks = show_table(RESULTS / "ablation_masks.json", "Table III analogue: masking strategy",
                   "2D beats 1D on every suite, Long 91.6 vs 85.0")
unroll = show_table(RESULTS / "ablation_unroll.json", "Table IV analogue: step-unroll weight lambda",
                    "lambda 0 / 0.5 / 1: 90.8 / 95.4 / 91.5 on Spatial")
bridge = show_table(RESULTS / "ablation_bridge.json", "Not in the paper: layer-aligned bridge against last layer only")
for table in (masks, unroll, bridge):
    assert len(table["seeds"]) >= 3 and all(len(rows) == len(table["seeds"]) for rows in table["runs"].values())
    assert set(table["paired"]) == set(table["variants"]) - {next(iter(table["variants"]))}

# %% [markdown]
# ## Step 5 · A rollout, and its predicted chunks in 3D
#
# The rollout recorded in Step 1: the front and wrist cameras over time. Then the same episode in the 3D viewer
# (static embed); the live viewer, one line in a terminal, also draws at every step the chunk the policy had
# predicted as a path of the end effector:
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
# On a real observation (step 20 of a red-cube demonstration: the expert has the cube and starts to lift it),
# the policy decodes a chunk in $I = 8$ iterations, sampling its tokens as it does in the evaluation (seeded
# here). After iteration $i$, the tokens kept so far are fixed and the rest are the model's current arg-max
# guesses; each intermediate grid, turned into actions, gives an end-effector path. The expert's own next 8
# actions are drawn in black. The paths are also placed in the 3D scene (static embed below), one after another.
# Note the right panel: with the paper's count $m_i = \lceil \gamma(i/I) |\Omega_i| \rceil$ and
# $\gamma(1/8) = 0.98$, nothing is kept after the first iteration of a 32-token grid, so the second iteration
# sees the same grid: `remask_decode` reuses its logits (fresh samples are drawn from them) and the chunk costs
# 7 passes of the expert, not 8.
#
# The printout compares the first `execute` actions (2 in the shipped header: the ones the robot runs) with the expert's, for the
# sampled chunk and for a greedy (arg-max) decode of the same observation: the arg-max of each token separately
# need not be a coherent chunk, which is the greedy failure of Step 2 seen on one chunk.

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
# `evaluate` diagnoses every failed episode as it runs, from the physics state at its end: per stage, whether it
# was done, whether its cube was ever lifted and how far from its goal it ended, and whether a cube the
# instruction did not name was moved (the JSON's `failures`). Below they are tallied by the first stage not done.
# Then a few of them (the weakest tasks first) are run again, recorded, and shown.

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
# Every success rate in this notebook carries a 95% Wilson score interval, and every comparison of two runs on the
# same layouts an exact McNemar test. Write both.
#
# First `wilson(successes, n)`: with $\hat p$ = `successes / n` and $z = 1.96$, the interval is
#
# $$\frac{\hat p + \frac{z^2}{2n}}{1 + \frac{z^2}{n}} \;\pm\; \frac{z}{1 + \frac{z^2}{n}}\sqrt{\frac{\hat p(1-\hat p)}{n} + \frac{z^2}{4n^2}},$$
#
# clipped to $[0, 1]$; return `(low, high)`. Unlike the normal interval $\hat p \pm z\sqrt{\hat p(1-\hat p)/n}$, it
# does not shrink to a point at 0% or 100% (50 of 50 episodes does not prove a rate of 1). The checker compares with
# `pipeline.evaluate.wilson_interval` from 1 to 600 episodes.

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
# Then `mcnemar(a, b)`: `a` and `b` are two runs' outcomes (True = success) on the same layouts, in the same order.
# Count the layouts only `a` solved, $n_a$, and only `b` solved, $n_b$; layouts both or neither solved say nothing
# about which run is better. If the two were equally good, each of the $n = n_a + n_b$ discordant layouts would go
# either way with probability 1/2, so the exact two-sided p-value is
#
# $$p = \min\left(1,\; 2 \sum_{j=0}^{\min(n_a, n_b)} \binom{n}{j}\, 2^{-n}\right).$$
#
# Return `(a_only, b_only, p_value)`. `math.comb` gives the binomial coefficients. The checker compares with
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
# - `python -m tsmask_lite.evaluate` measures success on held-out layouts with 95% intervals, diagnoses every
#   failure, saves rollouts for the viewer and videos; the shipped policy's full results, the baselines, the
#   temperature sweep and the ablations are in `data/results/` with the commands that made them.
# - The shipped policy succeeds in 93.5% of 600 evaluation episodes (spatial 99, object 99, goal 89, long 87):
#   below the paper's 95.7%, at the course's 90% and 85% targets by the point estimates (long's interval,
#   80-91%, reaches below 85), failing mostly on stacking one cube on another. Each doubling of the
#   demonstrations (40, 80, 160 per task) added about 10 points, 320 did not help at the same budget, sampling
#   the stacking tasks twice as often added 2 more and a smaller augmentation shift 2 more, each about as much
#   as a second training seed of one recipe moves it (89.0% and 90.5%; validation preferred the first);
#   executing 2 of the 8 predicted actions per chunk instead of 4, chosen on validation, added 4.5 (89.0 to
#   93.5%, long 79 to 87) at twice the decoding cost per second of robot time. Three other runs of the shipped
#   recipe (under `torchrun`, with `--seed 1`, with `--seed 2`) scored 90.5%, 90.0% and 94.3%, long 75%, 77% and 86%, at
#   the same settings: the long target is met by the shipped weights and by one other run of four, so by the recipe
#   about half the time.
# - Behind the same lite VLM, on the same data and layouts: TS-Mask 68%, autoregressive 43% (greedy), L1 regression 0%;
#   ReMask is about 1.5x faster than autoregressive decoding here (7 parallel passes against 32 sequential ones);
#   fewer passes would be faster but lose much success (I = 4: 82% on validation against 91% at I = 8).
# - The ablations (800 steps, 3 seeds, offline error) go the paper's way in direction: 2D masks better than 1D
#   for every seed but not resolved, the step unroll resolved better than none, the layer-aligned bridge
#   resolved but by very little; $\lambda$ = 0.5 against 1 is not told apart.
# - ReMask fills a chunk in a few parallel passes; sampling the tokens, not taking the arg-max, is what lets the
#   policy release the cube; most remaining failures lift the right cube and leave it off the one it should sit on.
