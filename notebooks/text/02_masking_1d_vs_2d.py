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
# # 02 · Masking the action grid: 1D against 2D
#
# Training a discrete diffusion policy means hiding some tokens of the $T \times D$ action grid behind
# `[MASK]` and asking the model to fill them in. *Which* tokens to hide is the paper's first contribution.
#
# **You will learn**
# 1. the cosine schedule that sets how much to hide, $r = \cos(\pi t / 2)$ with $t \sim U(0, 1)$;
# 2. the paper's two-stage **temporal-spatial 2D mask** and the **1D** random mask it is compared with;
# 3. that at the same $r$ the 2D mask hides *more* tokens, so a fair comparison needs a **matched 1D** mask;
# 4. how often each scheme hides whole frames or whole dimensions: the structure the paper says matters;
# 5. to implement the temporal stage yourself (exercise).
#
# **Time:** about 26 s in full, 14 s in fast mode. **Needs:** the $T \times D$ token grid of notebook 01.
#
# **In the paper** (Sec. "Temporal-spatial 2D Token Masking"): "For each sample, we draw
# $t \sim \mathrm{Uniform}(0,1)$ and compute the masking ratio via a cosine schedule $r = \cos\left(\frac{\pi}{2} t\right)$.
# [...] In the temporal masking stage, we randomly select $\mathrm{round}(rT)$ time frames and mask all $D$ action
# dimensions within each selected frame. [...] In the spatial masking stage, for each frame not fully covered
# by temporal masking, we randomly select $\mathrm{round}(r \times D)$ tokens for masking [...] The loss is computed
# over the union of masked positions from both stages."  The code: `tsmask_lite/masking.py`.

# %%
import math

import matplotlib.pyplot as plt
import numpy as np
import torch

from tsmask_lite import masking
from tsmask_lite.course.exercises import check_temporal_stage
from tsmask_lite.course.viz import CYCLE, plot_curves, plot_mask_row
from tsmask_lite.utils.runtime import fast_mode, seed_everything

FAST = fast_mode()                  # TSMASK_FAST=1: fewer sampled masks, same steps
seed_everything(0)
N = 4_000 if FAST else 40_000       # masks sampled per statistic
T, D = 8, 7                         # the paper's chunk length 8; LIBERO's 7-D actions (the course's own tasks: 4)
SCHEMES = {"2d": "2D temporal-spatial", "1d": "1D, same r", "1d_matched": "1D, matched count"}


def gen(seed):
    return torch.Generator().manual_seed(seed)


print(f"T={T}, D={D}, {N} masks per statistic, fast mode: {FAST}")

# %% [markdown]
# ## Step 1 · The cosine schedule
#
# $t$ is drawn uniformly and sets the masking ratio
#
# $$r = \cos\left(\frac{\pi}{2} t\right), \qquad t \sim \mathrm{Uniform}(0, 1).$$
#
# The ratio falls slowly at first, so high ratios are common:
# the model often sees nearly empty grids, as it will at the first ReMask iteration (notebook 04). The mean
# ratio is $\int_0^1 \cos(\pi t / 2)\, dt = 2/\pi \approx 0.637$.

# %%
t_grid = torch.linspace(0, 1, 201)
ratios = masking.sample_mask_ratio(N, gen(0))

fig, axes = plt.subplots(1, 2, figsize=(11, 3.3))
plot_curves(t_grid, {"r = cos(pi t / 2)": masking.cosine_schedule(t_grid)}, ax=axes[0],
            xlabel="t", ylabel="mask ratio r", title="The cosine schedule")
axes[1].hist(ratios.numpy(), bins=40, color=CYCLE[0], density=True)
axes[1].axvline(2 / math.pi, color=CYCLE[1], ls="--", label=f"mean 2/pi = {2 / math.pi:.3f}")
axes[1].set_xlabel("r")
axes[1].set_ylabel("density")
axes[1].set_title(f"r of {N} sampled training examples", fontsize=10)
axes[1].legend(fontsize=8, frameon=False)
fig.tight_layout()
plt.show()

print(f"sampled mean r = {ratios.mean():.4f}")
assert masking.cosine_schedule(0.0) == 1.0 and abs(masking.cosine_schedule(1.0)) < 1e-12
assert abs(ratios.mean().item() - 2 / math.pi) < 4 * 0.31 / math.sqrt(N)   # 4 standard errors

