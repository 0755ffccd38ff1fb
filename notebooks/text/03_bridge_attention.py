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
# # 03 · The lite VLM and Bridge Attention
#
# The action expert has to know what the cameras see and what the instruction asks. TS-Mask VLA passes that
# knowledge through **Bridge Attention**, layer by layer: expert block $l$ reads the hidden states of VLM layer
# $l$. This notebook builds both sides at course scale and looks inside the attention.
#
# **You will learn**
# 1. what the lite VLM consumes and returns: two camera images, the instruction, proprioception and Action
#    Queries in; the hidden states of *every* layer out, with each position's role (task or AQ);
# 2. Bridge Attention, equation next to code: one query, three key/value streams, one softmax;
# 3. what the gate $g$ does, starting at 0 (every task key gets an equal share) and as it moves;
# 4. RoPE, as a picture and as a checked property (scores depend on position differences only);
# 5. layer-aligned conditioning against last-layer-only, and what each part costs in parameters and time.
#
# **Time:** about 31 s in full, 13 s in fast mode. **Needs:** the token grid (01) and the 2D mask (02).
#
# **In the paper** (Sec. "Bridge Attention Block"):
# $$\alpha=\mathrm{softmax}\!\left(\frac{\left[QK_{\text{self}}^{\top},\; QK_{\text{AQ}}^{\top},\; \tanh(g)\,QK_{\text{task}}^{\top}\right]}{\sqrt{d_h}}\right),
# \qquad \mathrm{Z}_{bridge}=\alpha\left[V_{\text{self}};\, V_{\text{AQ}};\, V_{\text{task}}\right]$$
# "where $g$ is a learnable gating scalar that modulates the task branch, mitigating excessive task conditioning
# during early training. [...] RoPE is applied independently to each key branch." The code:
# `tsmask_lite/vlm.py`, `tsmask_lite/bridge.py`, `tsmask_lite/action_expert.py`, `tsmask_lite/model.py`.

# %%
import inspect
import math

import matplotlib.pyplot as plt
import torch

from tsmask_lite.action_expert import ActionExpert, ExpertConfig
from tsmask_lite.bridge import BridgeAttention, RotaryEmbedding
from tsmask_lite.course.exercises import check_bridge_scores
from tsmask_lite.course.viz import CYCLE, draw_layer_alignment, plot_attention, plot_curves
from tsmask_lite.instruction import WordTokenizer
from tsmask_lite.model import TSMaskModel
from tsmask_lite.utils.runtime import fast_mode, seed_everything
from tsmask_lite.utils.timing import median_ms
from tsmask_lite.vlm import BackboneOutput, LiteVLM, VLMConfig

FAST = fast_mode()                  # TSMASK_FAST=1: fewer timing repeats, same steps
seed_everything(0)
REPEATS = 5 if FAST else 30
T, D = 8, 7                         # chunk of 8 steps (paper default), 7-D actions as in LIBERO
instructions = ["put the red cube in the bin", "stack the blue cube on the green cube"]
words = WordTokenizer.from_texts(instructions + ["pick up the cube on the left"])
vlm_config = VLMConfig(vocab_size=words.size, max_words=words.max_len, proprio_dim=8, width=128, channels=32,
                       num_layers=3, num_heads=4, num_action_queries=4)
model = TSMaskModel(LiteVLM(vlm_config),
                    ActionExpert(ExpertConfig(T=T, D=D, width=128, num_heads=4, num_layers=3, cond_width=128))).eval()
print(vlm_config)

# %% [markdown]
# ## Step 1 · What the lite VLM returns
#
# One observation = a front image, a wrist image (64 x 64 RGB), the instruction as word ids (padded) and an
# 8-D proprioception vector. The VLM turns them into one token sequence: image patch tokens of each camera
# (two small CNN branches per image, fused by an MLP projector, as the paper fuses DINOv2 and SigLIP), word
# tokens, one proprioception token, and the learnable Action Queries at the end. The model is untrained here and
# the pixels are random: this notebook studies shapes and mechanics, notebook 06 trains.
#
# **A deviation from the paper, on purpose.** The image encoders are FiLM-conditioned on the instruction (FiLM:
# each feature map becomes $x\,(1 + \gamma(c)) + \beta(c)$, with $\gamma, \beta$ computed from the instruction $c$), and
# the pooled instruction is added to every token. The paper's 0.5B language model mixes language into vision
# by attention; a tiny model trained from scratch tends to ignore a one-word difference in the instruction
# without this. The evidence is a prototype's, not this policy's: an L1-regression policy on 3 tasks (50
# demonstrations each, 60 held-out episodes) succeeded in 55% of episodes without FiLM and 98% with it, after 5
# minutes of training; it was not re-measured on the course's policy (docs/design.md, section 4.2).
# `VLMConfig(film=False)` turns it off.

