r"""The Discrete Diffusion Action Expert (paper, Sec. "Discrete Diffusion Action Expert").

The expert reads a T x D grid of action tokens, some of them [MASK], and predicts V = 256 logits per
token. Each token is embedded over V + 1 ids (the extra id is [MASK]) plus a time-index and a
dimension-index embedding. "We construct an L-layer discrete diffusion action expert aligned with
the corresponding layers of the backbone network": block l (Bridge Attention + FFN) takes its AQ and
task keys/values from VLM layer l (``layer_aligned=True``). ``layer_aligned=False`` conditions every
block on the last VLM layer only: the ablation the paper's bridge argues against.

``aq_summary=True`` (on in the training defaults, off in a bare ``ExpertConfig``; not in the paper) adds a linear read-out of the last layer's AQ
stream to every action token's input embedding, a direct path that does not depend on attention
learning to find the Action Queries (RESULTS.md, "Probes and single-task runs").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
from torch import nn

from tsmask_lite.bridge import BridgeBlock, ConditionKV
from tsmask_lite.vlm import BackboneOutput


@dataclass
class ExpertConfig:
    """Sizes of the action expert; ``num_layers`` must equal the backbone's layer count."""

    T: int = 8
    D: int = 7
    num_bins: int = 256
    width: int = 64
    num_heads: int = 4
    num_layers: int = 3
    cond_width: int = 64
    layer_aligned: bool = True
    aq_summary: bool = False       # add a linear read-out of the last layer's AQ stream to every action token
    num_aq: int = 0                # AQ-stream length (needed with aq_summary and aux_regression)
    aux_regression: bool = False   # the model trains an auxiliary L1 head on the AQ stream (model.py)
    dropout: float = 0.0

    def to_dict(self) -> dict:
        """Plain dict."""
        return asdict(self)


class ActionExpert(nn.Module):
    """T x D action tokens in, (B, T, D, V) logits out, conditioned layer by layer on a backbone."""

    def __init__(self, config: ExpertConfig) -> None:
        super().__init__()
        self.config = config
        self.mask_id = config.num_bins
        w = config.width
        self.token_embedding = nn.Embedding(config.num_bins + 1, w)
        self.time_embedding = nn.Embedding(config.T, w)
        self.dim_embedding = nn.Embedding(config.D, w)
        self.cond_norms = nn.ModuleList([nn.LayerNorm(config.cond_width) for _ in range(config.num_layers)])
        self.blocks = nn.ModuleList([BridgeBlock(w, config.num_heads, config.cond_width, dropout=config.dropout)
                                     for _ in range(config.num_layers)])
        self.head = nn.Sequential(nn.LayerNorm(w), nn.Linear(w, config.num_bins))
        if config.aq_summary and config.num_aq < 1:
            raise ValueError("aq_summary needs num_aq, the length of the backbone's AQ stream")
        self.aq_summary = (nn.Sequential(nn.LayerNorm(config.num_aq * config.cond_width),
                                         nn.Linear(config.num_aq * config.cond_width, w))
                           if config.aq_summary else None)

    def condition(self, backbone: BackboneOutput) -> list[ConditionKV]:
        """Per block, the AQ and task keys/values: block l from VLM layer l (or all from the last).

        Computed once per chunk and reused across ReMask iterations.
        """
        cfg = self.config
        if backbone.num_layers != cfg.num_layers:
            raise ValueError(f"the expert has {cfg.num_layers} blocks but the backbone returned "
                             f"{backbone.num_layers} layers; layer-aligned conditioning needs one per block")
        task_padding = backbone.padding[:, backbone.task_index]
        conditions = []
        for layer, (block, norm) in enumerate(zip(self.blocks, self.cond_norms)):
            states = norm(backbone.hidden_states[layer if cfg.layer_aligned else -1])
            conditions.append(block.attn.condition_kv(states[:, backbone.aq_index], states[:, backbone.task_index],
                                                      task_padding, num_self=cfg.T * cfg.D))
        if self.aq_summary is not None:
            aq = backbone.hidden_states[-1][:, backbone.aq_index]
            if aq.shape[1] != cfg.num_aq:
                raise ValueError(f"the backbone's AQ stream has {aq.shape[1]} tokens, the expert expects {cfg.num_aq}")
            conditions[0] = replace(conditions[0], aq_summary=self.aq_summary(aq.flatten(1)))
        return conditions

    def forward(self, tokens: torch.Tensor, condition: list[ConditionKV], return_attention: bool = False):
        """Logits (B, T, D, V) for token grids (B, T, D) with ids in [0, V] (V = [MASK]).

        With ``return_attention=True`` also returns each block's attention weights.
        """
        cfg = self.config
        if tokens.dim() != 3 or tokens.shape[1:] != (cfg.T, cfg.D):
            raise ValueError(f"tokens must be (batch, {cfg.T}, {cfg.D}), got {tuple(tokens.shape)}")
        if tokens.dtype != torch.long:
            raise TypeError(f"tokens must be int64 ids, got {tokens.dtype}")
        if tokens.numel() and (tokens.min() < 0 or tokens.max() > self.mask_id):
            raise ValueError(f"token ids must lie in [0, {self.mask_id}] ({self.mask_id} is [MASK])")
        if len(condition) != cfg.num_layers:
            raise ValueError(f"expected {cfg.num_layers} per-layer conditions, got {len(condition)}")
        b = tokens.shape[0]
        x = (self.token_embedding(tokens) + self.time_embedding.weight[None, :, None, :]
             + self.dim_embedding.weight[None, None, :, :]).view(b, cfg.T * cfg.D, -1)
        if condition[0].aq_summary is not None:
            x = x + condition[0].aq_summary[:, None, :]
        attention = []
        for block, cond in zip(self.blocks, condition):
            x = block(x, cond, return_attention=return_attention)
            if return_attention:
                x, alpha = x
                attention.append(alpha)
        logits = self.head(x).view(b, cfg.T, cfg.D, cfg.num_bins)
        return (logits, attention) if return_attention else logits
