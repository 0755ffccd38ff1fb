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
# # 01 · The action tokenizer
#
# A robot acts in continuous numbers: "move the hand 1.3 cm left, close the gripper". TS-Mask VLA, like
# OpenVLA and other token VLAs, turns every such number into a **token**, one of $V = 256$ symbols, so that an
# action chunk becomes a $T \times D$ grid of tokens that can be masked and predicted like words.
#
# **You will learn**
# 1. why actions are first *normalised* per dimension to $[-1, 1]$, and how the statistics are fitted;
# 2. the paper's **257 bin edges**, left-closed bins, and why `linspace(-1, 1, 256)` is a classic off-by-one;
# 3. to encode and decode actions, and the **quantisation error**: its histogram, its bound $1/V$, and how it
#    changes with $V$;
# 4. why the paper chose uniform bins and not a VQ-VAE codebook, measured on real-looking actions;
# 5. to write the encoder yourself (exercise with a check function).
#
# **Time:** about 20 s in full, 13 s in fast mode. **Needs:** notebook 00's set-up check.
#
# **In the paper** (Sec. "Uniform Quantized Action Tokenization"): each normalised scalar
# $\hat a_i \in [-1, 1]$ "is independently quantized into one of $V=256$ uniform bins [...] define 257 bin edges
# $e_j = -1 + \frac{2j}{256},\ j = 0, \ldots, 256$. We use left-closed and right-open bins $[e_j, e_{j+1})$ (with
# the last bin including the right endpoint) [...] During decoding, we map token $q$ back to the corresponding
# bin center."  The code: `tsmask_lite/tokenizer.py`.

# %%
import matplotlib.pyplot as plt
import numpy as np
import torch

from tsmask_lite.course.exercises import check_encode_scalar
from tsmask_lite.course.synthetic import action_chunks, pick_place_actions, smooth_trajectory
from tsmask_lite.course.viz import CYCLE, plot_curves, plot_token_grid
from tsmask_lite.course.vq_baseline import fit_chunk_codebook, vq_decode, vq_encode
from tsmask_lite.tokenizer import ActionNormalizer, UniformActionTokenizer
from tsmask_lite.utils.runtime import fast_mode, seed_everything

FAST = fast_mode()                      # TSMASK_FAST=1 shrinks the data below; every step still runs
seed_everything(0)
NUM_EPISODES = 40 if FAST else 400      # synthetic pick-and-place episodes
NUM_SAMPLES = 20_000 if FAST else 500_000
tok = UniformActionTokenizer(num_bins=256)
print(tok, "| fast mode:", FAST)

# %% [markdown]
# ## Step 1 · A smooth made-up trajectory
#
# Start with something simple: $T = 48$ time steps of a $D = 3$ dimensional signal that is already inside
# $[-1, 1]$, as if normalised. Each dimension is a mix of slow sines.

# %%
T_demo, D_demo = 48, 3
trajectory = smooth_trajectory(T_demo, D_demo, seed=1)
ax = plot_curves(np.arange(T_demo), {f"dimension {d}": trajectory[:, d] for d in range(D_demo)},
                 xlabel="time step t", ylabel="normalised action", title="A made-up smooth action trajectory")
ax.set_ylim(-1.05, 1.05)
plt.show()
assert trajectory.shape == (T_demo, D_demo) and np.abs(trajectory).max() <= 1

# %% [markdown]
# ## Step 2 · Real-looking actions, and normalisation
#
# Real actions are not in $[-1, 1]$. A pick-and-place expert emits end-effector deltas of a couple of
# centimetres per step and a gripper command of $\pm 1$. Every dimension has its own scale, so the course
# fits a per-dimension affine map, `ActionNormalizer`, on the dataset:
#
# $$\hat a = \mathrm{clip}\left(2\,\frac{a - \mathrm{low}}{\mathrm{high} - \mathrm{low}} - 1,\ -1,\ 1\right),$$
#
# with low/high the **1st and 99th percentiles** (as OpenVLA and VLA-Adapter do; `method="minmax"` uses the
# extremes). Percentiles spend the 256 bins on where the data are, at the price of clipping the rarest 2%.
# The statistics travel with the dataset and the checkpoint (`to_dict()`), because a policy's decoded tokens
# must be unnormalised with the very statistics it was trained with.

