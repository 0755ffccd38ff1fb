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
# # 09 · Where parallel decoding wins: from course scale to paper scale
#
# ReMask decodes a chunk in I = 8 iterations over all T x D = 32 tokens, 7 expert passes (the first iteration
# keeps no token, so the second reuses its logits: notebook 04); an autoregressive head needs 32 passes of one
# token each. The paper's speed argument is that a pass over 32 tokens costs about what a pass over one costs. On
# the course's 607k-parameter model on a CPU, ReMask is only 1.6-2x faster (README's heads table, RESULTS.md). This notebook shows why, and when
# the paper's regime holds, with a cost model whose constants you measure on your own machine.
#
# **You will learn**
# 1. what one pass costs: arithmetic, weight reads, and the overhead of every operation and module call;
# 2. how to measure the cost model's constants with micro-benchmarks;
# 3. why the course's passes are mostly overhead, counting their operations;
# 4. how ReMask and autoregressive decoding compare from the course's size to the paper's Qwen2.5-0.5B shape,
#    measured and predicted;
# 5. what the model predicts for a GPU, where the paper's argument is made.
#
# **Time:** about 20 s (fast mode takes fewer timing repeats; the seven-minute scale bench is read from
# `data/results/bench/scales.json`). **Needs:** notebook 04 (ReMask) and 07 (the three heads compared).
#
# **In the paper:** "Training and Inference": ReMask refines all tokens in parallel over I iterations.
# The code: `tsmask_lite/utils/cost_model.py`, `tsmask_lite/experiments/scales.py`,
# `python -m tsmask_lite.bench --scales ...`.

# %%
import json
from pathlib import Path

from tsmask_lite.utils.runtime import fast_mode, seed_everything

FAST = fast_mode()                      # TSMASK_FAST=1: fewer timing repeats in Step 2
seed_everything(0)

import matplotlib.pyplot as plt
import numpy as np
import torch

from tsmask_lite.course.exercises import check_product_ms
from tsmask_lite.course.viz import CYCLE
from tsmask_lite.experiments.scales import decoders, random_observation
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.utils.cost_model import GPU_SPECS, gpu_constants, measure_host, profile
from tsmask_lite.utils.timing import interleaved_median_ms

SHIPPED = Path("../data/checkpoints/policy/tsmask_policy.safetensors")
SCALES = Path("../data/results/bench/scales.json")
print(f"fast mode: {FAST}, torch threads: {torch.get_num_threads()}")

# %% [markdown]
# ## Step 1 · What a pass costs
#
# An *operation* here is one call into aten, torch's kernel library. Every operation of a pass does some work and
# pays a fixed price for being an operation at all (dispatch, allocation); every `nn.Module` call adds Python of
# its own. A matrix product's work is the slower of its arithmetic, $F$ FLOPs at rate $P$, and reading its $W$
# bytes of weights at bandwidth $B$, unless its weights are still in the cache (below); a convolution's likewise,
# at its own rate $P_\text{conv}$ (faster per map on a batch of maps); element-wise work
# costs per element written, $E\,c_\text{elem}$. Each operation's fixed price $c_\text{op}(o)$ is $c_\text{view}$
# for a view (it writes nothing) and $c_\text{op}$ for any other. Summed over the operations $o$ of the pass, with
# $N_\text{modules}$ module calls:
#
# $$ t_\text{pass} = \sum_{o\,\in\,\text{products}} \max\!\Big(\frac{F_o}{P(m_o)}, \frac{W_o}{B}\Big)
#    + \sum_{o\,\in\,\text{convolutions}} \max\!\Big(\frac{F_o}{P_\text{conv}(r_o)}, \frac{W_o}{B}\Big)
#    + \sum_{o\,\in\,\text{others}} E_o\,c_\text{elem} + \sum_o c_\text{op}(o) + N_\text{modules}\,c_\text{module} $$
#
# A product with few rows $m$ (a pass over 32 tokens has 32) runs below the peak rate, so $P$ depends on $m$.
# Whichever term of the max is larger names the regime: *bandwidth-bound* when reading the weights takes longer,
# *compute-bound* when the arithmetic does. What decides is the *arithmetic intensity*, FLOPs per byte read. A
# float32 weight is 4 bytes and each token does 2 FLOPs with it, so a one-token pass does 0.5 FLOPs per byte and a
# 32-token pass 16. A machine whose balance $P / B$ is $k$ FLOPs per byte is bandwidth-bound at intensities below
# $k$ and compute-bound above it. `measure_host` measures the constants on your machine (its products read their
# weights from a pool larger than the caches, as a model's come from memory). One exception: weights read again
# before the decoder has read more than the last-level cache holds are still there, so that product's term is
# $F/P_c(m)$, its rate on a cache-resident matrix. The autoregressive head's 32 one-token passes reread the same weights; at
# the course's size they fit.

