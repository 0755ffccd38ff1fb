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
# # 06 · Train the TS-Mask policy on LIBERO-mini
#
# Notebooks 01-05 built every piece: the action tokenizer, 2D temporal-spatial masks, the lite VLM with Bridge
# Attention, ReMask decoding and the LIBERO-mini demonstrations. Here they become one trained policy.
#
# **You will learn**
# 1. what one training batch looks like: both cameras, the instruction, the $T \times D$ token grid and its 2D mask;
# 2. the training recipe: AdamW with warm-up and cosine decay, random-shift augmentation, the loss below;
# 3. how a short run's loss falls, and what the shipped policy's full run looked like;
# 4. what the trained model learned: how much attention each block gives to its own tokens, the Action Queries
#    and the task tokens, and the learned gate $\tanh(g)$ per layer;
# 5. every way the shipped policy differs from the paper, and what each difference measured.
#
# **Time:** about 76 s in full (a short training run); 06 and 07 take about 28 s together in fast mode. **Needs:** the pieces of
# 01-04 and the demonstrations of 05 (the fast mode uses the small sample shipped in `data/sample`).
#
# **In the paper** (Sec. "Training and Inference"): the expert is trained with the masked-token loss and the
# step-unroll loss,
#
# $$\mathcal{L} = \frac{\mathcal{L}_{mask} + \lambda\,\mathcal{L}_{unroll}}{1 + \lambda}, \qquad \lambda = 0.5,$$
#
# where $\mathcal{L}_{mask}$ is the cross-entropy on the positions hidden by the 2D mask and $\mathcal{L}_{unroll}$
# the cross-entropy of a second pass on the positions still masked after the first pass's most confident
# predictions are filled in. The course adds an auxiliary L1 regression of the chunk, $\mathcal{L}_{aux}$ (a small
# head reads the Action Query stream and predicts the normalised chunk, weighted by `aux_weight` = 1; Step 2's table),
# so the `loss` it logs is $\mathcal{L} + \mathcal{L}_{aux}$; `mask_loss` and `unroll_loss` are logged on their own.
# The code: `tsmask_lite/pipeline/policy.py`, `tsmask_lite/pipeline/train.py`.

# %%
import shutil
from pathlib import Path

from tsmask_lite.utils.runtime import configure_rendering, fast_mode, seed_everything

MUJOCO_GL = configure_rendering()
FAST = fast_mode()                      # TSMASK_FAST=1: a shorter training run on the sample data
TRAIN_SHIPPED_FROM_SCRATCH = False      # True: retrain the shipped policy here (42-57 min measured on a 2-core CPU)
seed_everything(0)

import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import Markdown, display

from tsmask_lite.course.exercises import check_masked_cross_entropy
from tsmask_lite.course.viz import CYCLE, plot_curves, plot_token_grid
from tsmask_lite.losses import unroll_backfill_skipped
from tsmask_lite.masking import make_mask, sample_mask_ratio
from tsmask_lite.pipeline.config import TrainConfig, train_config_from_file
from tsmask_lite.pipeline.data import DemonstrationDataset
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.pipeline.train import read_log, train

DATA = Path("../data/cache/demos160") if Path("../data/cache/demos160/manifest.json").exists() and not FAST else Path("../data/sample")
SHIPPED = Path("../data/checkpoints/policy/tsmask_policy.safetensors")
RECIPE = Path("../configs/policy.json")     # the shipped policy's recipe: collection, training, decoding
SHIPPED_LOG = Path("../data/checkpoints/policy/train_log.jsonl")
print(f"fast mode: {FAST}; data: {DATA}; shipped checkpoint present: {SHIPPED.exists()}")

# %% [markdown]
# ## Step 1 · One batch, as the model sees it
#
# `DemonstrationDataset` turns every step of every successful demonstration into a window: the front and wrist
# images at step $t$, the instruction, the proprioception, and the next $T = 8$ actions, normalised to $[-1, 1]$
# and tokenised into 256 uniform bins. `batch(indices)` gathers many windows at once. The training loop then
# shifts each image by up to 2 pixels (the recipe's `augment_shift`: augmentation for small images; colours stay,
# they name the cubes) and
# draws a 2D temporal-spatial mask per sample.

