"""The two action heads the paper argues against, behind the same backbone (issue: baselines).

* ``AutoregressiveHead``: the same T x D tokens predicted one at a time, left to right in time-major
  order (OpenVLA / RT-2 style): a causal transformer decoder with cross-attention to the VLM's last
  layer. Decoding reuses a key-value cache, so each of the T * D passes processes one new token.
* ``RegressionHead``: one pass from the Action Queries to T x D continuous actions, trained with an
  L1 loss (the VLA-Adapter / OpenVLA-OFT style).

Both take a ``BackboneOutput`` (the VLM runs once per chunk) and return normalised actions in
[-1, 1] (``AutoregressiveHead`` via the tokenizer's bin centres).
"""

from __future__ import annotations

import torch
from torch import nn

from tsmask_lite.losses import masked_l1
from tsmask_lite.vlm import BackboneOutput


class _DecoderLayer(nn.Module):
    """Pre-norm causal self-attention (with a key-value cache), cross-attention to the VLM, FFN."""

    def __init__(self, width: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.norm_self, self.norm_cross, self.norm_ffn = nn.LayerNorm(width), nn.LayerNorm(width), nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.self_out = nn.Linear(width, width)
        self.cross = nn.MultiheadAttention(width, num_heads, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width))

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, w = x.shape
        return x.view(b, n, self.num_heads, w // self.num_heads).transpose(1, 2)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, memory_padding: torch.Tensor,
                cache: dict | None = None) -> torch.Tensor:
        """x (B, N, w): the whole sequence (causal mask) or, with ``cache``, only the new tokens."""
        q, k, v = (self._heads(t) for t in self.qkv(self.norm_self(x)).chunk(3, dim=-1))
        if cache is not None:
            if "k" in cache:
                k, v = torch.cat([cache["k"], k], dim=2), torch.cat([cache["v"], v], dim=2)
            cache["k"], cache["v"] = k, v
            attended = nn.functional.scaled_dot_product_attention(q, k, v)     # new tokens see all earlier ones
        else:
            attended = nn.functional.scaled_dot_product_attention(q, k, v, is_causal=True)
        x = x + self.self_out(attended.transpose(1, 2).flatten(2))
        h = self.norm_cross(x)
        x = x + self.cross(h, memory, memory, key_padding_mask=memory_padding, need_weights=False)[0]
        return x + self.ffn(self.norm_ffn(x))


class AutoregressiveHead(nn.Module):
    """Causal token decoder over the T * D action tokens (time-major), conditioned on the VLM."""

    def __init__(self, T: int, D: int, width: int, num_layers: int = 3, num_heads: int = 4, num_bins: int = 256) -> None:
        super().__init__()
        self.T, self.D, self.num_bins = T, D, num_bins
        self.bos_id = num_bins
        self.token_embedding = nn.Embedding(num_bins + 1, width)
        self.position_embedding = nn.Parameter(torch.randn(T * D, width) * 0.02)
        self.layers = nn.ModuleList([_DecoderLayer(width, num_heads) for _ in range(num_layers)])
        self.head = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, num_bins))

    def logits(self, backbone: BackboneOutput, tokens: torch.Tensor) -> torch.Tensor:
        """Teacher-forced logits (B, T, D, V) for target tokens (B, T, D): position n sees tokens < n."""
        b = tokens.shape[0]
        flat = tokens.reshape(b, self.T * self.D)
        inputs = torch.cat([torch.full((b, 1), self.bos_id, dtype=torch.long, device=tokens.device), flat[:, :-1]], 1)
        x = self.token_embedding(inputs) + self.position_embedding
        memory = backbone.hidden_states[-1]
        for layer in self.layers:
            x = layer(x, memory, backbone.padding)
        return self.head(x).view(b, self.T, self.D, self.num_bins)

    @torch.no_grad()
    def decode(self, backbone: BackboneOutput, greedy: bool = True) -> torch.Tensor:
        """Token grids (B, T, D), one token per pass with a key-value cache (T * D passes)."""
        memory = backbone.hidden_states[-1]
        b = memory.shape[0]
        caches = [{} for _ in self.layers]
        token = torch.full((b, 1), self.bos_id, dtype=torch.long, device=memory.device)
        out = []
        for n in range(self.T * self.D):
            x = self.token_embedding(token) + self.position_embedding[n]
            for layer, cache in zip(self.layers, caches):
                x = layer(x, memory, backbone.padding, cache)
            logits = self.head(x[:, -1])
            token = (logits.argmax(-1) if greedy else torch.multinomial(logits.softmax(-1), 1).squeeze(-1))[:, None]
            out.append(token)
        return torch.cat(out, 1).view(b, self.T, self.D)


class RegressionHead(nn.Module):
    """Action Queries of the last VLM layer -> T x D actions in [-1, 1], in one pass (L1 loss)."""

    def __init__(self, T: int, D: int, width: int, hidden: int = 256) -> None:
        super().__init__()
        self.T, self.D = T, D
        self.mlp = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, T * D))

    def forward(self, backbone: BackboneOutput) -> torch.Tensor:
        """Normalised actions (B, T, D)."""
        aq = backbone.hidden_states[-1][:, backbone.aq_index].mean(1)
        return torch.tanh(self.mlp(aq)).view(-1, self.T, self.D)

    def loss(self, backbone: BackboneOutput, actions: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """Mean L1 error over valid steps."""
        return masked_l1(self(backbone), actions, valid)
