r"""Bridge Attention (paper, Sec. "Bridge Attention Block"), with rotary position embeddings.

One attention computation fuses three streams. A shared query Q comes from the action tokens; keys
and values come from independent projections of (i) the action tokens themselves ("self"), (ii) the
Action Query states of the VLM plus the proprioception token ("AQ"), (iii) the VLM's vision and
instruction token states ("task"):

.. math::

    \alpha = \mathrm{softmax}\!\left(\frac{[\,Q K_{self}^\top,\; Q K_{AQ}^\top,\;
             \tanh(g)\, Q K_{task}^\top\,]}{\sqrt{d_h}}\right), \qquad
    Z_{bridge} = \alpha\, [\,V_{self};\, V_{AQ};\, V_{task}\,].

g is a learnable scalar that starts at 0, so at the start every task key gets logit 0 (an equal
share), not minus infinity. RoPE is applied to each key branch with positions restarting at 0 per
branch; queries use the self positions. Output projection, residual and feed-forward make the block.
The task and AQ keys/values depend only on the VLM states, so ``condition_kv`` computes them once
per chunk and ``forward`` reuses them across ReMask iterations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


class RotaryEmbedding(nn.Module):
    """Rotary position embedding (RoFormer): rotate feature pairs by position-dependent angles.

    After rotation, the dot product of a query at position m and a key at position n depends on the
    positions only through m - n.
    """

    def __init__(self, head_dim: int, base: float = 10000.0) -> None:
        super().__init__()
        if head_dim % 2:
            raise ValueError(f"RoPE needs an even head dimension, got {head_dim}")
        self.head_dim = head_dim
        self._rotations: dict[tuple, torch.Tensor] = {}
        self._tables: dict[tuple, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        self.swap_form = False           # rotate with ``tables``, not ``rotation`` (``forward``)
        self.register_buffer("inv_freq", base ** (-torch.arange(0, head_dim, 2, dtype=torch.float32) / head_dim),
                             persistent=False)

    def rotation(self, n: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """The rotations of positions 0..n-1 as (n, head_dim, head_dim) matrices (cached: the
        same for every layer call, so ReMask's iterations do not recompute sines and cosines)."""
        key = (n, dtype, device)
        if key not in self._rotations:
            with torch.inference_mode(False):     # a cache filled during inference must still serve training
                basis = torch.eye(self.head_dim, dtype=dtype, device=device)[:, None, :].expand(-1, n, -1)  # (hd, n, hd)
                # row i of matrix p is basis vector i rotated to position p, so x_p @ R[p] rotates x_p
                self._rotations[key] = self(basis, torch.arange(n, device=device)).transpose(0, 1).contiguous()
        return self._rotations[key]

    def tables(self, n: int, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor,
                                                                               torch.Tensor]:
        """cos and sin of positions 0..n-1's angles, (n, head_dim), each angle repeated for its pair, and
        the pair swap (head_dim, head_dim), ``x @ swap == (-x_1, x_0, -x_3, x_2, ...)``; cached: the same
        for every layer call, so ReMask's iterations do not recompute sines and cosines."""
        key = (n, dtype, device)
        if key not in self._tables:
            with torch.inference_mode(False):     # a cache filled during inference must still serve training
                angles = torch.arange(n, device=device, dtype=dtype)[:, None] * self.inv_freq.to(dtype)[None, :]
                angles = torch.stack((angles, angles), dim=-1).flatten(-2)          # (n, head_dim): one per pair
                pair = torch.tensor([[0.0, 1.0], [-1.0, 0.0]], dtype=dtype, device=device)
                swap = torch.kron(torch.eye(self.head_dim // 2, dtype=dtype, device=device), pair)
                self._tables[key] = (angles.cos(), angles.sin(), swap)
        return self._tables[key]

    def forward(self, x: torch.Tensor, positions: torch.Tensor | None = None) -> torch.Tensor:
        """Rotate ``x`` (..., N, head_dim) at integer ``positions`` (N,); ``None`` means 0..N-1, done
        as one batched matrix product with the cached ``rotation``, or with ``swap_form`` as
        ``x cos + (x @ swap) sin`` from the cached ``tables``: the same rotation, float rounding apart
        (about 2e-7). An exported graph runs the four operations several times faster than an ``Einsum``
        (``pipeline/onnx_decoding.py``); torch keeps the matrices, with which every shipped run trained."""
        if positions is None:
            if x.shape[-1] != self.head_dim:
                raise ValueError(f"expected x (..., N, {self.head_dim}), got {tuple(x.shape)}")
            if self.swap_form:
                cos, sin, swap = self.tables(x.shape[-2], x.dtype, x.device)
                return x * cos + (x @ swap) * sin
            return torch.einsum("...nd,nde->...ne", x, self.rotation(x.shape[-2], x.dtype, x.device))
        if x.shape[-1] != self.head_dim or positions.shape != (x.shape[-2],):
            raise ValueError(f"expected x (..., {positions.shape[0] if positions.dim() else '?'}, {self.head_dim}) "
                             f"and positions (N,), got {tuple(x.shape)} and {tuple(positions.shape)}")
        angles = positions.to(x.dtype)[:, None] * self.inv_freq.to(x.dtype)[None, :]   # (N, head_dim/2)
        cos, sin = angles.cos(), angles.sin()
        x1, x2 = x[..., 0::2], x[..., 1::2]
        return torch.stack((x1 * cos - x2 * sin, x1 * sin + x2 * cos), dim=-1).flatten(-2)


@dataclass
class ConditionKV:
    """The AQ and task keys and values of one Bridge Attention layer, computed once per chunk.

    ``keys`` (B, H, N_aq + N_task, hd) are the AQ keys then the task keys, RoPE applied per branch and
    the task keys already scaled by tanh(g); ``values`` likewise (unscaled); ``key_padding``
    (B, N_aq + N_task) is True at padded task tokens (they get no attention), None without padding.
    ``attn_mask`` (B, 1, 1, num_self + N_aq + N_task), True where attention is allowed, is the padding
    already extended over ``num_self`` action tokens (built once per chunk, not once per iteration).
    ``aq_summary`` (batch, width), when the expert uses one, is added to every action token's input.
    """

    keys: torch.Tensor
    values: torch.Tensor
    key_padding: torch.Tensor | None
    aq_summary: torch.Tensor | None = None
    attn_mask: torch.Tensor | None = None


class BridgeAttention(nn.Module):
    """The paper's Bridge Attention over [self, AQ, task] keys; ``.gate`` is the scalar g.

    ``width`` is the action-token width, ``cond_width`` the VLM's width. Each stream's keys and values
    come from one linear layer (``kv_self``, ``kv_aq``, ``kv_task``) where the paper says "independent
    MLP projections" (docs/design.md, section 4).
    """

    def __init__(self, width: int, num_heads: int, cond_width: int | None = None) -> None:
        super().__init__()
        if width % num_heads:
            raise ValueError(f"width {width} is not divisible by num_heads {num_heads}")
        cond_width = width if cond_width is None else cond_width
        self.width, self.num_heads, self.head_dim = width, num_heads, width // num_heads
        self.q_proj = nn.Linear(width, width)
        self.kv_self = nn.Linear(width, 2 * width)
        self.kv_aq = nn.Linear(cond_width, 2 * width)
        self.kv_task = nn.Linear(cond_width, 2 * width)
        self.out_proj = nn.Linear(width, width)
        self.gate = nn.Parameter(torch.zeros(()))
        self.rope = RotaryEmbedding(self.head_dim)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.num_heads, self.head_dim).transpose(1, 2)   # (B, H, N, hd)

    def _kv(self, proj: nn.Linear, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        k, v = proj(x).chunk(2, dim=-1)
        k, v = self._heads(k), self._heads(v)
        return self.rope(k), v

    def condition_kv(self, aq: torch.Tensor, task: torch.Tensor, task_padding: torch.Tensor | None = None,
                     num_self: int | None = None) -> ConditionKV:
        """AQ and task keys/values from VLM states aq (B, N_aq, C) and task (B, N_task, C).

        With ``num_self`` (the number of action tokens ``forward`` will get) the attention mask is built
        here once; padding with no padded token is dropped (unmasked attention is the same and faster).
        """
        if aq.dim() != 3 or task.dim() != 3 or aq.shape[0] != task.shape[0]:
            raise ValueError(f"aq and task must be (batch, tokens, width) with one batch size, got "
                             f"{tuple(aq.shape)} and {tuple(task.shape)}")
        if task_padding is not None and task_padding.shape != task.shape[:2]:
            raise ValueError(f"task_padding must have shape {tuple(task.shape[:2])}, got {tuple(task_padding.shape)}")
        k_aq, v_aq = self._kv(self.kv_aq, aq)
        k_task, v_task = self._kv(self.kv_task, task)
        # tanh(g) Q K_task^T == Q (tanh(g) K_task)^T: scale the task keys, then one softmax over all keys
        keys = torch.cat([k_aq, torch.tanh(self.gate) * k_task], dim=2)
        values = torch.cat([v_aq, v_task], dim=2)
        if task_padding is None or (num_self is not None and not task_padding.any()):
            return ConditionKV(keys, values, None)
        key_padding = F.pad(task_padding, (k_aq.shape[2], 0), value=False)
        attn_mask = None if num_self is None else self._allowed(key_padding, num_self)
        return ConditionKV(keys, values, key_padding, attn_mask=attn_mask)

    @staticmethod
    def _allowed(key_padding: torch.Tensor, num_self: int) -> torch.Tensor:
        """(B, 1, 1, num_self + N) True where a query may attend: every self key, unpadded AQ/task keys."""
        return ~F.pad(key_padding, (num_self, 0), value=False)[:, None, None, :]

    def forward(self, x: torch.Tensor, aq: torch.Tensor | None = None, task: torch.Tensor | None = None,
                task_padding: torch.Tensor | None = None, condition: ConditionKV | None = None,
                return_attention: bool = False):
        """Attend from action tokens x (B, M, width) to [self, AQ, task]; returns (B, M, width).

        Pass the VLM states (``aq``, ``task``, ``task_padding``) or a precomputed ``condition``.
        With ``return_attention=True`` also returns alpha, shape (B, heads, M, M + N_aq + N_task).
        """
        if x.dim() != 3 or x.shape[-1] != self.width:
            raise ValueError(f"x must be (batch, tokens, {self.width}), got {tuple(x.shape)}")
        if condition is None:
            if aq is None or task is None:
                raise ValueError("give the VLM states aq and task, or a precomputed condition")
            condition = self.condition_kv(aq, task, task_padding)
        if condition.keys.shape[0] != x.shape[0]:
            raise ValueError(f"batch of x ({x.shape[0]}) and of the condition ({condition.keys.shape[0]}) differ")
        q = self.rope(self._heads(self.q_proj(x)))
        k_self, v_self = self._kv(self.kv_self, x)
        keys = torch.cat([k_self, condition.keys], dim=2)
        values = torch.cat([v_self, condition.values], dim=2)
        allowed = condition.attn_mask
        if condition.key_padding is not None and (allowed is None or allowed.shape[-1] != keys.shape[2]):
            allowed = self._allowed(condition.key_padding, k_self.shape[2])
        if return_attention:
            logits = q @ keys.transpose(-1, -2) / math.sqrt(self.head_dim)
            if allowed is not None:
                logits = logits.masked_fill(~allowed, float("-inf"))
            alpha = logits.softmax(dim=-1)
            z = alpha @ values
        else:
            z = F.scaled_dot_product_attention(q, keys, values, attn_mask=allowed)
        out = self.out_proj(z.transpose(1, 2).reshape(x.shape))
        return (out, alpha) if return_attention else out


class BridgeBlock(nn.Module):
    """Pre-norm block: x + BridgeAttention(norm(x)), then x + FFN(norm(x)) (paper: "linearly
    projected and added back via a residual connection, followed by a feed-forward network")."""

    def __init__(self, width: int, num_heads: int, cond_width: int | None = None, ffn_mult: int = 4,
                 dropout: float = 0.0) -> None:
        super().__init__()
        self.norm_attn = nn.LayerNorm(width)
        self.attn = BridgeAttention(width, num_heads, cond_width)
        self.norm_ffn = nn.LayerNorm(width)
        self.ffn = nn.Sequential(nn.Linear(width, ffn_mult * width), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(ffn_mult * width, width))
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, condition: ConditionKV, return_attention: bool = False):
        """Update action tokens x (B, M, width) given one layer's precomputed ``condition``."""
        attended = self.attn(self.norm_attn(x), condition=condition, return_attention=return_attention)
        if return_attention:
            attended, alpha = attended
        x = x + self.dropout(attended)
        x = x + self.dropout(self.ffn(self.norm_ffn(x)))
        return (x, alpha) if return_attention else x