# %%
dataset = DemonstrationDataset(DATA, T=8)
g = torch.Generator().manual_seed(0)
idx = torch.randint(len(dataset), (4,), generator=g).numpy()
batch = dataset.batch(idx)
mask = make_mask("2d", 4, 8, 4, sample_mask_ratio(4, g), g)

fig, axes = plt.subplots(3, 4, figsize=(12, 7.4), gridspec_kw={"height_ratios": [1, 1, 0.55]})
for k in range(4):
    axes[0, k].imshow(batch["front"][k].permute(1, 2, 0))
    axes[1, k].imshow(batch["wrist"][k].permute(1, 2, 0))
    axes[0, k].set_title(dataset.words.decode(batch["instruction_ids"][k:k + 1])[0], fontsize=7)
    plot_token_grid(mask[k], ax=axes[2, k], title=f"2D mask, {int(mask[k].sum())} of 32 tokens hidden")
    for r in (0, 1):
        axes[r, k].set_xticks([]); axes[r, k].set_yticks([])
axes[0, 0].set_ylabel("front"); axes[1, 0].set_ylabel("wrist")
fig.suptitle("Four training windows: cameras, instruction, and the mask the loss is computed on", fontsize=11)
fig.tight_layout()
plt.show()

print(f"{len(dataset)} windows from {len(dataset.episodes)} episodes")
print("tokens of window 1 (T x D = 8 steps x [dx, dy, dz, suction]):\n", batch["tokens"][0].numpy())
assert batch["front"].shape == (4, 3, 64, 64) and batch["front"].dtype == torch.uint8
assert batch["tokens"].shape == (4, 8, 4) and batch["valid"].shape == (4, 8)
assert (batch["tokens"] >= 0).all() and (batch["tokens"] < 256).all()

# %% [markdown]
# ## Step 2 · The recipe: one config file
#
# Everything a run depends on is one nested dataclass, `TrainConfig` (`tsmask_lite/pipeline/config.py`), in five groups:
# `data` (which demonstrations, task weights, augmentation, hold-out), `model` (the lite VLM and expert sizes and
# switches), `loss` (2D or 1D masks, $\lambda$, neighbour-bin targets), `optim` (AdamW and its schedule) and
# `decoding` (ReMask's $I$, the actions executed per chunk, the sampling temperature, written into the checkpoint).
# It is saved with the run and inside the checkpoint. The shipped policy's recipe is a file,
# `configs/policy.json`, and one command trains it; every field is also a command-line flag:
#
# ```bash
# python -m tsmask_lite.train --config configs/policy.json                       # the shipped policy
# python -m tsmask_lite.train --config configs/policy.json --lam 0 --out runs/no_unroll   # one change
# ```
#
# A killed run started again with the same command resumes from `state.safetensors` and draws exactly the
# batches, masks and augmentations an uninterrupted run would have drawn.
#
# **The shipped policy against the paper.** The recipe goes beyond the paper in many places, most of them switches
# you can turn off (`--film false`, `--bin-sigma 0`, `--aux-weight 0`, ...). The table below is section 4.0 of
# `docs/design.md`, read from that file; its sections 4.1-4.3 give each row's JSON and command. Its "170 validation
# episodes" are held-out layouts the settings were chosen on (notebook 07, Terms), never Table I's. One row is computed
# here: how often the step-unroll pass back-fills nothing.

# %%
recipe = train_config_from_file(RECIPE)
for group, values in recipe.to_dict().items():
    print(f"{group:>16}: {values}")
assert recipe.loss.mask_scheme == "2d" and recipe.loss.lam == 0.5 and recipe.model.layer_aligned
assert TrainConfig.from_dict(recipe.flat()) == recipe          # one flag per field: the flat form is the same config