# %% [markdown]
# ## Step 2 · The two stages of the 2D mask
#
# At $r = 0.4$: the temporal stage picks $\mathrm{round}(0.4 \cdot 8) = 3$ whole frames (blue); the spatial stage
# picks $\mathrm{round}(0.4 \cdot 7) = 3$ dimensions in each of the other 5 frames (orange). The union hides
# $3 \cdot 7 + 5 \cdot 3 = 36$ of the 56 tokens.

# %%
r = 0.4
mask, temporal, spatial = masking.temporal_spatial_mask(1, T, D, r, gen(1), return_stages=True)
plot_mask_row([temporal[0], spatial[0], mask[0]],
              ["stage 1: temporal", "stage 2: spatial", "union (the training mask)"],
              temporal=[temporal[0], None, temporal[0]], suptitle=f"The paper's 2D mask at r = {r}, T = {T}, D = {D}")
plt.show()

frames, per_frame = round(r * T), round(r * D)
print(f"frames masked: {int(temporal[0].all(dim=1).sum())}, tokens per other frame: "
      f"{spatial[0].sum(dim=1)[~temporal[0, :, 0]].tolist()}, total: {int(mask.sum())} of {T * D}")
assert temporal[0].all(dim=1).sum() == frames == 3
assert torch.all(spatial[0].sum(dim=1)[~temporal[0, :, 0]] == per_frame)
assert mask.sum() == frames * D + (T - frames) * per_frame == 36

# %% [markdown]
# ## Step 3 · 1D and 2D side by side
#
# Three schemes at the same four values of $t$:
# - **2D** (the paper): whole frames, then a fixed number of dimensions in every other frame;
# - **1D** (InterMask-style, the "conventional 1D random masking" the paper cites as its baseline, Javed et al.
#   2024): $\mathrm{round}(rTD)$ positions anywhere, each chosen independently of the grid's axes;
# - **1D, matched**: as many positions as 2D hides, but anywhere. It separates the *shape* of the mask from
#   its *amount*.

# %%
ts = [0.2, 0.4, 0.6, 0.8]
fig, axes = plt.subplots(3, len(ts), figsize=(13, 7.2))
counts = {}
for row, (scheme, label) in enumerate(SCHEMES.items()):
    masks, titles, stages = [], [], []
    for col, t in enumerate(ts):
        r = masking.cosine_schedule(t)
        if scheme == "2d":
            m, tm, _ = masking.temporal_spatial_mask(1, T, D, r, gen(10 + col), return_stages=True)
            stages.append(tm[0])
        else:
            m = masking.make_mask(scheme, 1, T, D, r, gen(10 + col))
            stages.append(None)
        masks.append(m[0])
        counts[scheme, t] = int(m.sum())
        titles.append(f"t={t}, r={r:.2f}: {int(m.sum())} masked")
    plot_mask_row(masks, titles, temporal=stages, axes=axes[row], row_label=label)
fig.suptitle("1D against 2D masks on the T x D action-token grid (blue: whole frames of the temporal stage)", fontsize=11)
fig.tight_layout()
plt.show()

for t in ts:
    assert counts["2d", t] >= counts["1d", t], "at the same r the 2D union hides at least as much"
    assert counts["1d_matched", t] == counts["2d", t]

# %% [markdown]
# ## Step 4 · How much each scheme hides
#
# The counts are fixed by $r$, so the masked fraction is a step function of $t$. 1D hides $\approx r$. 2D hides
# $\mathrm{round}(rT)\,D + (T - \mathrm{round}(rT))\,\mathrm{round}(rD)$ tokens, about $1 - (1 - r)^2$ of the grid:
# at $r = 0.5$ about 75%, not 50% (here 44 of the 56 tokens: the counts round half up). (One exception: below $r = 1/(2T)$ both counts round to zero and 2D
# hides only the single token of the at-least-one rule, while 1D may hide two or three.) Averaged over training ($t \sim U(0,1)$) 2D hides about 77% and 1D about
# 64%. A 1D-against-2D ablation at the same $r$ therefore changes two things at once; the matched 1D mask
# changes only the shape. The dots are measured on sampled masks, the lines are the exact counts.