# %%
g = torch.Generator().manual_seed(0)
ids, padding = words.encode(instructions)
batch = {"front": torch.randint(0, 256, (2, 3, 64, 64), generator=g, dtype=torch.uint8),
         "wrist": torch.randint(0, 256, (2, 3, 64, 64), generator=g, dtype=torch.uint8),
         "instruction_ids": ids, "instruction_padding": padding, "proprio": torch.randn(2, 8, generator=g)}
with torch.no_grad():
    out = model.backbone(batch)

roles = (["front"] * vlm_config.image_grid ** 2 + ["wrist"] * vlm_config.image_grid ** 2 + ["word"] * vlm_config.max_words
         + ["proprio"] + ["AQ"] * vlm_config.num_action_queries)
colours = {"front": CYCLE[0], "wrist": CYCLE[5], "word": CYCLE[1], "proprio": CYCLE[3], "AQ": CYCLE[2]}
fig, ax = plt.subplots(figsize=(11, 1.6))
for i, role in enumerate(roles):
    pad = bool(out.padding[0, i])
    ax.add_patch(plt.Rectangle((i, 0), 0.9, 1, color=colours[role], alpha=0.35 if pad else 1))
for role, colour in colours.items():
    ax.plot([], [], "s", color=colour, label=role)
ax.set_xlim(0, len(roles))
ax.set_ylim(0, 1)
ax.set_yticks([])
ax.set_xlabel("position in the VLM sequence (faded: padding of the first instruction)")
ax.set_title(f"{len(roles)} tokens; task stream = positions {out.task_index[0].item()}..{out.task_index[-1].item()}, "
             f"AQ stream = {out.aq_index[0].item()}..{out.aq_index[-1].item()}", fontsize=10)
ax.legend(ncol=5, fontsize=8, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.55))
plt.show()

print("hidden states:", [tuple(h.shape) for h in out.hidden_states])
print("instruction 0 decoded back:", words.decode(ids)[0])
assert isinstance(out, BackboneOutput) and out.num_layers == vlm_config.num_layers
assert all(h.shape == (2, len(roles), vlm_config.width) for h in out.hidden_states)
assert len(out.aq_index) == vlm_config.num_action_queries + 1, "AQ stream: the Action Queries plus proprioception"

# %% [markdown]
# ## Step 2 · Bridge Attention, equation next to code
#
# The paper's equation maps line by line onto `BridgeAttention.forward`. One trick: since
# $\tanh(g)\, Q K_{task}^\top = Q\,(\tanh(g) K_{task})^\top$, the code scales the task *keys* and then runs one
# ordinary softmax attention over the concatenated keys (`F.scaled_dot_product_attention` computes
# $\mathrm{softmax}(QK^\top/\sqrt{d_h})V$). The AQ and task keys and values depend only on the VLM
# states, so `condition_kv` computes them once per chunk and ReMask reuses them across iterations. Where the
# paper projects each stream's keys and values with "independent MLP projections", the course uses one linear
# layer per stream (`kv_self`, `kv_aq`, `kv_task`), as VLA-Adapter does.

# %%
source = inspect.getsource(BridgeAttention.condition_kv)        # once per chunk: AQ and task keys, tanh(g) applied
print(source[source.index("k_aq, v_aq = "):source.index("if task_padding is None or")])
source = inspect.getsource(BridgeAttention.forward)             # every ReMask iteration
start = source.index("q = self.rope(")
print(source[start:source.index("out = self.out_proj")])

# %% [markdown]
# Now run it. Block 1 of the expert attends from the $T \cdot D = 56$ action tokens (all `[MASK]`, as at the
# first ReMask iteration) to 56 self keys, 5 AQ keys (4 Action Queries + proprioception) and the task keys
# (8 image patches + the words; padded words get no attention). Each row is one query's distribution over keys.

# %%
condition = model.expert.condition(out)
tokens = torch.full((2, T, D), model.mask_id)
with torch.no_grad():
    logits, attention = model.expert(tokens, condition, return_attention=True)
alpha = attention[0]                                   # block 1: (batch, heads, queries, keys)
n_self, n_aq, n_task = T * D, len(out.aq_index), len(out.task_index)
blocks = {"self": n_self, "AQ": n_aq, "task": n_task}