# %%
design = Path("../docs/design.md").read_text()
table = design.split("<!-- course-vs-paper table: notebook 06 renders the table between these markers -->")[1]
table = table.split("<!-- end of course-vs-paper table -->")[0]
display(Markdown(table))
skipped = unroll_backfill_skipped(T=recipe.model.T, D=4, num_iters=recipe.decoding.num_iters)
print(f"samples whose unroll pass back-fills nothing: {100 * skipped:.1f}%")
assert f"{100 * skipped:.1f}% of training samples" in table, "docs/design.md states the share measured here"
assert table.count("\n|") >= 15, "one row per difference"

# %% [markdown]
# ## Step 3 · A short training run
#
# A small model (width 32, one layer) on the data above, long enough to see the loss fall. The log is one JSON
# object per logged step (`log.jsonl`); held-out metrics, from greedy ReMask decoding, appear in a recipe that holds
# out episodes (Step 4's log; this run holds none). The plot separates
# the two cross-entropies from the logged total, which adds the auxiliary L1 term.

# %%
run = Path("../data/cache/nb06_run")
shutil.rmtree(run, ignore_errors=True)          # start afresh: the same folder would resume
short = TrainConfig().override(data=str(DATA), out=str(run), steps=60 if FAST else 600, batch_size=16 if FAST else 32,
                               warmup_steps=10 if FAST else 50, width=32, num_layers=1, num_heads=2, channels=8,
                               num_action_queries=2, val_episodes_per_task=0, log_every=10, eval_every=10_000,
                               checkpoint_every=10_000)           # a small model: the recipe's defaults, smaller
policy = train(short, progress=False)
log = read_log(run / "log.jsonl")
steps = [r["step"] for r in log]
fig, ax = plt.subplots(figsize=(7, 3.4))
plot_curves(steps, {"logged loss: L + L1 aux": [r["loss"] for r in log], "mask cross-entropy": [r["mask_loss"] for r in log],
                    "unroll cross-entropy": [r["unroll_loss"] for r in log]}, ax=ax, xlabel="step",
            ylabel="loss (cross-entropies in nats)", title="A short run: the training loss")
plt.show()
print(f"loss {log[0]['loss']:.3f} -> {log[-1]['loss']:.3f} in {log[-1]['elapsed_s']:.0f} s")
assert log[-1]["loss"] < log[0]["loss"] - 0.3, "the loss fell"

# %% [markdown]
# ## Step 4 · The shipped policy
#
# `data/checkpoints/policy/tsmask_policy.safetensors` is `configs/policy.json`: the defaults above on 160
# demonstrations per task, 7,500 steps, `augment_shift` 2 (chosen on validation layouts) and `task_weights`: the
# windows of the four tasks that stack one cube on another are drawn twice as often as the rest (a course-scale
# addition; the paper does not reweight its data). Its decoding settings (temperature 2.0, execute 2 of the 8
# actions) were chosen on validation layouts after training; the config records them, and training never uses
# them (validation during training decodes greedily), so they do not change the weights.
# A checkpoint is `safetensors` weights plus a JSON header: both model configs, the training config, the
# normaliser statistics, the vocabulary, the decoding settings and the code version. Loading it runs no pickled
# code. Set `TRAIN_SHIPPED_FROM_SCRATCH = True` in the setup cell to retrain it here instead (first
# `python -m tsmask_lite.collect --config configs/policy.json`, from the repository root). On the machine the course
# is measured on (2 cores, torch 2.13.0, the same thread count) a retrain gave the weights of the run it repeated
# bit for bit (the seed-0 run then shipped: RESULTS.md, "Training time"), and the cell below checks it when you
# retrain; another CPU, torch version or thread count gives a
# different run of the same recipe, and runs of this recipe differ in success by several points (notebook 07). Below, the logged loss and
# the held-out accuracy of greedily decoded chunks; the log's `val_mae` is their mean absolute action error.