# %%
episodes = pick_place_actions(NUM_EPISODES, seed=0)
actions = np.concatenate(episodes)                       # (steps, 4): dx, dy, dz [m], gripper
names = ["dx [m]", "dy [m]", "dz [m]", "gripper"]
normalizer = ActionNormalizer.fit(actions, method="quantile")
normalized = normalizer.normalize(actions)

fig, axes = plt.subplots(2, 4, figsize=(12, 4.4))
for d in range(4):
    axes[0, d].hist(actions[:, d], bins=60, color=CYCLE[0])
    axes[0, d].set_title(f"raw {names[d]}", fontsize=9)
    axes[1, d].hist(normalized[:, d], bins=60, color=CYCLE[1])
    axes[1, d].set_title(f"normalised {names[d].split()[0]}", fontsize=9)
    axes[1, d].set_xlabel("value")
axes[0, 0].set_ylabel("count")
axes[1, 0].set_ylabel("count")
fig.suptitle(f"{len(episodes)} pick-and-place episodes, {len(actions)} actions: before and after normalisation", fontsize=10)
fig.tight_layout()
plt.show()

clipped = (np.abs(normalized) == 1).mean(axis=0)
print("normaliser statistics:", {k: np.round(v, 4).tolist() if isinstance(v, list) else v for k, v in normalizer.to_dict().items()})
print("fraction at +-1 per dimension:", np.round(clipped, 3),
      "(the gripper's +-1 are its own bounds, nothing is cut there)")
assert normalized.min() >= -1 and normalized.max() <= 1
assert np.all(clipped[:3] < 0.03), "about 1% falls below the 1st and 1% above the 99th percentile"
assert ActionNormalizer.from_dict(normalizer.to_dict()).to_dict() == normalizer.to_dict()

# %% [markdown]
# ## Step 3 · The 257 edges
#
# $V$ bins need $V + 1$ edges. The paper's edges are $e_j = -1 + 2j/256$ for $j = 0..256$: the first is $-1$, the
# last $+1$, the width of every bin is $2/256 = 1/128$. A bin is **left-closed**: $e_j$ belongs to bin $j$, the
# number just below it to bin $j - 1$. The right end $+1$ would open a 257th bin, so the last bin is closed.
#
# A common slip: `np.linspace(-1, 1, 256)` as edges gives only **255** bins (OpenVLA's tokenizer does this).

# %%
edges = tok.bin_edges
print("number of edges:", len(edges), "| first three:", edges[:3], "| last:", edges[-1])
print("bins from linspace(-1, 1, 256) used as edges:", len(np.linspace(-1, 1, 256)) - 1)

fig, ax = plt.subplots(figsize=(10, 1.8))
zoom = edges[:9]
ax.vlines(zoom, 0, 1, color=CYCLE[0])
for j in range(8):
    ax.text((zoom[j] + zoom[j + 1]) / 2, 0.5, f"bin {j}", ha="center", fontsize=8)
    ax.plot(zoom[j], 0.05, "o", color=CYCLE[0])                       # closed at the left
ax.set_yticks([])
ax.set_xlabel("normalised action value (the first 8 of 256 bins; a dot marks the closed left end)")
ax.set_title("Uniform bins over [-1, 1]: edges e_j = -1 + 2j/256", fontsize=10)
plt.show()

assert len(edges) == 257 and edges[0] == -1 and edges[-1] == 1
assert np.allclose(np.diff(edges), 2 / 256)
assert tok.encode(np.array([edges[5]]))[0] == 5 and tok.encode(np.nextafter(np.array([edges[5]]), -2))[0] == 4
assert tok.encode(np.array([1.0]))[0] == 255, "the last bin includes +1"