# %%
host = measure_host(threads=1, repeats=20)         # about 3 s; the same in fast mode (fewer repeats are too noisy)
rows = np.array([m for m, _ in host.flop_rate])
rates = np.array([r for _, r in host.flop_rate]) / 1e9
print(f"bandwidth {host.bandwidth / 1e9:.1f} GB/s, conv {host.conv_rate / 1e9:.1f} GFLOP/s, "
      f"{host.element_s * 1e9:.2f} ns per element, {host.op_overhead_s * 1e6:.1f} us per operation, "
      f"{host.view_overhead_s * 1e6:.2f} us per view, {host.module_overhead_s * 1e6:.1f} us per module call")
print(f"balance: {host.rate(1024) / host.bandwidth:.1f} FLOPs per byte at the peak rate, "
      f"{host.rate(32) / host.bandwidth:.1f} at 32 rows")
if host.cache_bytes:
    print(f"last-level cache {host.cache_bytes / 2 ** 20:.0f} MiB: a one-row product runs at "
          f"{host.rate(1, cached=True) / 1e9:.1f} GFLOP/s from it, {host.rate(1) / 1e9:.1f} from memory")
fig, ax = plt.subplots(figsize=(5, 3))
ax.semilogx(rows, rates, "o-", color=CYCLE[0])
ax.set(xlabel="rows m of an m x 1024 by 1024 x 1024 product", ylabel="GFLOP/s, one thread",
       title="P(m): few rows run far below the peak")
plt.show()
assert rates[-1] > rates[0] and host.bandwidth > 1e9 and host.op_overhead_s > 0

# %% [markdown]
# ## Step 2 · The course's passes are mostly overhead
#
# `profile` runs a callable once under a `TorchDispatchMode` (a hook that sees every aten operation) and counts
# the operations, their FLOPs, the weight bytes they read and the module calls. Here: one chunk decoded three
# ways on the shipped policy's VLM: by its ReMask expert, and by an autoregressive and a regression head of the
# course's size with fresh weights (`scales.decoders`; latency does not depend on the weights). Decoding is greedy
# in all three. PyTorch's fused fast path for the VLM's layers is off, as in the scale bench, so the profile sees
# every operation that runs.

# %%
torch.backends.mha.set_fastpath_enabled(False)      # for this notebook (the scale bench: utils.runtime.layers_op_by_op)
policy, _ = TSMaskPolicy.load(SHIPPED)
fns, modules = decoders(policy.model, policy.num_iters)
obs = random_observation(policy.model.backbone.config)
counts = {name: profile(lambda fn=fn: fn(obs), modules) for name, fn in fns.items()}
with torch.inference_mode():
    timed = interleaved_median_ms({n: lambda fn=fn: fn(obs) for n, fn in fns.items()},
                                  5 if FAST else 20, 2, 1)      # rounds, warm-up calls, threads
print(f"{'decoder':14s} {'ops':>6s} {'modules':>8s} {'MFLOP':>7s} {'measured ms':>12s} {'predicted ms':>13s} "
      f"{'overhead share':>15s}")
for name, p in counts.items():
    overhead = p.overhead_s(host)
    print(f"{name:14s} {p.ops:6d} {p.module_calls:8d} {p.flops / 1e6:7.1f} {timed[name]['median']:12.2f} "
          f"{1e3 * p.predict_s(host):13.2f} {overhead / p.predict_s(host):15.0%}")
assert counts["ar_ms"].ops > 2 * counts["remask_ms"].ops          # 32 one-token passes against 7 full ones