fig, ax = plt.subplots(figsize=(11, 4))
plot_attention(alpha[0, 0], blocks, ax=ax, title="Bridge Attention weights, block 1, head 1, sample 1 (untrained, g = 0)")
plt.show()

print("alpha:", tuple(alpha.shape), "= (batch, heads, queries, self + AQ + task keys)")
print("logits:", tuple(logits.shape), "= (batch, T, D, V)")
assert alpha.shape == (2, 4, n_self, n_self + n_aq + n_task)
assert torch.allclose(alpha.sum(-1), torch.ones(2, 4, n_self), atol=1e-5), "one softmax: every row sums to 1"
task_part = alpha[0, :, :, n_self + n_aq:][..., ~out.padding[0, out.task_index]]
assert torch.allclose(task_part, task_part[..., :1].expand_as(task_part)), "g = 0: equal weight on every task key"
assert (alpha[0, ..., n_self + n_aq:][..., out.padding[0, out.task_index]] == 0).all(), "padding gets nothing"


# %% [markdown]
# ## Exercise · Write Bridge Attention's weights
#
# Fill in `bridge_scores(q, k_self, k_aq, k_task, g)`, the paper's
#
# $$\alpha=\mathrm{softmax}\!\left(\frac{\left[QK_{\text{self}}^{\top},\; QK_{\text{AQ}}^{\top},\; \tanh(g)\,QK_{\text{task}}^{\top}\right]}{\sqrt{d_h}}\right),$$
#
# for one layer: the queries `q` (batch, heads, $M$, $d_h$), RoPE already applied, the three key blocks `k_self`
# (batch, heads, $M$, $d_h$), `k_aq` and `k_task` (batch, heads, $N$, $d_h$), and the gate `g`, a 0-d tensor. Return
# $\alpha$ of shape (batch, heads, $M$, $M + N_{AQ} + N_{task}$): the three blocks of logits side by side in the order
# self, AQ, task, and **one** softmax over all of them. Note where $\tanh(g)$ goes: on the task *logits*, so at
# $g = 0$ every task logit is exactly 0 (an equal share), not $-\infty$. The checker takes $Q$ and the keys from a
# real `BridgeAttention` layer with random weights and compares your $\alpha$ with the one the layer itself returns,
# at $g = 0$, $0.8$, $-1.5$ and $3$.

# %%
# EXERCISE: bridge_scores
def bridge_scores(q, k_self, k_aq, k_task, g):
    # YOUR CODE HERE: the three blocks of logits side by side, tanh(g) on the task block, / sqrt(d_h), one softmax
    raise NotImplementedError


# %%
result = check_bridge_scores(bridge_scores)
print(result)
assert result.status in ("correct", "not attempted yet"), result.message

# %% [markdown]
# ## Step 3 · The gate
#
# At initialisation $g = 0$, so $\tanh(g) = 0$: every task logit is exactly 0. The task keys are not switched
# off (that would be logit $-\infty$); they share equally, like an average pooling of the task stream, and the
# action tokens cannot yet *select* among them. As $g$ grows, $\tanh(g)$ scales the task logits up: selection
# becomes possible and the task stream's share changes. Below, $g$ is swept by hand on the untrained layer;
# the share of attention mass per stream and the entropy inside the task block are plotted. In training, $g$ is
# learned (its gradient is checked at the end of this step).

# %%
attn = model.expert.blocks[0].attn
# block 1's input as ActionExpert.forward builds it: token, time and dimension embeddings, then the block's norm
x = model.expert.blocks[0].norm_attn(model.expert.token_embedding(tokens).flatten(1, 2)
                                     + model.expert.time_embedding.weight.repeat_interleave(D, 0)
                                     + model.expert.dim_embedding.weight.repeat(T, 1))
# a larger scale than at initialisation makes the effect visible: multiply the task states by 4
# each expert block LayerNorms its VLM layer's states first (cond_norms[l]) before Bridge Attention reads them
task_states = 4 * model.expert.cond_norms[0](out.hidden_states[0])[:, out.task_index]
aq_states = model.expert.cond_norms[0](out.hidden_states[0])[:, out.aq_index]
task_pad = out.padding[:, out.task_index]
gates = torch.linspace(-3, 3, 25)
shares, entropy = {"self": [], "AQ": [], "task": []}, []
with torch.no_grad():
    for value in gates:
        attn.gate.fill_(value)
        _, a = attn(x, aq_states, task_states, task_pad, return_attention=True)
        shares["self"].append(a[..., :n_self].sum(-1).mean().item())
        shares["AQ"].append(a[..., n_self:n_self + n_aq].sum(-1).mean().item())
        task_block = a[..., n_self + n_aq:]
        shares["task"].append(task_block.sum(-1).mean().item())
        p = task_block[0] / task_block[0].sum(-1, keepdim=True)        # sample 1's rows
        entropy.append(-(p * p.clamp_min(1e-12).log()).sum(-1).mean().item())
    attn.gate.fill_(0.0)

