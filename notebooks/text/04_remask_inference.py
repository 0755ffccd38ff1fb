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
# # 04 · Training the expert and ReMask inference
#
# On a toy task small enough for a laptop: train the expert with the paper's losses, then watch **ReMask**
# fill a fully masked grid, iteration by iteration.
#
# **You will learn**
# 1. the masked-token loss and the step-unroll loss, and how they combine;
# 2. ReMask decoding: what is kept, filled and re-masked at each iteration, and with what confidence;
# 3. the paper's count rule $m_i = \lceil \gamma(i/I)\,|\Omega_i| \rceil$ against MaskGIT's;
# 4. accuracy and time against the number of iterations $I$, and what happens when the answer has two modes;
# 5. what 1D against 2D training masks, and the step-unroll loss, change on this toy.
#
# **Time:** about 3.3 min in full (it trains a toy model for a minute), 31 s in fast mode. **Needs:** the
# tokenizer (01), the 2D mask (02) and the expert with its conditioning (03).
#
# **In the paper** (Sec. "Training and Inference"): $\mathcal{L}_{\text{mask}} = \sum_{i\in\mathcal{M}}
# -\log p_\theta(a_i \mid \tilde{\mathbf{a}}_{\setminus\mathcal{M}}, \mathbf{H})$, a sum over the masked set
# (`tsmask_lite/losses.py` takes the mean, so the loss does not grow with the number masked); the step unroll fills
# "high-confidence predictions ... back into the sequence" and predicts the rest again,
# $\mathcal{L} = \frac{\mathcal{L}_{\text{mask}} + \lambda\mathcal{L}_{\text{unroll}}}{1+\lambda}$; at inference
# ReMask re-masks "the lowest-confidence $m_i=\lceil \gamma(\tfrac{i}{I})\cdot|\Omega_i|\rceil$ tokens, where
# $|\Omega_i|$ denotes the number of tokens filled at iteration $i$". The code: `tsmask_lite/losses.py`,
# `tsmask_lite/decoding.py`, `tsmask_lite/course/toy_task.py`.

# %%
import math
from functools import partial
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

from tsmask_lite.course.exercises import check_remask_count, check_remask_step
from tsmask_lite.course.toy_task import (
    TOY_INSTRUCTIONS,
    TOY_VARIANTS,
    ToyTrajectoryTask,
    evaluate_toy_model,
    load_toy_model,
    make_toy_model,
    train_toy_model,
)
from tsmask_lite.course.viz import CYCLE, plot_curves, plot_decode_history, plot_mask_row
from tsmask_lite.decoding import remask_counts, remask_decode
from tsmask_lite.losses import masked_token_loss, unroll_inputs
from tsmask_lite.masking import temporal_spatial_mask
from tsmask_lite.utils.runtime import fast_mode, seed_everything
from tsmask_lite.utils.timing import median_ms

FAST = fast_mode()                      # TSMASK_FAST=1: fewer steps and samples, same steps of the notebook
TRAIN_FROM_SCRATCH = False              # True: train the toy model here instead of loading the shipped one
seed_everything(0)
CHECKPOINTS = Path("../data/checkpoints/toy")
DEMO_STEPS = 40 if FAST else 600        # a short training run you watch (about 1 minute at full size)
SCRATCH_STEPS = 3000                    # what the shipped checkpoints got (python -m tsmask_lite.course.toy_task)
NUM_EVAL = 128 if FAST else 1024
ITERS = [1, 2, 8] if FAST else [1, 2, 4, 8, 16]
task = ToyTrajectoryTask(T=8)
val = task.sample(NUM_EVAL, torch.Generator().manual_seed(1234))
CHANCE = 1 / 256
print(f"T={task.T}, D={task.D}, {len(TOY_INSTRUCTIONS)} instructions, {NUM_EVAL} validation samples, fast mode: {FAST}")

# %% [markdown]
# ## Step 1 · The toy task
#
# The "observation" is a start point (given as proprioception) and an instruction; the action chunk is the
# next $T = 8$ points of a path, with $D = 3$ dimensions: $x$, $y$ and a third that follows the radius. So
# dimensions are coupled (the three values of one step belong together) and steps are coupled (one smooth
# path). Two instructions leave the direction open: **"trace a circle"** and **"spiral inward"** may go either way
# round, and the data contain both. A correct chunk follows *one* of the two modes all the way.

