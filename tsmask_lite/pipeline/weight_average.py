r"""An exponential moving average (EMA) of a model's weights, for evaluation and saving.

Training updates the raw weights; the average follows them,
:math:`\bar\theta_t = d_t \bar\theta_{t-1} + (1 - d_t) \theta_t`, and is what validation decodes
with and what ``policy.safetensors`` holds. Diffusion-policy training uses it as standard practice
(the paper does not mention one). The decay warms up, :math:`d_t = \min(d, (1 + t) / (10 + t))`,
so the first steps' random weights fade out quickly instead of dominating for :math:`1 / (1 - d)`
steps. Integer buffers are copied, not averaged.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


class WeightAverage:
    """The running average of ``model``'s state dict with decay ``decay`` in (0, 1)."""

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        if not 0 < decay < 1:
            raise ValueError(f"the EMA decay must lie in (0, 1), got {decay}")
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    def decay_at(self, step: int) -> float:
        r""":math:`d_t = \min(d, (1 + t) / (10 + t))` after optimiser step ``step`` (1, 2, ...)."""
        return min(self.decay, (1 + step) / (10 + step))

    @torch.no_grad()
    def update(self, model: torch.nn.Module, step: int) -> None:
        """Fold the weights after optimiser step ``step`` into the average."""
        keep = self.decay_at(step)
        for name, value in model.state_dict().items():
            if value.is_floating_point():
                self.shadow[name].lerp_(value.detach(), 1 - keep)
            else:
                self.shadow[name].copy_(value)

    @contextmanager
    def applied(self, model: torch.nn.Module) -> Iterator[None]:
        """``model`` holds the average inside the block and its own weights again after it."""
        raw = {k: v.detach().clone() for k, v in model.state_dict().items()}
        model.load_state_dict(self.shadow)
        try:
            yield
        finally:
            model.load_state_dict(raw)