# %% [markdown]
# ## Step 4 · Encoding and decoding
#
# `encode` maps a value to the index $j$ with $e_j \le \hat a < e_{j+1}$; `decode` maps index $j$ back to the
# bin centre $-1 + (2j + 1)/256$. Both take NumPy arrays or torch tensors and give back the same kind. Below,
# the first 8 steps of the smooth trajectory as the $T \times D$ token grid the rest of the course works on,
# then the decoded signal: a fine staircase over the original.

# %%
tokens = tok.encode(trajectory)                  # int64, same shape
decoded = tok.decode(tokens)                     # float32 bin centres
print("first frame:", trajectory[0].round(4), "-> tokens", tokens[0], "-> decoded", decoded[0])

fig, axes = plt.subplots(1, 2, figsize=(12, 3.2), gridspec_kw={"width_ratios": [1, 2]})
plot_token_grid(np.zeros((8, D_demo), bool), ax=axes[0], tokens=tokens[:8], title="tokens of the first 8 steps", legend=False)
for d in range(D_demo):
    axes[1].plot(trajectory[:, d], color=CYCLE[d], lw=1, label=f"original d={d}")
    axes[1].step(np.arange(T_demo), decoded[:, d], where="mid", color=CYCLE[d], lw=2, alpha=0.5, label=f"decoded d={d}")
axes[1].set_xlabel("time step t")
axes[1].set_ylabel("normalised action")
axes[1].set_title("decode(encode(x)): indistinguishable at this scale", fontsize=10)
axes[1].legend(fontsize=7, ncol=3, frameon=False)
fig.tight_layout()
plt.show()

torch_tokens = tok.encode(torch.from_numpy(trajectory))
assert tokens.dtype == np.int64 and tokens.min() >= 0 and tokens.max() <= 255
assert isinstance(torch_tokens, torch.Tensor) and torch.equal(torch_tokens, torch.from_numpy(tokens))
assert np.abs(decoded - trajectory).max() <= 1 / 256

# %% [markdown]
# ## Step 5 · The quantisation error
#
# Every value inside a bin decodes to the bin's centre, so the error is at most half a bin width:
# $\frac{1}{2}\cdot\frac{2}{V} = \frac{1}{V} = \frac{1}{256}$. For values spread over the bin it is uniform on
# $[-1/V, 1/V]$, with RMS $\frac{1}{V\sqrt{3}}$ (a uniform error on $[-a, a]$ has RMS $a/\sqrt{3}$). More bins, less error, but a larger output layer (one logit
# per bin per token) and rarer training examples per bin.

# %%
rng = np.random.default_rng(0)
x = rng.uniform(-1, 1, NUM_SAMPLES)
error = tok.decode(tok.encode(x)) - x

bins_list = [16, 32, 64, 128, 256, 512, 1024]
max_err, rms_err = [], []
for V in bins_list:
    t = UniformActionTokenizer(V)
    e = t.decode(t.encode(x)).astype(np.float64) - x
    max_err.append(np.abs(e).max())
    rms_err.append(np.sqrt((e ** 2).mean()))

fig, axes = plt.subplots(1, 2, figsize=(11, 3.4))
axes[0].hist(error * 256, bins=50, color=CYCLE[0])
axes[0].set_xlabel("error x 256 (in units of 1/V)")
axes[0].set_ylabel("count")
axes[0].set_title(f"V = 256: error of {NUM_SAMPLES:,} uniform values", fontsize=10)
plot_curves(bins_list, {"max |error|": max_err, "bound 1/V": 1 / np.array(bins_list),
                        "RMS error": rms_err, "1/(V sqrt 3)": 1 / (np.array(bins_list) * np.sqrt(3))},
            ax=axes[1], xlabel="number of bins V", ylabel="error (normalised units)",
            title="Error against V", styles={"bound 1/V": "--", "1/(V sqrt 3)": ":"})