# %%
show = task.sample(400, torch.Generator().manual_seed(7))
fig, axes = plt.subplots(1, 4, figsize=(13, 3.4))
for f, ax in enumerate(axes):
    idx = (show.family == f).nonzero().flatten()[:6]
    for j, i in enumerate(idx.tolist()):
        start = show.inputs["proprio"][i]
        for m in range(2):
            path = torch.cat([start[None], show.modes[i, m, :, :2]])
            ax.plot(path[:, 0], path[:, 1], "-", color=CYCLE[j % 6], alpha=0.35 if m == 0 else 1, lw=1.5)
        ax.plot(*start, "o", color=CYCLE[j % 6], ms=4)
    ax.set_title(f'"{TOY_INSTRUCTIONS[f]}"', fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_xlabel("x")
axes[0].set_ylabel("y")
fig.suptitle("Start points (dots) and the next 8 steps; faint and solid: the two modes (equal when the direction is fixed)", fontsize=10)
fig.tight_layout()
plt.show()

open_dir = (show.modes[:, 0] - show.modes[:, 1]).abs().amax(dim=(1, 2)) > 1e-3
assert torch.equal(open_dir, (show.family == 0) | (show.family == 2)), "two modes exactly where the direction is open"
assert show.actions.abs().max() <= 1 and show.tokens.shape == (400, 8, 3)

# %% [markdown]
# ## Step 2 · The losses
#
# The masked-token loss is a cross-entropy over the **masked positions only**: the unmasked tokens are inputs,
# not questions. The step-unroll loss runs a second pass: the first pass's most confident predictions are written
# back, as many stay masked as ReMask would leave at a random iteration, and the cross-entropy is taken again. So it trains on grids like those inference
# meets: partly filled by the model's own predictions.

# %%
fresh = make_toy_model(task, seed=0)
sample = task.sample(4, torch.Generator().manual_seed(3))
mask = temporal_spatial_mask(4, task.T, task.D, 0.45, torch.Generator().manual_seed(0))
inputs = torch.where(mask, fresh.mask_id, sample.tokens)
with torch.no_grad():
    condition = fresh.expert.condition(fresh.backbone(sample.inputs))
    logits = fresh.expert(inputs, condition)
    loss = masked_token_loss(logits, sample.tokens, mask)
    manual = torch.nn.functional.cross_entropy(logits[mask], sample.tokens[mask])
    second_inputs, still_masked = unroll_inputs(logits, sample.tokens, mask, fresh.mask_id, num_iters=8,
                                                generator=torch.Generator().manual_seed(0))

plot_mask_row([mask[0], still_masked[0]], ["first pass: the 2D training mask", "second pass: still masked after back-fill"],
              suptitle="The step-unroll loss's two passes (untrained model, sample 1)")
plt.show()
print(f"masked-token loss {loss:.3f} (untrained: about log 256 = {math.log(256):.3f}); "
      f"{int(mask[0].sum())} masked in pass 1, {int(still_masked[0].sum())} in pass 2")
assert torch.isclose(loss, manual), "the loss is the mean cross-entropy over masked positions"
assert not (still_masked & ~mask).any() and still_masked.flatten(1).any(1).all()
assert ((second_inputs == fresh.mask_id) == still_masked).all()

# %% [markdown]
# ## Step 3 · Training
#
# A short run you can watch: AdamW, warm-up then cosine decay, fresh samples every step, 2D masks and
# $\lambda = 0.5$ (the paper's). The rest of the notebook loads the shipped checkpoint, trained the same way for
# longer (`configs/toy_2d.json`; the header's printed command names the module's old path); set
# `TRAIN_FROM_SCRATCH = True` above to train it here (438 s on one thread, its header says).

# %%
demo = make_toy_model(task, seed=0)
demo_losses = train_toy_model(demo, task, DEMO_STEPS, batch_size=64, lr=2e-3, mask_scheme="2d", lam=0.5, seed=0)
window = max(1, DEMO_STEPS // 10)
smooth = np.convolve(demo_losses, np.ones(window) / window, mode="valid")
ax = plot_curves(np.arange(len(smooth)), {"training loss (moving average)": smooth}, xlabel="step",
                 ylabel="(L_mask + 0.5 L_unroll) / 1.5", title=f"{DEMO_STEPS} steps of the toy model, batch 64")
ax.axhline(math.log(256), color="grey", ls=":", lw=1)
plt.show()

if TRAIN_FROM_SCRATCH:
    model = make_toy_model(task, seed=0)
    train_toy_model(model, task, SCRATCH_STEPS, batch_size=64, lr=2e-3, mask_scheme="2d", lam=0.5, seed=0)
    info = {"command": f"trained in this notebook for {SCRATCH_STEPS} steps"}
else:
    model, _, info = load_toy_model(CHECKPOINTS / "toy_2d.safetensors")
print(f"first-10 loss {np.mean(demo_losses[:10]):.3f} -> last-10 loss {np.mean(demo_losses[-10:]):.3f}")
print("model used below:", info["command"], {k: info[k] for k in ("steps", "seconds", "loss_last_50") if k in info})
assert np.mean(demo_losses[-10:]) < np.mean(demo_losses[:10]) - 0.3, "the loss went down"

# %% [markdown]
# ## Step 4 · ReMask, iteration by iteration
#
# Decode one "trace a circle" chunk with $I = 8$. Top row: which tokens were fixed at an earlier iteration
# (grey), fixed now (green), or re-masked (orange). Bottom row: the confidence (probability of the sampled
# token) of every token filled at that iteration; the lowest are re-masked.

# %%
circle = (val.family == 0).nonzero()[0].item()
one = {k: v[circle:circle + 1] for k, v in val.inputs.items()}
with torch.no_grad():
    cond = model.expert.condition(model.backbone(one))
    tokens, history = remask_decode(lambda t, m: model.expert(t, cond), 1, task.T, task.D, num_iters=8,
                                    mask_id=model.mask_id, generator=torch.Generator().manual_seed(0), return_history=True)
plot_decode_history(history, 0, title=f'ReMask on "{TOY_INSTRUCTIONS[0]}", I = 8')
plt.show()

counts = remask_counts(task.T * task.D, 8)
print("still masked after each iteration:", [int(s.mask.sum()) for s in history], "| rule:", counts)
assert [int(s.mask.sum()) for s in history] == counts, "m_i = ceil(gamma(i/I) |Omega_i|)"
for before, after in zip(history, history[1:]):
    kept = ~before.mask
    assert torch.equal(after.tokens[kept], before.tokens[kept]), "a kept token never changes"
for s in history:
    newly = s.filled & ~s.mask
    if s.mask.any() and newly.any():
        assert s.confidence[s.mask].max() <= s.confidence[newly].min(), "the least confident are re-masked"
assert (tokens < 256).all()

# %% [markdown]
# ## Step 5 · The count schedule: the paper's rule against MaskGIT's
#
# MaskGIT keeps $\lfloor \gamma(i/I)\, N \rfloor$ tokens masked after iteration $i$, counted from the initial number $N$.
# The paper's rule re-masks a fraction of those *filled at this iteration*, $m_i = \lceil \gamma(i/I)|\Omega_i| \rceil$,
# and $|\Omega_{i+1}| = m_i$, so the fractions multiply: $m_i \approx N \prod_{j \le i} \gamma(j/I)$. Both fix almost
# nothing in the first pass; after it, the paper's rule fixes tokens faster and leaves fewer for the last passes.

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 3.4))
for ax, (T_, D_) in zip(axes, [(task.T, task.D), (8, 7)]):
    n = T_ * D_
    its = np.arange(0, 9)
    plot_curves(its, {"paper: ceil(gamma(i/I) |Omega_i|)": [n] + remask_counts(n, 8),
                      "MaskGIT: floor(gamma(i/I) N)": [n] + remask_counts(n, 8, rule="maskgit")},
                ax=ax, xlabel="iteration i (I = 8)", ylabel="tokens still masked",
                title=f"T x D = {T_} x {D_} = {n} tokens")
    ax.set_xticks(its)