# %% [markdown]
# At width 64 a pass's arithmetic takes microseconds; its hundreds of operations take milliseconds. So ReMask's
# passes over 32 tokens cost about as much as one-token passes. The autoregressive head runs about 3 times as
# many operations as ReMask, and takes about 1.5 times as long on the reference machine, not 3. The gap: ReMask's
# operations work on 32-token tensors (a softmax and arg-max over 256 bins for each), so each costs more than a
# one-token one.
#
# ## Step 3 · From the course's size to the paper's
#
# `python -m tsmask_lite.bench --scales course qwen-6x256 qwen-12x512 qwen2.5-0.5b` times the three decoders at four
# sizes: the course model, two Qwen2-shaped backbones and the paper's Qwen2.5-0.5B shape (24 layers, width 896),
# each with a layer-aligned expert of half the backbone's width (random weights), at batch 1 and 10, on one thread
# and on all. Each point sits beside the cost model's prediction. The JSON comes from the course's 2-core reference
# machine; yours (Step 1) will differ.

# %%
bench = json.loads(SCALES.read_text())
print(f"{'scale':14s} {'params':>8s} {'no emb.':>8s} {'batch':>5s} {'threads':>7s} {'ReMask ms':>10s} {'AR ms':>9s} "
      f"{'AR / ReMask':>11s} {'worst prediction error':>23s}")
for row in bench["scales"]:
    for p in row["points"]:
        worst = max(p["prediction_error"].values(), key=abs)
        sizes = f"{row['params'] / 1e6:7.1f}M {row['params_non_embedding'] / 1e6:7.1f}M"
        print(f"{row['name']:14s} {sizes} {p['batch']:5d} {p['threads']:7d} {p['remask_ms']:10.1f} "
              f"{p['ar_ms']:9.1f} {p['ar_vs_remask']:11.2f} {worst:+23.0%}")
errors = [e for row in bench["scales"] for p in row["points"] for e in p["prediction_error"].values()]
print(f"prediction within 30% at {sum(abs(e) <= 0.3 for e in errors)} of {len(errors)} points, "
      f"under the measurement at {sum(e < 0 for e in errors)}")

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for k, key in enumerate(("remask_ms", "ar_ms", "regression_ms")):
    pts = [(p["predicted_ms"][key], p[key]) for row in bench["scales"] for p in row["points"]]
    axes[0].loglog(*zip(*pts), "o", color=CYCLE[k], label=key.replace("_ms", ""))
lims = np.array([1, 2e4])
axes[0].loglog(lims, lims, "k-", lw=0.8)
axes[0].fill_between(lims, lims / 1.3, lims / 0.7, color="0.8")       # predicted / measured - 1 within 30%
axes[0].set(xlabel="predicted ms", ylabel="measured ms", title="cost model against the bench (grey: 30%)")
axes[0].legend()
params = [row["params_non_embedding"] for row in bench["scales"]]
cpu = [next(p["ar_vs_remask"] for p in row["points"] if p["batch"] == 1 and p["threads"] == 1) for row in bench["scales"]]
axes[1].semilogx(params, cpu, "o-", color=CYCLE[0], label="the reference CPU, one thread, measured")
for k, gpu in enumerate(GPU_SPECS):
    pred = [next(p["ar_vs_remask"] for p in row["gpu_predicted"][gpu] if p["batch"] == 1) for row in bench["scales"]]
    axes[1].semilogx(params, pred, "s^"[k] + "--", color=CYCLE[1 + k], label=f"{gpu}, predicted")
axes[1].axhline(3, color="0.5", lw=0.8)
axes[1].set(xlabel="parameters (embeddings excluded)", ylabel="AR time / ReMask time", ylim=(0, 4),
            title="batch 1 (grey: the 3x line)")
axes[1].legend()
plt.tight_layout()
plt.show()
assert len(bench["scales"]) >= 4 and bench["scales"][-1]["name"] == "qwen2.5-0.5b"