# %%
r_grid = masking.cosine_schedule(t_grid.double())
exact = {
    "2D (exact)": masking.temporal_spatial_mask_count(r_grid, T, D) / (T * D),
    "1D (exact)": masking.random_mask_1d_count(r_grid, T, D) / (T * D),
    "r": r_grid, "1 - (1 - r)^2": 1 - (1 - r_grid) ** 2,
}
ax = plot_curves(t_grid, exact, xlabel="t", ylabel="masked fraction of the grid",
                 title=f"Masked fraction against t (T={T}, D={D})", styles={"r": ":", "1 - (1 - r)^2": "--"})
t_samples = torch.rand(N, generator=gen(2), dtype=torch.float64)
r_samples = masking.cosine_schedule(t_samples)
sampled = {s: masking.make_mask(s, N, T, D, r_samples, gen(3)).double().mean(dim=(1, 2)) for s in SCHEMES}
edges = torch.linspace(0, 1, 11)
centres = (edges[1:] + edges[:-1]) / 2
which = torch.bucketize(t_samples, edges[1:-1])
for s, colour, marker in (("2d", CYCLE[0], "o"), ("1d", CYCLE[1], "s"), ("1d_matched", CYCLE[4], "x")):
    ax.plot(centres, [sampled[s][which == k].mean() for k in range(10)], marker, color=colour, label=f"{SCHEMES[s]} (sampled)")
ax.legend(fontsize=7, frameon=False)
plt.show()

expected = {s: masking.expected_masked_fraction(s, T, D) for s in SCHEMES}
for s in SCHEMES:
    print(f"{SCHEMES[s]:>22}: expected masked fraction {expected[s]:.3f}, sampled {sampled[s].mean():.3f}")
low = r_grid < 1 / (2 * T)          # round(rT) = 0 and round(rD) = 0: 2D falls back to one token
assert torch.all(exact["2D (exact)"][~low] >= exact["1D (exact)"][~low])
assert torch.all(masking.temporal_spatial_mask_count(r_grid[low], T, D) == 1)
assert expected["2d"] > expected["1d"] + 0.1 and expected["1d_matched"] == expected["2d"]
assert all(abs(sampled[s].mean().item() - expected[s]) < 0.01 for s in SCHEMES)

# %% [markdown]
# ## Step 5 · The structure: whole frames and whole dimensions
#
# The paper's claim is about *shape*: a whole masked frame forces the model to infer an action from its
# neighbours in **time** (temporal dependency); a partly masked frame forces it to infer the hidden dimensions
# from the **other dimensions of the same step** (inter-dimensional coupling). How often does each scheme
# create these situations, over the training distribution of $t$?

# %%
stats = {s: masking.mask_structure(masking.make_mask(s, N, T, D, r_samples, gen(4))) for s in SCHEMES}
table = {s: {"masked fraction": st["fraction"].mean().item(),
             "whole frames per grid": st["whole_frames"].double().mean().item(),
             "P(>= 1 whole frame)": (st["whole_frames"] > 0).double().mean().item(),
             "whole dimensions per grid": st["whole_dims"].double().mean().item(),
             "P(>= 1 whole dimension)": (st["whole_dims"] > 0).double().mean().item()} for s, st in stats.items()}
print(f"{'':>26}" + "".join(f"{SCHEMES[s]:>22}" for s in SCHEMES))
for key in table["2d"]:
    print(f"{key:>26}" + "".join(f"{table[s][key]:>22.3f}" for s in SCHEMES))

# whole frames against t, and at one moderate ratio the masked count of each frame
whole_by_t = {s: [stats[s]["whole_frames"][which == k].double().mean().item() for k in range(10)] for s in SCHEMES}
r = 0.4
per_frame = {s: masking.make_mask(s, N, T, D, r, gen(5)).sum(dim=2) for s in SCHEMES}
fig, axes = plt.subplots(1, 2, figsize=(12, 3.5))
plot_curves(centres, {SCHEMES[s]: whole_by_t[s] for s in SCHEMES}, ax=axes[0], xlabel="t (bins of 0.1)",
            ylabel="whole frames per grid", title=f"Whole masked frames (of T = {T}) against t")
bins = np.arange(D + 2) - 0.5
for i, s in enumerate(SCHEMES):
    axes[1].hist(per_frame[s].flatten().numpy(), bins=bins + (i - 1) * 0.25, rwidth=0.25, density=True,
                 color=CYCLE[i], label=SCHEMES[s])