fig.tight_layout()
plt.show()

paper, maskgit = remask_counts(56, 8), remask_counts(56, 8, rule="maskgit")
print("paper  :", paper)
print("MaskGIT:", maskgit)
assert paper[-1] == maskgit[-1] == 0
assert all(p <= m for p, m in zip(paper[1:], maskgit[1:])) and paper[3] < maskgit[3], "after the first pass the paper's rule keeps fewer masked"


# %% [markdown]
# ## Exercise · The count rule, and one ReMask iteration
#
# First the count. `remask_count(filled, i, I)` returns (as an int) the paper's
#
# $$m_i=\left\lceil \gamma\!\left(\tfrac{i}{I}\right)|\Omega_i|\right\rceil, \qquad \gamma(u) = \cos\left(\tfrac{\pi u}{2}\right),$$
#
# where `filled` is $|\Omega_i|$, the number of tokens filled at iteration $i$ of $I$. One detail: $\gamma(1) = 0$,
# so nothing stays masked after the last iteration; in floating point `math.cos(math.pi / 2)` is
# $6.1 \cdot 10^{-17}$, and its ceiling would leave one token masked. The checker runs the schedules of `remask_counts`.

# %%
# EXERCISE: remask_count
def remask_count(filled, i, I):
    # YOUR CODE HERE: m_i = ceil(gamma(i / I) * filled), gamma(u) = cos(pi u / 2), and 0 at i = I
    raise NotImplementedError


