"""TS-Mask VLA at course scale: a backbone plus the layer-aligned action expert (paper, Fig. "Overview").

``TSMaskModel`` joins any ``Backbone`` (the lite VLM by default) and the ``ActionExpert``, and gives
the three things the rest of the course needs: logits for a token grid, ReMask decoding of a chunk
with the backbone run once and its task/AQ keys and values reused across iterations (the paper's
"the VLM encodes multimodal context and conditions the Discrete Diffusion Action Expert"; the
condition does not change between iterations), and the training loss.

With ``ExpertConfig.aux_regression`` the model also owns ``aux_head``, an L1 regression of the
normalised chunk from the last layer's AQ stream, trained beside the TS-Mask loss and unused at
inference: not in the paper, whose backbone starts pretrained; a backbone trained from scratch gets
only the sparse cross-entropy signal otherwise.
"""

from __future__ import annotations

import torch
from torch import nn

from tsmask_lite.action_expert import ActionExpert, ExpertConfig
from tsmask_lite.decoding import remask_decode
from tsmask_lite.losses import masked_l1, ts_mask_loss
from tsmask_lite.masking import make_mask, sample_mask_ratio
from tsmask_lite.vlm import Backbone


class TSMaskModel(nn.Module):
    """Backbone + Discrete Diffusion Action Expert, with cached ReMask decoding."""

    def __init__(self, backbone: Backbone, expert: ActionExpert) -> None:
        super().__init__()
        if backbone.num_layers != expert.config.num_layers:
            raise ValueError(f"backbone has {backbone.num_layers} layers, expert {expert.config.num_layers} blocks: "
                             f"layer-aligned conditioning needs one block per layer")
        if backbone.width != expert.config.cond_width:
            raise ValueError(f"backbone width {backbone.width} != expert cond_width {expert.config.cond_width}")
        self.backbone = backbone
        self.expert = expert
        cfg = expert.config
        # course-scale addition, used in training only: L1 regression of the chunk from the last layer's AQ
        # stream, so the from-scratch backbone gets a dense signal to learn where things are
        self.aux_head = (nn.Sequential(nn.LayerNorm(cfg.num_aq * backbone.width),
                                       nn.Linear(cfg.num_aq * backbone.width, cfg.T * cfg.D))
                         if cfg.aux_regression else None)
        if cfg.aux_regression and cfg.num_aq < 1:
            raise ValueError("aux_regression needs the expert's num_aq, the length of the backbone's AQ stream")

    def header(self) -> dict:
        """The checkpoint header's part for this head (``heads.py``): the expert's config."""
        return {"expert": self.expert.config.to_dict()}

    @classmethod
    def from_header(cls, backbone: Backbone, header: dict) -> TSMaskModel:
        """Inverse of ``header`` on ``backbone``."""
        return cls(backbone, ActionExpert(ExpertConfig(**header["expert"])))

    @property
    def T(self) -> int:
        """Chunk length."""
        return self.expert.config.T

    @property
    def D(self) -> int:
        """Action dimensions."""
        return self.expert.config.D

    @property
    def num_bins(self) -> int:
        """Bins per action dimension."""
        return self.expert.config.num_bins

    @property
    def mask_id(self) -> int:
        """The [MASK] id, V."""
        return self.expert.mask_id

    def logits(self, batch: dict[str, torch.Tensor], tokens: torch.Tensor) -> torch.Tensor:
        """Run backbone and expert on one observation batch and token grid; logits (B, T, D, V)."""
        return self.expert(tokens, self.expert.condition(self.backbone(batch)))

    def decode(self, batch: dict[str, torch.Tensor], num_iters: int = 8, cached: bool = True,
               temperature: float = 1.0, greedy: bool = False, rule: str = "remask",
               generator: torch.Generator | None = None, return_history: bool = False):
        """ReMask-decode one chunk per sample: token grid (B, T, D) (and the history if asked).

        ``cached=True`` runs the backbone once and reuses the per-layer AQ/task keys and values
        across the ``num_iters`` iterations; ``cached=False`` recomputes everything each time.
        """
        cfg = self.expert.config
        batch_size = batch["instruction_ids"].shape[0]
        if cached:
            condition = self.expert.condition(self.backbone(batch))

            def predict(tokens, mask):
                return self.expert(tokens, condition)
        else:
            def predict(tokens, mask):
                return self.logits(batch, tokens)
        return remask_decode(predict, batch_size, cfg.T, cfg.D, num_iters, mask_id=self.mask_id,
                             temperature=temperature, greedy=greedy, rule=rule, generator=generator,
                             return_history=return_history, device=batch["instruction_ids"].device)

    def loss(self, batch: dict[str, torch.Tensor], targets: torch.Tensor, mask_scheme: str = "2d",
             lam: float = 0.5, num_iters: int = 8, valid: torch.Tensor | None = None,
             generator: torch.Generator | None = None, label_smoothing: float = 0.0,
             bin_sigma: float = 0.0, actions: torch.Tensor | None = None,
             aux_weight: float = 1.0, fill_at_least_one: bool = False) -> dict[str, torch.Tensor]:
        """Training loss for target token grids (B, T, D): sample r per sample, mask with
        ``mask_scheme`` ("2d", "1d" or "1d_matched"), L = (L_mask + lam L_unroll) / (1 + lam).

        The backbone runs once; both passes of the step-unroll loss reuse its states. With an
        ``aux_head``, ``actions`` (B, T, D) normalised adds ``aux_weight`` times its L1 error
        (``losses["aux_loss"]``).
        """
        cfg = self.expert.config
        b = targets.shape[0]
        mask = make_mask(mask_scheme, b, cfg.T, cfg.D, sample_mask_ratio(b, generator), generator).to(targets.device)
        states = self.backbone(batch)
        condition = self.expert.condition(states)
        losses = ts_mask_loss(lambda tokens: self.expert(tokens, condition), targets, mask, self.mask_id, lam,
                              num_iters, valid, generator, label_smoothing, bin_sigma, fill_at_least_one)
        if self.aux_head is not None:
            if actions is None:
                raise ValueError("a model with an aux_head needs the normalised actions for its loss")
            aq = states.hidden_states[-1][:, states.aq_index].flatten(1)
            losses["aux_loss"] = masked_l1(self.aux_head(aq).view_as(actions), actions, valid)
            losses["loss"] = losses["loss"] + aux_weight * losses["aux_loss"]
        losses["mask"] = mask
        return losses

    def parameter_counts(self, detail: bool = False) -> dict[str, int]:
        """Trainable parameters: backbone, expert (and aux_head) and total; with ``detail`` also per named part
        ("backbone.image_encoder", "expert.blocks", ...)."""
        def count(params) -> int:
            return sum(p.numel() for p in params if p.requires_grad)
        counts = {"backbone": count(self.backbone.parameters()), "expert": count(self.expert.parameters()),
                  "total": count(self.parameters())}
        if self.aux_head is not None:
            counts["aux_head"] = count(self.aux_head.parameters())
        if detail:
            for part, module in (("backbone", self.backbone), ("expert", self.expert)):
                for name, child in module.named_children():
                    counts[f"{part}.{name}"] = count(child.parameters())
                for name, param in module.named_parameters(recurse=False):
                    counts[f"{part}.{name}"] = count([param])
        return counts