axes[1].set_xlabel(f"masked tokens in one frame (of D = {D})")
axes[1].set_ylabel("share of frames")
axes[1].set_title(f"Per-frame masked count at r = {r}", fontsize=10)
axes[1].legend(fontsize=8, frameon=False)
fig.tight_layout()
plt.show()

whole_at_r = {s: per_frame[s].eq(D).sum(dim=1).double().mean().item() for s in SCHEMES}
print(f"whole frames per grid at r = {r}: " + ", ".join(f"{SCHEMES[s]} {whole_at_r[s]:.2f}" for s in SCHEMES))
assert table["2d"]["P(>= 1 whole frame)"] > table["1d_matched"]["P(>= 1 whole frame)"] + 0.1
assert table["2d"]["whole frames per grid"] > table["1d_matched"]["whole frames per grid"]
assert whole_at_r["2d"] == round(r * T) and whole_at_r["1d_matched"] < 1, "at a moderate ratio only 2D leaves whole gaps"
assert set(per_frame["2d"].unique().tolist()) == {round(r * D), D}, "2D: a frame is either whole or round(rD)"
assert len(per_frame["1d_matched"].unique()) > 3, "1D spreads the count over frames at random"


# %% [markdown]
# Read the table and the curves: at the same amount hidden (2D against matched 1D), 2D leaves whole gaps in
# time at every ratio with $\mathrm{round}(rT) \ge 1$, while 1D scatters its tokens and leaves whole frames only once nearly everything is
# masked (at high $r$ both hide almost the whole grid, which is why the averages are closer than the curves).
# Every frame 2D does not remove keeps exactly $D - \mathrm{round}(rD)$ visible dimensions. Whole *dimensions*
# are about as common under 2D as under matched 1D: the paper's spatial stage draws its dimensions
# independently per frame, so it adds no structure along that axis. Whether this structure helps a
# policy is an empirical question: notebooks 04 and 07 train with each scheme and compare.
#
# ## Exercise · Implement the temporal stage
#
# Write `temporal_stage(batch, T, ratio, generator)`: for each sample choose $\mathrm{round}(rT)$ frames uniformly at
# random and return a bool tensor of shape `(batch, T)`, True for chosen frames. `ratio` is a float or a
# `(batch,)` tensor. Round half up (`floor(x + 0.5)`), and draw every random number from `generator`.
# Hint: give each frame a random score (`torch.rand(batch, T, generator=generator)`) and keep the $k$ lowest;
# with $k$ a `(batch, 1)` tensor, a frame is chosen where its rank among the scores (`argsort().argsort()`) is below $k$.

# %%
# EXERCISE: temporal_stage
def temporal_stage(batch, T, ratio, generator=None):
    # YOUR CODE HERE: a bool (batch, T) tensor with round(r T) True frames per sample
    raise NotImplementedError


# %%
result = check_temporal_stage(temporal_stage)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message


# %% [markdown]
# The checker is itself checked: the library's `masking.temporal_stage` passes, and a version that always takes
# the *first* frames (right count, no randomness) is caught.

# %%
def first_frames(batch, T, ratio, generator=None):
    k = masking.temporal_spatial_counts(ratio if isinstance(ratio, torch.Tensor) else torch.full((batch,), float(ratio)), T, 1)[0]
    return torch.arange(T)[None, :] < k[:, None]


reference, not_random = check_temporal_stage(masking.temporal_stage), check_temporal_stage(first_frames)
print("library:", reference)
print("first frames:", not_random)
assert reference.passed and not_random.status == "wrong"

# %% [markdown]
# ## Summary
#
# - Training draws $t \sim U(0,1)$ and masks with ratio $r = \cos(\pi t/2)$ (mean $2/\pi$).
# - The paper's 2D mask = $\mathrm{round}(rT)$ whole frames $\cup$ $\mathrm{round}(rD)$ dimensions in every other frame;
#   it hides about $1-(1-r)^2$ of the grid, more than 1D at the same $r$ (77% against 64% on average here).
# - Compare 2D with **1D at a matched count** to test shape rather than amount: 2D hides whole frames far more
#   often and leaves a fixed number of visible dimensions in each other frame.
#
# **Next:** 03 · Bridge Attention: how the expert that fills these masks reads every layer of the VLM.