# %%
result = check_remask_count(remask_count)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message


# %% [markdown]
# Then one iteration, as `remask_decode` runs it with `greedy=True`. `remask_step(logits, tokens, mask, m, mask_id)`
# gets the expert's `logits` (batch, T, D, V), the grid `tokens` (batch, T, D) holding `mask_id` where the bool
# `mask` is True ($\Omega_i$, the positions to fill now), and $m = m_i$. Fill every masked position with its
# arg-max token; that token's confidence is its probability under `softmax(logits)`. In each sample, mask again
# the $m$ filled tokens of lowest confidence (write `mask_id` there). Tokens kept at an earlier iteration are
# neither changed nor ranked: the model's logits at those positions are ignored. Return `(tokens, mask)`, the grid
# and the bool mask after the iteration. The checker replays every iteration of three greedy decodes. Hint:
# `torch.where(mask, confidence, torch.inf)` keeps kept tokens out of the ranking, and `argsort` over each
# sample's flattened grid finds the lowest $m$.

# %%
# EXERCISE: remask_step
def remask_step(logits, tokens, mask, m, mask_id=256):
    # YOUR CODE HERE: fill the masked positions with the arg-max, re-mask the m least confident per sample
    raise NotImplementedError


# %%
result = check_remask_step(remask_step)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message

# %% [markdown]
# ## Step 6 · Accuracy and time against the number of iterations
#
# For each $I$, decode every validation chunk by sampling (temperature 1) and score it against the **nearest**
# valid mode: exact-token accuracy (chance is $1/256$), accuracy within two bins, the mean absolute error, and the
# share of **coherent** chunks (every value within 0.05 of one mode). With $I = 1$ every token is sampled at once,
# independently of the others; with more iterations later tokens are predicted given the ones already fixed.
# Time is per chunk on one thread, the VLM run once and cached.

# %%
results = {}
for I in ITERS:
    results[I] = evaluate_toy_model(model, task, val, num_iters=I, seed=0)
    one_val = {k: v[:1] for k, v in val.inputs.items()}
    with torch.no_grad():
        results[I]["ms"] = median_ms(partial(model.decode, one_val, num_iters=I), 5 if FAST else 20, threads=1)["median"]
ambiguous = (val.family == 0) | (val.family == 2)

print(f"{'I':>3} {'token acc':>10} {'within 2':>9} {'MAE':>7} {'coherent':>9} {'ms/chunk':>9}")
for I, r in results.items():
    print(f"{I:>3} {r['token_accuracy']:>10.3f} {r['within_2_bins']:>9.3f} {r['mae']:>7.4f} {r['coherent']:>9.3f} {r['ms']:>9.2f}")

fig, axes = plt.subplots(1, 2, figsize=(12, 3.4))
plot_curves(ITERS, {k: [results[I][k] for I in ITERS] for k in ("token_accuracy", "within_2_bins", "coherent")},
            ax=axes[0], xlabel="iterations I", ylabel="score", title="Quality against I (sampling at temperature 1)")
