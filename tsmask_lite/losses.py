r"""Training losses (paper, Sec. "Training and Inference").

The masked-token cross-entropy over the masked set :math:`\mathcal{M}`,

.. math::  \mathcal{L}_{mask} = -\frac{1}{|\mathcal{M}|} \sum_{i \in \mathcal{M}} \log p_\theta(a_i \mid \tilde{\mathbf{a}}, \mathbf{H}),

a mean where the paper writes the sum (no :math:`1/|\mathcal{M}|`), so the loss does not grow with the
number of masked tokens; and the step-unroll loss: "after the first forward pass, high-confidence predictions are filled back
into the sequence, and a second prediction is performed on the remaining masked positions";
:math:`\mathcal{L}_{unroll}` is the same cross-entropy on the positions still masked. They combine as
:math:`\mathcal{L} = (\mathcal{L}_{mask} + \lambda \mathcal{L}_{unroll}) / (1 + \lambda)`, lambda = 0.5.
How many stay masked for the second pass: as many as the ReMask rule would leave at a random
iteration i in 1..I-1, :math:`\lceil \gamma(i/I) |\mathcal{M}| \rceil` (at least one).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import torch
import torch.nn.functional as F

from tsmask_lite.decoding import remask_gamma
from tsmask_lite.masking import lowest_k, make_mask, sample_mask_ratio


def neighbour_targets(targets: torch.Tensor, num_bins: int, sigma: float) -> torch.Tensor:
    """Soft targets (..., V): a Gaussian of width ``sigma`` bins around each target bin, summing to 1.

    Not in the paper (plain cross-entropy there): an option that tells the loss that bin 130 is a
    better guess than bin 5 when the answer is 128, since uniform bins are ordered.
    """
    return _neighbour_table(num_bins, float(sigma), targets.device)[targets]


@functools.lru_cache(maxsize=8)
def _neighbour_table(num_bins: int, sigma: float, device: torch.device) -> torch.Tensor:
    """Row k: the soft target of bin k (built once; the loss gathers rows instead of recomputing
    a Gaussian over V bins for every token of every batch: the same numbers, bit for bit)."""
    with torch.inference_mode(False):      # a table first built during inference must still serve training
        bins = torch.arange(num_bins, device=device, dtype=torch.float32)
        weight = torch.exp(-0.5 * ((bins - bins[:, None]) / sigma) ** 2)
        return weight / weight.sum(dim=-1, keepdim=True)


def masked_token_loss(logits: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor,
                      valid: torch.Tensor | None = None, label_smoothing: float = 0.0,
                      bin_sigma: float = 0.0) -> torch.Tensor:
    """Mean cross-entropy over masked positions only; logits (B, T, D, V), targets and mask (B, T, D).

    ``valid`` (B, T) or (B, T, D) excludes padded steps (a chunk running past the episode end).
    Positions outside the mask contribute nothing, whatever their logits. ``bin_sigma > 0`` uses
    ``neighbour_targets`` instead of one-hot targets (``label_smoothing`` is then ignored).
    """
    if logits.dim() != 4 or logits.shape[:3] != targets.shape or mask.shape != targets.shape:
        raise ValueError(f"expected logits (B, T, D, V) and targets, mask (B, T, D); got {tuple(logits.shape)}, "
                         f"{tuple(targets.shape)}, {tuple(mask.shape)}")
    if mask.dtype != torch.bool:
        raise TypeError(f"mask must be bool, got {mask.dtype}")
    weight = mask
    if valid is not None:
        weight = weight & (valid[..., None] if valid.dim() == 2 else valid).bool()
    if bin_sigma > 0:
        soft = neighbour_targets(targets, logits.shape[-1], bin_sigma)
        ce = -(soft * logits.float().log_softmax(dim=-1)).sum(dim=-1)
    else:
        ce = F.cross_entropy(logits.flatten(0, 2).float(), targets.flatten(), reduction="none",
                             label_smoothing=label_smoothing).view(targets.shape)
    ce = torch.where(weight, ce, torch.zeros_like(ce))   # where, not multiply: NaN logits outside stay out
    return ce.sum() / weight.sum().clamp(min=1)


def unroll_inputs(logits: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor, mask_id: int,
                  num_iters: int = 8, generator: torch.Generator | None = None,
                  fill_at_least_one: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """The second pass's input: back-fill the most confident predictions, keep the rest masked.

    Per sample a random iteration i in 1..I-1 sets how many stay masked, ceil(gamma(i/I) |M|) >= 1;
    those are the lowest-confidence masked positions. No gradient flows through the back-fill.
    ``fill_at_least_one`` (not the paper's count) keeps at most |M| - 1 masked when |M| >= 2, so the
    second pass always sees at least one back-filled prediction. Returns (tokens, still_masked).
    """
    if num_iters < 2:
        raise ValueError(f"the step-unroll loss needs num_iters >= 2, got {num_iters}")
    with torch.no_grad():
        probs = logits.detach().float().softmax(dim=-1)
        confidence, predicted = probs.max(dim=-1)
        b = targets.shape[0]
        n_masked = mask.flatten(1).sum(dim=1)
        iteration = torch.randint(1, num_iters, (b,), generator=generator)
        gamma = torch.tensor([remask_gamma(i / num_iters) for i in iteration.tolist()])
        keep_masked = torch.ceil(gamma * n_masked.cpu()).long()
        if fill_at_least_one:
            keep_masked = torch.minimum(keep_masked, n_masked.cpu() - 1)
        keep_masked = keep_masked.clamp(min=1).to(mask.device)
        ranked = torch.where(mask, confidence, torch.full_like(confidence, float("inf"))).flatten(1)
        still_masked = lowest_k(ranked, keep_masked[:, None]).view_as(mask) & mask
        tokens = torch.where(mask, predicted, targets)
        tokens = torch.where(still_masked, torch.full_like(tokens, mask_id), tokens)
    return tokens, still_masked


def unroll_backfill_skipped(T: int = 8, D: int = 4, num_iters: int = 8, samples: int = 100_000, seed: int = 0,
                            fill_at_least_one: bool = False) -> float:
    """Share of training samples (2D masks, ``sample_mask_ratio``) whose step-unroll pass back-fills
    nothing: ``unroll_inputs`` keeps ceil(gamma(i/I) |M|) masked, which is all of M when i = 1 and
    |M| <= 52 at I = 8. For those samples the second pass repeats the first, lowering the effective
    lambda. With ``fill_at_least_one`` only the single-token masks are left."""
    generator = torch.Generator().manual_seed(seed)
    mask = make_mask("2d", samples, T, D, sample_mask_ratio(samples, generator), generator)
    logits = torch.randn(samples, T, D, 8, generator=generator)      # the count does not depend on the logits
    _, still_masked = unroll_inputs(logits, torch.zeros(samples, T, D, dtype=torch.long), mask, 8, num_iters, generator,
                                    fill_at_least_one)
    return (still_masked == mask).flatten(1).all(dim=1).float().mean().item()


def combine_losses(mask_loss: torch.Tensor, unroll_loss: torch.Tensor, lam: float = 0.5) -> torch.Tensor:
    r"""The paper's :math:`(\mathcal{L}_{mask} + \lambda \mathcal{L}_{unroll}) / (1 + \lambda)`."""
    if lam < 0 or not math.isfinite(lam):
        raise ValueError(f"lambda must be a non-negative number, got {lam}")
    return (mask_loss + lam * unroll_loss) / (1 + lam)


def ts_mask_loss(predict: Callable[[torch.Tensor], torch.Tensor], targets: torch.Tensor, mask: torch.Tensor,
                 mask_id: int, lam: float = 0.5, num_iters: int = 8, valid: torch.Tensor | None = None,
                 generator: torch.Generator | None = None, label_smoothing: float = 0.0,
                 bin_sigma: float = 0.0, fill_at_least_one: bool = False) -> dict[str, torch.Tensor]:
    """Both passes: ``predict(tokens)`` gives logits for a (B, T, D) grid with ``mask_id`` at masked cells.

    Returns ``{"loss", "mask_loss", "unroll_loss"}``; with ``lam = 0`` the second pass is skipped
    (``unroll_loss`` is then 0).
    """
    if targets.dtype != torch.long or mask.shape != targets.shape:
        raise ValueError("targets must be int64 (B, T, D) and mask a bool tensor of the same shape")
    tokens = torch.where(mask, torch.full_like(targets, mask_id), targets)
    logits = predict(tokens)
    mask_loss = masked_token_loss(logits, targets, mask, valid, label_smoothing, bin_sigma)
    if lam == 0:
        return {"loss": mask_loss, "mask_loss": mask_loss, "unroll_loss": torch.zeros_like(mask_loss)}
    tokens2, mask2 = unroll_inputs(logits, targets, mask, mask_id, num_iters, generator, fill_at_least_one)
    unroll_loss = masked_token_loss(predict(tokens2), targets, mask2, valid, label_smoothing, bin_sigma)
    return {"loss": combine_losses(mask_loss, unroll_loss, lam), "mask_loss": mask_loss, "unroll_loss": unroll_loss}


def masked_l1(prediction: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Mean absolute error between (B, T, D) chunks over the valid (unpadded) steps ``valid`` (B, T)."""
    error = (prediction - target).abs()
    if valid is None:
        return error.mean()
    weight = valid[..., None].expand_as(error).float()
    return (error * weight).sum() / weight.sum().clamp(min=1)