# %% [markdown]
# The constants behind each point were measured in the same rounds as its passes: on a shared machine they drift
# within minutes. Where the model misses, it is at the course's size, whose passes are almost all fixed prices:
# there it prices every operation but a view at one average (RESULTS.md, "Decoding at scale", compares three
# runs).
#
# On one thread ReMask's advantage is small at every size: 1.1-1.4x on the reference machine, 1.2-1.3x at the paper's
# shape. The reason is the reference machine's balance, its peak FLOP rate over its bandwidth: about 4 FLOPs per
# byte on one thread (3 at 32 rows; the JSON's `hosts`, yours printed in Step 1). A 32-token pass does 16, so
# there it is compute-bound: at the paper's shape each of ReMask's 7 passes costs about 3 one-token passes, so it
# saves little. At batch 10 it is worse. Ten one-token passes side by side do 5 FLOPs per byte, so the
# autoregressive head becomes compute-bound too; then the arithmetic decides, and ReMask's expert does 7 times as
# much of it (7 passes over 32 tokens against 32 over one).
# The autoregressive head is faster there at every size on one thread.

# %% [markdown]
# ## Step 4 · What the GPU regime looks like
#
# A GPU does about 20 FLOPs per byte in float32, so by arithmetic and weight reads alone a 32-token pass (16 FLOPs
# per byte) costs what a one-token pass costs, its weight reads: the paper's regime, *if* those two terms are
# what a pass costs. `GPU_SPECS` holds an H100's data-sheet numbers (not measurements), with 67 TFLOP/s assumed at
# every row count. Two ways of driving it are priced. Eager PyTorch: an assumed 6 us per operation, plus this
# machine's Python around every module. A replayed CUDA graph: an assumed 1 us per kernel and no Python. Here are
# the course's profiles from Step 2, priced both ways:

# %%
gpus = {name: gpu_constants(name, host) for name in GPU_SPECS}
for name, p in counts.items():
    priced = "   ".join(f"{g}: {1e3 * p.predict_s(c):6.2f} ms" for g, c in gpus.items())
    print(f"course {name:14s} this CPU: {1e3 * p.predict_s(host):6.2f} ms   {priced}")
print(json.dumps(bench["crossover"], indent=1))     # batch 1, per machine: the first scale at 3x (null: none), the largest ratio
assert all(p.predict_s(c) > 0 for p in counts.values() for c in gpus.values())

# %% [markdown]
# They are not: on the GPU the weight reads stop deciding. At the paper's shape an expert pass reads about 0.25 GB (the
# conditioning keys and values are computed once per chunk) in under 0.1 ms, but it runs about 1,000 operations.
# Even at 1 us each, they cost more than the reads. So the predicted ratio stays near the ratio of operation counts,
# about 3x, eager or graphed. The 3x line is the advantage the course set as its target (RESULTS.md, "Speed");
# `crossover` above reads it at batch 1: no scale reaches it on this CPU, and the GPU prediction comes close to it
# at every size (2.7-3.0x on the reference machine), just past it only at the paper's shape with a replayed graph. The ratio could
# approach 32 / 7 (the shared VLM pass keeps it below) only if a pass cost no more than its weight reads: fused
# kernels, not only a bigger model.
#
# ## Exercise · One product's time
#
# Write `product_ms(flops, weight_bytes, rows, host)`: the cost model's time in milliseconds of one matrix product,
# the slower of its arithmetic at `host.rate(rows)` FLOP/s and its weight reads at `host.bandwidth` bytes/s. The
# checker compares it with `PassProfile.predict_s` on five products at the paper backbone's width.

# %%
# EXERCISE: product_ms
def product_ms(flops, weight_bytes, rows, host):
    # YOUR CODE HERE: max of arithmetic time and weight-read time, in ms
    raise NotImplementedError


# %%
result = check_product_ms(product_ms)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message

# %% [markdown]
# ## Summary
#
# - A pass costs its arithmetic or its weight reads, whichever is slower, plus a fixed price per operation and per
#   module call; micro-benchmarks measure the constants on your machine.
# - At the course's size the fixed prices are most of it, so ReMask's advantage over autoregressive decoding
#   follows the operation counts: 1.4-2x measured.
# - On a CPU the advantage stays small at every size: a 32-token pass is bound by arithmetic, so it costs several
#   one-token passes.
# - On a GPU a 32-token pass costs what one token costs. The model predicts about 3x, held there by the number of
#   operations per pass. The paper's argument needs passes that cost no more than their weight reads.
#
# **Next:** RESULTS.md ("Decoding at scale") holds the bench's numbers with its command.
