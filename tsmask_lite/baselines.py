"""The two action heads the paper argues against, behind the same backbone (issue: baselines).

* ``AutoregressiveHead``: the same T x D tokens predicted one at a time, left to right in time-major
  order (OpenVLA / RT-2 style): a causal transformer decoder with cross-attention to the VLM's last
  layer. Decoding reuses a key-value cache (its own tokens' keys and values, and the VLM memory's projected
  once per chunk), so each of the T * D passes processes one new token.
* ``RegressionHead``: one pass from the Action Queries to T x D continuous actions, trained with an
  L1 loss (the VLA-Adapter / OpenVLA-OFT style). ``binary_dims`` (LIBERO-mini's suction, dimension 3)
  are treated as the on/off commands they are, as the continuous-action VLAs treat the gripper: a
  logit per step trained with binary cross-entropy on "the command is on" (> 0), executed as +1 or
  -1 by its sign.

Both take a ``BackboneOutput`` (the VLM runs once per chunk) and return normalised actions in
[-1, 1] (``AutoregressiveHead`` via the tokenizer's bin centres).

``BaselineModel`` puts one of them behind the lite VLM with the interface the policy, the trainer
and the evaluation use for ``TSMaskModel`` (``loss``, ``decode`` to a T x D token grid, ``T``,
``D``, ``num_bins``), so ``python -m tsmask_lite.train --head regression`` trains a baseline on the
same data with the same recipe and ``python -m tsmask_lite.evaluate`` scores it with the same
command. The regression head's continuous chunk is put on the same uniform grid (256 bins over
[-1, 1]: at most 1/256 of the range lost) so every head decodes to the same kind of output.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from tsmask_lite.losses import masked_l1, masked_token_loss
from tsmask_lite.tokenizer import UniformActionTokenizer
from tsmask_lite.vlm import Backbone, BackboneOutput

HEADS = ("autoregressive", "regression")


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
        if cache is None:
            x = x + self.cross(h, memory, memory, key_padding_mask=memory_padding, need_weights=False)[0]
        else:
            x = x + self._cached_cross(h, memory, memory_padding, cache)
        return x + self.ffn(self.norm_ffn(x))

    def _cached_cross(self, h: torch.Tensor, memory: torch.Tensor, memory_padding: torch.Tensor,
                      cache: dict) -> torch.Tensor:
        """``self.cross`` with the memory's keys and values projected once per chunk (the VLM states do
        not change between the T * D passes), as ReMask reuses its task/AQ keys and values."""
        w, b = self.cross.in_proj_weight, self.cross.in_proj_bias
        width = h.shape[-1]
        if "memory_k" not in cache:
            k, v = nn.functional.linear(memory, w[width:], b[width:]).chunk(2, dim=-1)
            cache["memory_k"], cache["memory_v"] = self._heads(k), self._heads(v)
            cache["memory_allowed"] = ~memory_padding[:, None, None, :]
        q = self._heads(nn.functional.linear(h, w[:width], b[:width]))
        attended = nn.functional.scaled_dot_product_attention(q, cache["memory_k"], cache["memory_v"],
                                                              attn_mask=cache["memory_allowed"])
        return self.cross.out_proj(attended.transpose(1, 2).flatten(2))


class AutoregressiveHead(nn.Module):
    """Causal token decoder over the T * D action tokens (time-major), conditioned on the VLM."""

    def __init__(self, T: int, D: int, width: int, num_layers: int = 3, num_heads: int = 4, num_bins: int = 256,
                 memory_width: int | None = None) -> None:
        """``memory_width``: the VLM's width when it differs from the head's (the VLM's last layer is then
        projected to ``width`` once per chunk)."""
        super().__init__()
        self.T, self.D, self.num_bins = T, D, num_bins
        self.memory_proj = (nn.Linear(memory_width, width) if memory_width not in (None, width) else nn.Identity())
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
        memory = self.memory_proj(backbone.hidden_states[-1])
        for layer in self.layers:
            x = layer(x, memory, backbone.padding)
        return self.head(x).view(b, self.T, self.D, self.num_bins)

    @torch.inference_mode()
    def decode(self, backbone: BackboneOutput, greedy: bool = True, generator: torch.Generator | None = None,
               temperature: float = 1.0) -> torch.Tensor:
        """Token grids (B, T, D), one token per pass with a key-value cache (T * D passes); sampled ones
        from softmax(logits / ``temperature``)."""
        if not temperature > 0:
            raise ValueError(f"temperature must be positive, got {temperature}")
        memory = self.memory_proj(backbone.hidden_states[-1])
        b = memory.shape[0]
        caches = [{} for _ in self.layers]
        token = torch.full((b, 1), self.bos_id, dtype=torch.long, device=memory.device)
        out = []
        for n in range(self.T * self.D):
            x = self.token_embedding(token) + self.position_embedding[n]
            for layer, cache in zip(self.layers, caches):
                x = layer(x, memory, backbone.padding, cache)
            logits = self.head(x[:, -1])
            token = (logits.argmax(-1) if greedy else
                     torch.multinomial((logits / temperature).softmax(-1), 1, generator=generator).squeeze(-1))[:, None]
            out.append(token)
        return torch.cat(out, 1).view(b, self.T, self.D)


class RegressionHead(nn.Module):
    """Action Queries of the last VLM layer -> T x D actions in [-1, 1], in one pass (L1 loss; binary
    cross-entropy on the ``binary_dims``)."""

    def __init__(self, T: int, D: int, width: int, hidden: int = 256, binary_dims: tuple[int, ...] = ()) -> None:
        super().__init__()
        if any(not 0 <= d < D for d in binary_dims) or len(set(binary_dims)) != len(binary_dims):
            raise ValueError(f"binary_dims must be distinct action dimensions in [0, {D}), got {list(binary_dims)}")
        self.T, self.D = T, D
        self.mlp = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, T * D))
        binary = torch.zeros(D, dtype=torch.bool)
        binary[list(binary_dims)] = True
        self.register_buffer("binary", binary, persistent=False)

    def outputs(self, backbone: BackboneOutput) -> torch.Tensor:
        """The raw outputs (B, T, D): pre-tanh values, and logits on the binary dimensions."""
        aq = backbone.hidden_states[-1][:, backbone.aq_index].mean(1)
        return self.mlp(aq).view(-1, self.T, self.D)

    def forward(self, backbone: BackboneOutput) -> torch.Tensor:
        """Normalised actions (B, T, D); a binary dimension is +1 where its logit is positive, else -1."""
        raw = self.outputs(backbone)
        return torch.where(self.binary, torch.where(raw > 0, 1.0, -1.0), torch.tanh(raw))

    def loss(self, backbone: BackboneOutput, actions: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """Mean L1 error over valid steps of the continuous dimensions, plus the mean binary cross-entropy
        of the binary ones against "the command is on" (normalised action > 0)."""
        raw = self.outputs(backbone)
        continuous = ~self.binary
        loss = (masked_l1(torch.tanh(raw[..., continuous]), actions[..., continuous], valid) if continuous.any()
                else raw.new_zeros(()))
        if self.binary.any():
            bce = nn.functional.binary_cross_entropy_with_logits(
                raw[..., self.binary], (actions[..., self.binary] > 0).float(), reduction="none").mean(-1)
            keep = torch.ones_like(bce) if valid is None else valid.float()
            loss = loss + (bce * keep).sum() / keep.sum().clamp(min=1)
        return loss


@dataclass
class HeadConfig:
    """Which baseline head, and its sizes (stored in the checkpoint's JSON header)."""

    kind: str                      # "autoregressive" or "regression"
    T: int
    D: int
    width: int
    num_layers: int = 3            # decoder layers of the autoregressive head
    num_heads: int = 4
    num_bins: int = 256
    binary_dims: tuple[int, ...] = ()   # regression: on/off command dimensions (binary cross-entropy)

    def __post_init__(self) -> None:
        if self.kind not in HEADS:
            raise ValueError(f"unknown baseline head {self.kind!r}; valid heads: {', '.join(HEADS)}")
        self.binary_dims = tuple(self.binary_dims)
        if self.binary_dims and self.kind != "regression":
            raise ValueError(f"binary_dims belong to the regression head, not the {self.kind} head")

    def to_dict(self) -> dict:
        """Plain dict."""
        return asdict(self)


class BaselineModel(nn.Module):
    """The lite VLM with a baseline head where the TS-Mask action expert would be."""

    def __init__(self, backbone: Backbone, config: HeadConfig) -> None:
        super().__init__()
        self.backbone, self.config = backbone, config
        if config.kind == "autoregressive":
            self.head = AutoregressiveHead(config.T, config.D, backbone.width, config.num_layers, config.num_heads,
                                           config.num_bins)
        else:
            self.head = RegressionHead(config.T, config.D, backbone.width, binary_dims=config.binary_dims)
        self.tokenizer = UniformActionTokenizer(config.num_bins)

    def header(self) -> dict:
        """The checkpoint header's part for this head (``heads.py``): the head's config."""
        return {"head": self.config.to_dict()}

    @classmethod
    def from_header(cls, backbone: Backbone, header: dict) -> BaselineModel:
        """Inverse of ``header`` on ``backbone``."""
        return cls(backbone, HeadConfig(**header["head"]))

    @property
    def T(self) -> int:
        """Chunk length."""
        return self.config.T

    @property
    def D(self) -> int:
        """Action dimensions."""
        return self.config.D

    @property
    def num_bins(self) -> int:
        """Bins per action dimension."""
        return self.config.num_bins

    @torch.inference_mode()
    def decode(self, batch: dict[str, torch.Tensor], greedy: bool = True,
               generator: torch.Generator | None = None, return_history: bool = False, temperature: float = 1.0,
               **remask_settings) -> torch.Tensor:
        """A token grid (B, T, D) per sample; the backbone runs once. The autoregressive head samples at
        ``temperature`` unless ``greedy``; ReMask's other settings (``num_iters``, ``cached``) do not
        apply to these heads and are ignored."""
        if return_history:
            raise ValueError(f"the {self.config.kind} head has no ReMask iterations to return a history of")
        states = self.backbone(batch)
        if self.config.kind == "autoregressive":
            return self.head.decode(states, greedy=greedy, generator=generator, temperature=temperature)
        return self.tokenizer.encode(self.head(states))

    def loss(self, batch: dict[str, torch.Tensor], targets: torch.Tensor, actions: torch.Tensor,
             valid: torch.Tensor | None = None, label_smoothing: float = 0.0,
             bin_sigma: float = 0.0) -> dict[str, torch.Tensor]:
        """Teacher-forced cross-entropy over every valid token (autoregressive; the same soft targets
        as TS-Mask with ``bin_sigma``) or the L1 error of the normalised chunk ``actions`` (regression)."""
        states = self.backbone(batch)
        if self.config.kind == "autoregressive":
            every = torch.ones_like(targets, dtype=torch.bool)
            loss = masked_token_loss(self.head.logits(states, targets), targets, every, valid, label_smoothing,
                                     bin_sigma)
        else:
            loss = self.head.loss(states, actions, valid)
        return {"loss": loss}

    def parameter_counts(self, detail: bool = False) -> dict[str, int]:
        """Trainable parameters: backbone, head and total (``detail`` is accepted for the common interface)."""
        def count(module: nn.Module) -> int:
            return sum(p.numel() for p in module.parameters() if p.requires_grad)
        return {"backbone": count(self.backbone), "head": count(self.head), "total": count(self)}