fig, axes = plt.subplots(1, 2, figsize=(12, 3.5))
plot_curves(gates, shares, ax=axes[0], xlabel="gate g", ylabel="share of attention mass",
            title="Share of each stream against g")
n_real = int((~task_pad[0]).sum())
plot_curves(gates, {"entropy inside the task block": entropy, f"log(#task keys) = log({n_real})": [math.log(n_real)] * len(gates)},
            ax=axes[1], xlabel="gate g", ylabel="nats", title="How selective the task attention is (sample 1)",
            styles={f"log(#task keys) = log({n_real})": "--"})
fig.tight_layout()
plt.show()

# gradients reach the gate: one backward pass of a dummy loss through the expert
attn.gate.grad = None
model.expert(tokens, model.expert.condition(model.backbone(batch))).logsumexp(-1).mean().backward()
print(f"d loss / d g = {attn.gate.grad.item():.2e}; tanh'(0) = 1, so g learns from the first step")
middle = len(gates) // 2
assert gates[middle] == 0 and abs(entropy[middle] - math.log(n_real)) < 1e-4, "g = 0: uniform over task keys"
assert entropy[0] < entropy[middle] - 0.1 and entropy[-1] < entropy[middle] - 0.1, "|g| > 0: selective"
assert attn.gate.grad is not None and attn.gate.grad.abs() > 0

# %% [markdown]
# Note that $g < 0$ also sharpens the task attention, towards the keys with the *lowest* score: only
# $|\tanh(g)|$ sets how selective the stream is; the sign flips which keys win.
#
# ## Step 4 · RoPE
#
# Rotary position embedding rotates each pair of feature dimensions $(x_{2i}, x_{2i+1})$ by the angle
# $p \cdot \theta_i$, $\theta_i = 10000^{-2i/d_h}$, at position $p$. A rotation by $m\theta$ on the query and
# $n\theta$ on the key leaves their dot product depending on $m - n$ only, so attention sees *relative*
# positions. The paper says only that RoPE "is applied independently to each key branch"; this course reads that as
# positions that restart at 0 in each branch (the paper does not say how positions are numbered). The self
# branch numbers the action grid row by row, so token $(t, d)$ is at position $t \cdot D + d$; the AQ and task
# keys count from 0 in their own order, and the queries use the self positions. So between a query and an AQ or
# task key, $m - n$ mixes the query's place in the grid with the key's place in its stream: no distance in time,
# but a position-dependent modulation the model may learn to use.

# %%
rope = RotaryEmbedding(32)
positions = torch.arange(48)
angles = positions[:, None] * rope.inv_freq[None, :]
gq = torch.Generator().manual_seed(1)
q, k = torch.randn(1, 32, generator=gq), torch.randn(1, 32, generator=gq)
qs = rope(q.expand(48, -1), positions)
ks = rope(k.expand(48, -1), positions)
scores = qs @ ks.T                                         # scores[m, n] = <RoPE(q, m), RoPE(k, n)>

fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
im = axes[0].imshow(torch.cos(angles).T, aspect="auto", cmap="coolwarm", origin="lower")
axes[0].set_xlabel("position p")
axes[0].set_ylabel("feature pair i")
axes[0].set_title("cos(p * theta_i): fast pairs at the bottom, slow at the top", fontsize=10)
plt.colorbar(im, ax=axes[0], fraction=0.04)
im = axes[1].imshow(scores, cmap="viridis")
axes[1].set_xlabel("key position n")
axes[1].set_ylabel("query position m")
axes[1].set_title("q . k after RoPE: constant along every diagonal", fontsize=10)
plt.colorbar(im, ax=axes[1], fraction=0.04)
fig.tight_layout()
plt.show()

worst = max((torch.diagonal(scores, offset).max() - torch.diagonal(scores, offset).min()).item() for offset in range(-40, 41))
print(f"largest spread along a diagonal: {worst:.2e} (so the score depends on m - n only)")
assert worst < 1e-3
assert torch.allclose(qs.norm(dim=-1), q.norm().expand(48), atol=1e-4), "a rotation keeps lengths"