# %%
shipped, meta = TSMaskPolicy.load(SHIPPED)
if TRAIN_SHIPPED_FROM_SCRATCH:          # the shipped recipe, trained here (paths relative to notebooks/)
    train(recipe.override(data="../data/cache/demos160", out="../data/cache/shipped_run",
                          threads=meta["training"]["config"]["threads"]))
    SHIPPED, SHIPPED_LOG = Path("../data/cache/shipped_run/policy.safetensors"), Path("../data/cache/shipped_run/log.jsonl")
    reference = shipped.model.state_dict()
    shipped, meta = TSMaskPolicy.load(SHIPPED)
    same = all(torch.equal(value, reference[name]) for name, value in shipped.model.state_dict().items())
    print("retrained weights equal the shipped ones bit for bit:", same)
info = meta["training"]
print(f"steps {info['steps']}, wall time {info['wall_s'] / 60:.1f} min on {info['torch_threads']} threads, "
      f"{info['train_episodes']} episodes / {info['train_windows']} windows")
print("command:", info["command"])
trained_with = TrainConfig.from_dict(info["config"])
print("task weights:", trained_with.data.task_weights or "none (every window equally often)")
assert trained_with.override(out=recipe.out, threads=recipe.threads) == recipe, "the header records configs/policy.json"
print("parameters:", shipped.model.parameter_counts())
print("decoding:", meta["decoding"], "| code version:", meta["code_version"])

full = read_log(SHIPPED_LOG)
val = [r for r in full if "val_mae" in r]
fig, axes = plt.subplots(1, 2, figsize=(12, 3.4))
plot_curves([r["step"] for r in full], {"logged loss: L + L1 aux": [r["loss"] for r in full],
                                         "mask cross-entropy": [r["mask_loss"] for r in full]}, ax=axes[0], xlabel="step",
            ylabel="loss", title="Shipped run: training loss (soft targets: floor ~1.8 nats)")
plot_curves([r["step"] for r in val], {"exact token": [r["val_token_acc"] for r in val],
                                       "within 2 bins": [r["val_within_2"] for r in val]},
            ax=axes[1], xlabel="step", ylabel="share of held-out tokens", title="Shipped run: held-out accuracy")
plt.show()
assert full[-1]["loss"] < full[0]["loss"] and val[-1]["val_within_2"] > val[0]["val_within_2"]

# %% [markdown]
# ## Step 5 · What the bridge learned
#
# Each expert block's Bridge Attention has one softmax over three streams of keys: its own action tokens
# (**self**), the Action Queries (**AQ**, plus proprioception) and the **task** tokens (image patches and words)
# of the VLM layer it is aligned with; the task keys are scaled by $\tanh(g)$, a learned gate that starts at 0.
# Below: the share of attention each stream receives, per block, on real observations with a fully masked grid
# (the first ReMask iteration), and the learned $\tanh(g)$. A negative $\tanh(g)$ is allowed: it flips the sign
# of the task logits, so the block attends most to the task tokens whose keys point *away* from its queries; the
# gate sets both how sharply and in which direction a block reads the task stream.