axes[1].set_xscale("log", base=2)
axes[1].set_yscale("log")
fig.tight_layout()
plt.show()

print(f"V=256: max |error| = {np.abs(error).max():.6f}  (bound {1/256:.6f}),  RMS = {np.sqrt((error**2).mean()):.6f}")
assert np.abs(error).max() <= tok.max_error == 1 / 256
assert all(m <= 1 / V + 1e-12 for m, V in zip(max_err, bins_list))
assert np.allclose(rms_err, 1 / (np.array(bins_list) * np.sqrt(3)), rtol=0.02)

# %% [markdown]
# What does $1/256$ mean for the robot? Unnormalising multiplies by half the fitted range of each dimension,
# so the error in real units is $\frac{\mathrm{high} - \mathrm{low}}{2} \cdot \frac{1}{256}$, plus whatever the
# clipping cut off.

# %%
round_trip = normalizer.unnormalize(tok.decode(tok.encode(normalized)).astype(np.float64))
inside = (actions >= normalizer.low) & (actions <= normalizer.high)   # not clipped, per dimension
real_error = np.where(inside, np.abs(round_trip - actions), 0).max(axis=0)
bound = (normalizer.high - normalizer.low) / 2 / 256
for d in range(4):
    print(f"{names[d]:>8}: max error {real_error[d]:.2e} (bound {bound[d]:.2e})")
print(f"hand position error per step: at most {real_error[:3].max() * 1000:.3f} mm")
assert np.all(real_error <= bound * (1 + 1e-9))

# %% [markdown]
# ## Step 6 · Bad input is an error, not a silent token
#
# A NaN from a diverged controller, an action that was never normalised, or a `[MASK]` id left in a grid
# would otherwise become a plausible-looking token. The tokenizer refuses them and says why.

# %%
problems = {
    "NaN": np.array([0.1, np.nan]),
    "not normalised": np.array([0.02, 3.5]),
    "integers": np.array([1, 2]),
}
for label, bad in problems.items():
    try:
        tok.encode(bad)
    except (ValueError, TypeError) as exc:
        print(f"{label:>15}: {type(exc).__name__}: {exc}")
    else:
        raise AssertionError(f"{label} was accepted")
try:
    tok.decode(np.array([3, 256]))          # the expert reserves id V = 256 for [MASK] (notebook 03): not a bin
except ValueError as exc:
    print(f"{'mask id':>15}: {exc}")
else:
    raise AssertionError("a [MASK] id was decoded")

# %% [markdown]
# ## Step 7 · Why uniform bins and not a VQ-VAE?
#
# Many token VLAs learn a codebook (VQ-VAE) that maps a whole action chunk to a few codes: a codebook is a set of
# prototype chunks, and a chunk is replaced by the index of its nearest prototype. The paper declines:
# "VQ-VAE typically introduces strong compression over action sequences, which can overly compress temporal
# dependencies and inter-dimensional coupling, leading to the loss of fine-grained spatio-temporal information
# critical for action generation." Uniform bins keep one token per scalar: the grid keeps its time and
# dimension axes (which the 2D masks of notebook 02 need), no training is required, and the error is bounded.
#
# A quick measurement of the compression argument: a k-means codebook (the heart of a VQ-VAE, without the
# encoder network) with 256 codes over whole $8 \times 4$ chunks of our pick-and-place actions gives **one**
# token per chunk; the uniform tokenizer gives 32 tokens per chunk with 256 values each.

# %%
T_chunk = 8
chunks = action_chunks([normalizer.normalize(ep) for ep in episodes], T_chunk, stride=2)
perm = np.random.default_rng(0).permutation(len(chunks))
split = int(0.8 * len(chunks))
train_chunks, test_chunks = chunks[perm[:split]], chunks[perm[split:]]
num_codes = min(256, len(train_chunks))
codebook = fit_chunk_codebook(train_chunks, num_codes=num_codes, iters=10 if FAST else 25, seed=0)
vq_error = np.abs(vq_decode(vq_encode(test_chunks, codebook), codebook, T_chunk, 4) - test_chunks)
uniform_error = np.abs(tok.decode(tok.encode(test_chunks)) - test_chunks)