# %% [markdown]
# ## Step 5 · Layer-aligned conditioning
#
# "Instead of only using the final-layer output, we extract hidden states from all $L$ Transformer layers [...]
# These layer-wise features provide complementary cues ranging from fine-grained spatial details to high-level
# semantics." Expert block $l$ takes its AQ and task keys from VLM layer $l$. The ablation conditions every
# block on the last layer; `ExpertConfig(layer_aligned=False)` builds it, and notebook 07 measures it.

# %%
fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
draw_layer_alignment(3, aligned=True, ax=axes[0])
draw_layer_alignment(3, aligned=False, ax=axes[1])
plt.show()

# the check: perturb VLM layer 1 only (a random change: a constant shift would vanish in LayerNorm);
# the layer-aligned expert reacts, the last-layer expert cannot
last_only = ActionExpert(ExpertConfig(T=T, D=D, width=128, num_heads=4, num_layers=3, cond_width=128, layer_aligned=False)).eval()
perturbed = BackboneOutput([out.hidden_states[0] + torch.randn(out.hidden_states[0].shape, generator=g),
                            *out.hidden_states[1:]], out.task_index, out.aq_index, out.padding)
with torch.no_grad():
    aligned_change = (model.expert(tokens, model.expert.condition(perturbed)) - logits).abs().max().item()
    last_change = (last_only(tokens, last_only.condition(perturbed)) - last_only(tokens, last_only.condition(out))).abs().max().item()
print(f"max logit change after perturbing VLM layer 1: layer-aligned {aligned_change:.3f}, last-layer-only {last_change:.3f}")
assert aligned_change > 1e-3 and last_change == 0.0

# %% [markdown]
# ## Step 6 · What each part costs
#
# Parameters per part, and the time to produce one chunk for one observation **on one thread**: the VLM
# forward, the expert forward (one ReMask iteration), and a whole ReMask decode at $I = 8$ with the VLM run once
# and its keys/values cached, against recomputing everything at every iteration. Medians over several runs.

# %%
counts = model.parameter_counts(detail=True)
for name, n in counts.items():
    print(f"{name:>28}: {n:>9,}")

one = {k: v[:1] for k, v in batch.items()}
cond_one = model.expert.condition(model.backbone(one))
grid = torch.full((1, T, D), model.mask_id)
with torch.no_grad():
    timings = {
        "VLM forward": median_ms(lambda: model.backbone(one), REPEATS, threads=1),
        "expert forward (1 iteration)": median_ms(lambda: model.expert(grid, cond_one), REPEATS, threads=1),
        "VLM + expert forward": median_ms(lambda: model.logits(one, grid), REPEATS, threads=1),
        "ReMask I=8, cached": median_ms(lambda: model.decode(one, 8, cached=True), REPEATS, threads=1),
        "ReMask I=8, naive": median_ms(lambda: model.decode(one, 8, cached=False), REPEATS, threads=1),
    }
print()
for name, t in timings.items():
    print(f"{name:>30}: median {t['median']:7.2f} ms  (p10 {t['p10']:.2f}, p90 {t['p90']:.2f}, {t['repeats']} runs, 1 thread)")
speedup = timings["ReMask I=8, naive"]["median"] / timings["ReMask I=8, cached"]["median"]
print(f"caching the VLM and its keys/values: {speedup:.2f}x faster per chunk")
assert counts["total"] == counts["backbone"] + counts["expert"]
assert timings["ReMask I=8, cached"]["median"] < timings["ReMask I=8, naive"]["median"]

# %% [markdown]
# ## Summary
#
# - The lite VLM returns the hidden states of all $L$ layers and says which positions are task tokens (vision,
#   words) and which feed the AQ stream (Action Queries, proprioception). Any backbone with that interface
#   can drive the expert.
# - Bridge Attention: one query, three independent key/value streams, $\tanh(g)$ on the task logits, one
#   softmax. At $g = 0$ the task stream is an equal-weight average; $|g|$ makes it selective.
# - RoPE per key branch gives relative positions (checked: scores are constant along diagonals).
# - Block $l$ reads layer $l$; last-layer-only is the ablation. The VLM runs once per chunk; its keys and values
#   are reused across ReMask iterations.
#
# **Next:** [04 · ReMask inference](04_remask_inference.ipynb): train the expert on a toy task and watch it fill a
# grid, iteration by iteration.