axes[0].set_xscale("log", base=2)
plot_curves(ITERS, {"ms per chunk (1 thread)": [results[I]["ms"] for I in ITERS]}, ax=axes[1],
            xlabel="iterations I", ylabel="ms", title="Decode time against I")
axes[1].set_xscale("log", base=2)
fig.tight_layout()
plt.show()

assert results[8]["token_accuracy"] > 20 * CHANCE, "clearly better than chance"
assert results[8]["coherent"] > results[1]["coherent"], "iterating gives more chunks that follow one valid path"
assert results[max(ITERS)]["ms"] > results[1]["ms"], "each iteration costs one expert pass"

# %% [markdown]
# ### Where iterations help, and where they do not (yet)
#
# Split the chunks by instruction. Where the instruction fixes the direction, later tokens are predicted given
# earlier ones, and the iterations mostly sharpen precision. Where the direction is open, a coherent chunk
# needs the model to *commit*: once a few tokens of one mode are fixed, the rest must follow them. Two
# measurements: the **mode agreement** of the open-direction chunks (1 = one mode throughout, 0.5 = modes mixed
# at random), and a **reveal test**: show the model the first frames of one mode and check whether its
# prediction of the rest follows that mode.

# %%
from tsmask_lite.course.toy_task import follows_revealed_mode, mode_agreement

fixed, open_dir = val.subset(~ambiguous), val.subset(ambiguous)
rows = {}
for I in (1, 8):
    with torch.no_grad():
        decoded = task.tokenizer.decode(model.decode(open_dir.inputs, num_iters=I, generator=torch.Generator().manual_seed(0)))
    rows[I] = {"coherent, direction fixed": evaluate_toy_model(model, task, fixed, num_iters=I, seed=0)["coherent"],
               "coherent, direction open": evaluate_toy_model(model, task, open_dir, num_iters=I, seed=0)["coherent"],
               "mode agreement, direction open": mode_agreement(decoded, open_dir.modes).mean().item()}