fig, ax = plt.subplots(figsize=(6, 3.2))
ax.hist(vq_error.ravel(), bins=np.linspace(0, 1, 60), color=CYCLE[1], alpha=0.8, label=f"VQ, {num_codes} codes: 1 token / chunk")
ax.hist(uniform_error.ravel(), bins=np.linspace(0, 1, 60), color=CYCLE[0], alpha=0.8, label="uniform, V=256: 32 tokens / chunk")
ax.set_yscale("log")
ax.set_xlabel("|decoded - true| per scalar (normalised units)")
ax.set_ylabel("count")
ax.set_title(f"{len(test_chunks)} held-out 8 x 4 chunks", fontsize=10)
ax.legend(fontsize=8, frameon=False)
plt.show()

print(f"mean |error|: VQ {vq_error.mean():.4f} vs uniform {uniform_error.mean():.5f}  "
      f"({vq_error.mean() / uniform_error.mean():.0f}x larger); max: VQ {vq_error.max():.3f} vs uniform {uniform_error.max():.5f}")
assert uniform_error.max() <= 1 / 256
assert vq_error.mean() > 5 * uniform_error.mean(), "a chunk codebook loses fine detail that per-scalar bins keep"


# %% [markdown]
# The comparison is not about size alone (a VQ with many codes per chunk does better); it is that a chunk
# code has no $T \times D$ structure left to mask, and fine details such as the exact step the gripper closes
# are averaged into the nearest code.
#
# ## Exercise · Write the encoder
#
# Fill in `encode_scalar(x)` for $V = 256$: return the integer $j$ with $e_j \le x < e_{j+1}$, and 255 for
# $x = 1$. Use only arithmetic or a search over edges (no `tok.encode`). Then run the check. It says
# "correct", shows the first input it gets wrong, or says "not attempted yet" while the stub is untouched.
#
# One subtlety is rounding, not the bin rule: `(x + 1) * 128` is computed in floating point, so for an $x$ one float
# step below an edge (such as $x = -0.3125 - 2^{-54}$, just below $e_{88} = -0.3125$) the product rounds to exactly
# 88 and lands in the next bin, while a search over the stored edges (the library uses `np.searchsorted`) gives 87.
# The checker's probes keep at least $10^{-9}$ away from every edge they do not sit on, so either way passes.

# %%
# EXERCISE: encode_scalar
def encode_scalar(x: float) -> int:
    # YOUR CODE HERE: the bin index of x in [-1, 1] under the paper's 257 edges
    raise NotImplementedError


# %%
result = check_encode_scalar(encode_scalar)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message

# %% [markdown]
# The checker itself is tested: the library's encoder passes, and the most common mistake, `int((x + 1) * 128)`,
# is caught at $x = 1$.

# %%
reference = check_encode_scalar(lambda x: int(tok.encode(np.array([x]))[0]))
common_mistake = check_encode_scalar(lambda x: int((x + 1) * 128))
print("library:", reference)
print("int((x + 1) * 128):", common_mistake)
assert reference.passed and common_mistake.status == "wrong"

# %% [markdown]
# ## Summary
#
# - Actions are normalised per dimension to $[-1, 1]$ (1st/99th percentiles, clipped); the statistics travel
#   with data and checkpoints.
# - 257 edges $e_j = -1 + 2j/256$, left-closed bins, the last closed at $+1$; decode to centres. The round trip
#   errs by at most $1/V = 1/256$, RMS $1/(V\sqrt 3)$; on our pick-and-place deltas that is well under a
#   millimetre per step.
# - Uniform per-scalar tokens keep the $T \times D$ grid intact; a chunk codebook compresses it away.
#
# **Next:** [02 · Masking, 1D against 2D](02_masking_1d_vs_2d.ipynb): which tokens of that grid to hide
# during training, and why the paper hides whole frames.