# %%
model = shipped.model
sample = DemonstrationDataset("../data/sample", T=8)
obs = sample.batch(np.arange(0, len(sample), max(1, len(sample) // 64)))
with torch.no_grad():
    out = model.backbone(obs)
    tokens = torch.full((len(obs["tokens"]), 8, 4), model.mask_id)
    _, attention = model.expert(tokens, model.expert.condition(out), return_attention=True)
n_self, n_aq = 8 * 4, len(out.aq_index)
shares = {"self": [], "AQ": [], "task": []}
for alpha in attention:
    shares["self"].append(alpha[..., :n_self].sum(-1).mean().item())
    shares["AQ"].append(alpha[..., n_self:n_self + n_aq].sum(-1).mean().item())
    shares["task"].append(alpha[..., n_self + n_aq:].sum(-1).mean().item())
gates = [torch.tanh(block.attn.gate).item() for block in model.expert.blocks]

fig, axes = plt.subplots(1, 2, figsize=(12, 3.6))
layers = np.arange(1, len(attention) + 1)
bottom = np.zeros(len(layers))
for k, (name, values) in enumerate(shares.items()):
    axes[0].bar(layers, values, bottom=bottom, color=CYCLE[k], label=name)
    bottom += values
axes[0].set_xticks(layers); axes[0].set_xlabel("expert block (aligned with VLM layer)")
axes[0].set_ylabel("share of attention"); axes[0].set_title("Where each block looks (first iteration)")
axes[0].legend(fontsize=8)
axes[1].bar(layers, gates, color=CYCLE[3])
axes[1].axhline(0, color="black", lw=0.8)
axes[1].set_xticks(layers); axes[1].set_xlabel("expert block"); axes[1].set_ylabel("tanh(g)")
axes[1].set_title("Learned task gate per layer (0 at initialisation)")
plt.tight_layout()
plt.show()
for i in range(len(layers)):
    print(f"block {i + 1}: self {shares['self'][i]:.2f}, AQ {shares['AQ'][i]:.2f}, task {shares['task'][i]:.2f}, "
          f"tanh(g) {gates[i]:+.3f}")
assert all(abs(sum(s[i] for s in shares.values()) - 1) < 1e-4 for i in range(len(layers)))
assert any(abs(x) > 1e-3 for x in gates), "training moved the gates away from 0"


# %% [markdown]
# ## Exercise · The masked cross-entropy
#
# Write the paper's masked-token loss yourself: $\mathcal{L}_{mask}$ on a 2D mask, with one-hot targets (the shipped
# recipe's neighbour-bin targets, Step 2, change the target, not the mask or the averaging).
# `masked_cross_entropy(logits, targets, frames, cells)` gets the expert's `logits` (B, T, D, V), the ground-truth
# tokens `targets` (B, T, D) and the two stages of a 2D mask: `frames` (B, T), True for every whole frame the temporal
# stage hid, and `cells` (B, T, D), the single cells the spatial stage hid (they may overlap those frames). The masked
# set $\mathcal{M}$ is their union. Return the cross-entropy averaged over the positions of $\mathcal{M}$ in the whole
# batch,
#
# $$\mathcal{L}_{mask} = -\frac{1}{|\mathcal{M}|}\sum_{i \in \mathcal{M}} \log p_\theta\big(a_i \mid \tilde{\mathbf{a}}_{\setminus \mathcal{M}}, \mathbf{H}\big).$$
#
# The paper writes the sum over $\mathcal{M}$; the course divides by $|\mathcal{M}|$ (`losses.masked_token_loss`), so
# the loss's scale does not depend on the batch size or on how much was masked. The checker compares your value
# with `masked_token_loss` on the union, for several batches, one with a sample that has nothing masked.

# %%
# EXERCISE: masked_cross_entropy
def masked_cross_entropy(logits, targets, frames, cells):
    # YOUR CODE HERE: the union of frames and cells, then the mean cross-entropy over it
    raise NotImplementedError


# %%
result = check_masked_cross_entropy(masked_cross_entropy)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message

# %% [markdown]
# ## Summary
#
# - A training window is two 64 x 64 images, an instruction, proprioception and an 8 x 4 token grid; the loss is
#   the paper's $(\mathcal{L}_{mask} + \lambda \mathcal{L}_{unroll}) / (1 + \lambda)$ on 2D temporal-spatial masks (with
#   neighbour-bin targets), plus the course's auxiliary L1 term, which the logged `loss` includes.
# - `python -m tsmask_lite.train` is one config, resumable without loss, writing `safetensors` checkpoints that
#   carry everything needed to run the policy.
# - The shipped policy's curves and the learned bridge (attention per stream and layer, $\tanh(g)$) show what
#   training changed: the training loss kept falling, and held-out action error went from 0.21 at step 1,000 to
#   0.185 at step 4,000, then stayed there (an early, blind policy stalled at 0.25). Notebook 07 measures what that means in the
#   environment.
#
# **Next:** 07 · evaluate the policy in the environment, the course-scale versions of the paper's tables, and
# rollouts in 3D.