for I, row in rows.items():
    print(f"I = {I}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()))
reveal = {k: follows_revealed_mode(model, task, open_dir, k) for k in (0, 1, 2, 4, 6)}
print("reveal test, share following the revealed mode:", {k: round(v, 3) for k, v in reveal.items()})
assert rows[8]["coherent, direction fixed"] > rows[1]["coherent, direction fixed"] + 0.1, "iterations sharpen fixed-direction chunks"
assert reveal[4] > reveal[0] + 0.1, "the model does condition on tokens it is shown"


# %% [markdown]
# What the numbers say: at this scale (270k parameters, 3000 steps) the iterations help where the instruction
# fixes the answer, but on the two-mode instructions the model rarely commits, so mode agreement stays well below
# 1 for every $I$. It does use the tokens it is shown (the reveal test rises), weakly; and the confidence rule
# fixes first the tokens both modes agree on (the most confident) and leaves the deciding ones for the last
# passes. Things to try: train longer, `rule="maskgit"`, a lower `temperature`, or noise on the confidence.

# %% [markdown]
# ## Step 7 · 1D against 2D training masks, and the step-unroll loss
#
# The course ships four toy models trained identically (3000 steps, one seed, one data stream) but for the
# training mask and $\lambda$: 2D with and without the step-unroll loss, 1D at the same $r$, and 1D at the 2D
# mask's count (notebook 02), each decoded with $I = 8$ on the same validation set. The $\pm$ is a 95% bootstrap
# interval over validation chunks; it leaves out the variation between training seeds, so read small
# differences as "no evidence either way".

# %%
def bootstrap_interval(values, n=1000, seed=0):
    g = np.random.default_rng(seed)
    means = [g.choice(values, len(values)).mean() for _ in range(n)]
    return np.percentile(means, [2.5, 97.5])


variants = {}
for name in TOY_VARIANTS:
    m, _, meta = load_toy_model(CHECKPOINTS / f"toy_{name}.safetensors")
    with torch.no_grad():
        tok = m.decode(val.inputs, num_iters=8, generator=torch.Generator().manual_seed(0))
    err = (task.tokenizer.decode(tok)[:, None] - val.modes).abs()
    per_sample = err.mean(dim=(2, 3)).min(dim=1).values.numpy()
    coherent = (err.flatten(2).max(dim=2).values.min(dim=1).values < 0.05).float().numpy()
    variants[name] = {"mae": per_sample.mean(), "mae_ci": bootstrap_interval(per_sample),
                      "coherent": coherent.mean(), "coherent_ci": bootstrap_interval(coherent), "meta": meta}

print(f"{'variant':>14} {'mask':>11} {'lambda':>6} {'MAE (95% CI)':>24} {'coherent (95% CI)':>24}")
for name, v in variants.items():
    print(f"{name:>14} {v['meta']['mask_scheme']:>11} {v['meta']['lam']:>6} "
          f"{v['mae']:>8.4f} [{v['mae_ci'][0]:.4f}, {v['mae_ci'][1]:.4f}] "
          f"{v['coherent']:>8.3f} [{v['coherent_ci'][0]:.3f}, {v['coherent_ci'][1]:.3f}]")

fig, ax = plt.subplots(figsize=(7, 3.2))
names = list(variants)
ax.bar(names, [variants[n]["coherent"] for n in names], color=[CYCLE[i] for i in range(len(names))],
       yerr=np.array([[variants[n]["coherent"] - variants[n]["coherent_ci"][0], variants[n]["coherent_ci"][1] - variants[n]["coherent"]] for n in names]).T,
       capsize=4)
ax.set_ylabel("coherent chunks (I = 8)")
ax.set_title("Training variants on the toy (one training seed each)", fontsize=10)
plt.show()

assert all(v["meta"]["steps"] == variants["2d"]["meta"]["steps"] and v["meta"]["seed"] == 0 for v in variants.values()), "same budget"
assert all(v["coherent"] > 0.2 and v["mae"] < 0.2 for v in variants.values()), "every variant learned the task"


def overlap(a, b):
    return a[0] <= b[1] and b[0] <= a[1]


assert variants["1d"]["mae_ci"][1] < variants["2d"]["mae_ci"][0], "claim below: 1D at the same r has the lower error"
assert overlap(variants["2d"]["coherent_ci"], variants["1d_matched"]["coherent_ci"]), "claim below: 2D = matched 1D here"
assert overlap(variants["2d"]["mae_ci"], variants["2d_no_unroll"]["mae_ci"]), "claim below: no clear step-unroll effect"

# %% [markdown]
# What this toy says (one training seed each, so only large gaps count):
# - the **1D mask at the same $r$** decodes with clearly the lowest error. It masks less in training (on notebook
#   02's 8 x 7 grid, 64% against 77% on average), so it trains more on nearly complete grids, like the later ReMask iterations;
# - **2D against 1D at the matched count**: no difference beyond noise: the *amount* masked matters here, not the *shape*;
# - **with and without the step-unroll loss**: no difference beyond noise at this budget.
#
# None of this contradicts the paper, whose 2D gains on LIBERO (Table III) are 0.8 to 6.6 points after far more
# training; it is why notebook 07 also compares with the matched 1D mask, over three training seeds.

# %% [markdown]
# ## Summary
#
# - Training: cross-entropy on the masked tokens only, plus the step-unroll pass on a grid partly filled by
#   the model's own predictions; $\mathcal{L} = (\mathcal{L}_{mask} + \lambda \mathcal{L}_{unroll})/(1+\lambda)$.
# - ReMask: every masked token is predicted, the least confident $\lceil \gamma(i/I)|\Omega_i|\rceil$ are masked
#   again, kept tokens never change. At $I = 8$ the first iteration re-masks everything
#   ($\lceil \gamma(1/8) \cdot 24 \rceil = 24$), so the second reuses its logits: 7 expert passes (`remask_passes`).
# - The paper's count rule compounds and fixes tokens sooner than MaskGIT's.
# - More iterations give more coherent chunks, mostly where the instruction fixes the answer; committing to one
#   of two modes is the hard part for a small model.
# - The toy's variant table is one seed each: notebook 07 repeats it on the robot tasks over three seeds.
#
# **Next:** 05 · the dm-control tasks: the robot, its cameras, and the scripted experts whose demonstrations the
# policy learns from.
