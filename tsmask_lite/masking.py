r"""Masks over the T x D action-token grid (paper, Sec. "Temporal-spatial 2D Token Masking").

For each sample the paper draws :math:`t \sim \mathrm{Uniform}(0, 1)` and the ratio

.. math::  r = \cos\left(\frac{\pi}{2} t\right),

then masks in two stages: the *temporal* stage picks round(rT) whole frames (all D dimensions);
the *spatial* stage, in every frame not already masked, picks round(rD) dimensions. The loss covers
the union. The 1D baseline (as in InterMask) masks round(rTD) positions uniformly at random.

The 2D union masks about :math:`1 - (1 - r)^2` of the grid, more than 1D at the same r, so a fair
ablation also compares against 1D masking at the *matched* count (``matched_random_mask_1d``):
same amount, different shape.

All masks are bool tensors of shape (batch, T, D), True where masked; ``ratio`` is a float or a
(batch,) tensor; every sample has at least one masked token (if the counts round to zero, one
uniformly chosen position is masked). ``round`` is round-half-up: floor(x + 0.5).
"""

from __future__ import annotations

import math
import numbers

import torch

MASK_SCHEMES = ("2d", "1d", "1d_matched")


def _check_grid(batch: int, T: int, D: int) -> None:
    for name, value in (("batch", batch), ("T", T), ("D", D)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")


def _check_generator(generator: torch.Generator | None) -> None:
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")


def _ratio_tensor(ratio: float | torch.Tensor, batch: int | None = None) -> torch.Tensor:
    """The per-sample ratio as a float64 (batch,) tensor, checked to be finite and in [0, 1].

    With ``batch=None`` the batch is the tensor's length (1 for a float or a 0-d tensor).
    """
    if batch is None:
        batch = ratio.shape[0] if isinstance(ratio, torch.Tensor) and ratio.dim() else 1
    if isinstance(ratio, torch.Tensor):
        if not ratio.is_floating_point():
            raise TypeError(f"ratio must be a floating-point tensor, got dtype {ratio.dtype}")
        if ratio.dim() == 0:
            ratio = ratio.expand(batch)
        if ratio.shape != (batch,):
            raise ValueError(f"ratio tensor must have shape ({batch},), got {tuple(ratio.shape)}")
        r = ratio.detach().to(device="cpu", dtype=torch.float64)
    elif isinstance(ratio, (float, int)) and not isinstance(ratio, bool):
        r = torch.full((batch,), float(ratio), dtype=torch.float64)
    else:
        raise TypeError(f"ratio must be a float or a ({batch},) tensor, got {type(ratio).__name__}")
    if not torch.isfinite(r).all():
        raise ValueError("ratio contains NaN or inf")
    if (r < 0).any() or (r > 1).any():
        raise ValueError(f"ratio must lie in [0, 1], got range [{r.min().item():.4g}, {r.max().item():.4g}]")
    return r


def _round_half_up(x: torch.Tensor) -> torch.Tensor:
    return torch.floor(x + 0.5).long()


def lowest_k(scores: torch.Tensor, k: torch.Tensor | int, stable: bool = True) -> torch.Tensor:
    """True at the ``k`` lowest entries along the last axis of ``scores``: each entry's rank, compared
    with k. ``k`` is an int or a tensor that broadcasts against the ranks, e.g. (batch, 1).

    With ``stable`` ties go to the earlier entry: the rank of entry j is #{i: s_i < s_j} +
    #{i < j: s_i = s_j}, a stable sort's rank counted by pairwise comparison (n x n per row; the
    grids here have 32 entries), which an exported ONNX graph can run and a stable sort it cannot
    (``pipeline/onnx_decoding.py``). Without, the ranks come from a double argsort with torch's
    default sort: the masks below draw uniform noise and rank it so, as they always have, so a
    seed gives the same masks."""
    if not stable:
        return scores.argsort(dim=-1).argsort(dim=-1) < k
    n = scores.shape[-1]
    before = torch.ones(n, n, dtype=torch.bool, device=scores.device).tril(-1)       # [j, i]: i < j
    a, b = scores.unsqueeze(-1), scores.unsqueeze(-2)                                 # s_j, s_i
    return ((b < a) | ((b == a) & before)).sum(dim=-1) < k


def _choose_k(scores: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Along the last axis of ``scores`` (uniform noise), mark the k lowest-ranked entries True."""
    return lowest_k(scores, k.view(-1, *([1] * (scores.dim() - 1))), stable=False)


def cosine_schedule(t: float | torch.Tensor) -> float | torch.Tensor:
    r"""The paper's masking ratio :math:`r = \cos(\pi t / 2)` for t in [0, 1] (float or tensor)."""
    if isinstance(t, torch.Tensor):
        if not t.is_floating_point():
            raise TypeError(f"t must be a floating-point tensor, got dtype {t.dtype}")
        if not torch.isfinite(t).all() or (t < 0).any() or (t > 1).any():
            raise ValueError("t must be finite and lie in [0, 1]")
        return torch.cos(math.pi / 2 * t)
    if isinstance(t, bool) or not isinstance(t, (float, int)):
        raise TypeError(f"t must be a float or a tensor, got {type(t).__name__}")
    if not 0 <= t <= 1:
        raise ValueError(f"t must lie in [0, 1], got {t!r}")
    return math.cos(math.pi / 2 * t)


def sample_mask_ratio(batch: int, generator: torch.Generator | None = None) -> torch.Tensor:
    r"""Per-sample ratios for training: :math:`t \sim U(0, 1)`, :math:`r = \cos(\pi t / 2)`; shape (batch,)."""
    _check_grid(batch, 1, 1)
    _check_generator(generator)
    return cosine_schedule(torch.rand(batch, generator=generator, dtype=torch.float64))


def random_mask_1d_count(ratio: float | torch.Tensor, T: int, D: int) -> torch.Tensor:
    """Masked tokens per sample under the 1D rule: max(1, round(r T D)); shape (batch,)."""
    r = _ratio_tensor(ratio)
    _check_grid(1, T, D)
    return _round_half_up(r * T * D).clamp(min=1)


def temporal_spatial_counts(ratio: float | torch.Tensor, T: int, D: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's two counts per sample: frames round(rT), and tokens per other frame round(rD)."""
    r = _ratio_tensor(ratio)
    _check_grid(1, T, D)
    return _round_half_up(r * T), _round_half_up(r * D)


def temporal_spatial_mask_count(ratio: float | torch.Tensor, T: int, D: int) -> torch.Tensor:
    """Size of the 2D union: max(1, round(rT) D + (T - round(rT)) round(rD)); shape (batch,)."""
    frames, per_frame = temporal_spatial_counts(ratio, T, D)
    return (frames * D + (T - frames) * per_frame).clamp(min=1)


def temporal_stage(batch: int, T: int, ratio: float | torch.Tensor,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """Stage 1 of the 2D mask: round(rT) frames chosen uniformly per sample; bool (batch, T)."""
    _check_grid(batch, T, 1)
    _check_generator(generator)
    r = _ratio_tensor(ratio, batch)
    frames = _round_half_up(r * T)
    return _choose_k(torch.rand(batch, T, generator=generator), frames)


def spatial_stage(batch: int, T: int, D: int, ratio: float | torch.Tensor,
                  generator: torch.Generator | None = None) -> torch.Tensor:
    """Stage 2 of the 2D mask: round(rD) dimensions chosen uniformly in every frame; bool (batch, T, D).

    The paper applies it to the frames the temporal stage left; the union is the same either way.
    """
    _check_grid(batch, T, D)
    _check_generator(generator)
    r = _ratio_tensor(ratio, batch)
    per_frame = _round_half_up(r * D)
    return _choose_k(torch.rand(batch, T, D, generator=generator), per_frame)


def _at_least_one(mask: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Mask one uniformly chosen position in every sample that has none (draws noise always)."""
    batch, T, D = mask.shape
    fallback = torch.randint(0, T * D, (batch,), generator=generator)
    empty = ~mask.flatten(1).any(dim=1)
    flat = mask.flatten(1).clone()
    flat[empty, fallback[empty]] = True
    return flat.view(batch, T, D)


def temporal_spatial_mask(batch: int, T: int, D: int, ratio: float | torch.Tensor,
                          generator: torch.Generator | None = None,
                          return_stages: bool = False):
    """The paper's 2D temporal-spatial mask: the union of the temporal and spatial stages.

    Returns a bool (batch, T, D) mask; with ``return_stages=True`` returns
    ``(mask, temporal_cells, spatial_cells)`` where ``temporal_cells`` are the cells of the chosen
    frames and ``spatial_cells`` the cells masked in the other frames (including the at-least-one
    fallback), so ``mask == temporal_cells | spatial_cells`` and the two are disjoint.
    """
    _check_grid(batch, T, D)
    frames = temporal_stage(batch, T, ratio, generator)
    temporal_cells = frames[:, :, None].expand(batch, T, D)
    spatial_cells = spatial_stage(batch, T, D, ratio, generator) & ~temporal_cells
    mask = _at_least_one(temporal_cells | spatial_cells, generator)
    if return_stages:
        return mask, temporal_cells.clone(), mask & ~temporal_cells
    return mask


def _uniform_mask(batch: int, T: int, D: int, counts: torch.Tensor,
                  generator: torch.Generator | None) -> torch.Tensor:
    scores = torch.rand(batch, T * D, generator=generator)
    return _choose_k(scores, counts).view(batch, T, D)


def random_mask_1d(batch: int, T: int, D: int, ratio: float | torch.Tensor,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """The 1D baseline: max(1, round(r T D)) positions uniformly at random; bool (batch, T, D)."""
    _check_grid(batch, T, D)
    _check_generator(generator)
    r = _ratio_tensor(ratio, batch)
    return _uniform_mask(batch, T, D, random_mask_1d_count(r, T, D), generator)


def matched_random_mask_1d(batch: int, T: int, D: int, ratio: float | torch.Tensor,
                           generator: torch.Generator | None = None) -> torch.Tensor:
    """1D masking at the 2D mask's count: as many positions as ``temporal_spatial_mask`` at the
    same r, placed uniformly at random. Same amount as 2D, no frame or dimension structure."""
    _check_grid(batch, T, D)
    _check_generator(generator)
    r = _ratio_tensor(ratio, batch)
    return _uniform_mask(batch, T, D, temporal_spatial_mask_count(r, T, D), generator)


_MASK_FUNCTIONS = {"2d": temporal_spatial_mask, "1d": random_mask_1d, "1d_matched": matched_random_mask_1d}


def make_mask(scheme: str, batch: int, T: int, D: int, ratio: float | torch.Tensor,
              generator: torch.Generator | None = None) -> torch.Tensor:
    """Dispatch by name: ``"2d"`` (the paper), ``"1d"`` (same r) or ``"1d_matched"`` (same count)."""
    try:
        fn = _MASK_FUNCTIONS[scheme]
    except KeyError:
        raise ValueError(f"unknown mask scheme {scheme!r}; expected one of {MASK_SCHEMES}") from None
    return fn(batch, T, D, ratio, generator)


def expected_masked_fraction(scheme: str, T: int, D: int, num_points: int = 20000) -> float:
    r"""E over :math:`t \sim U(0,1)` of the masked fraction under ``scheme``, by the midpoint rule.

    The counts are deterministic given r, so this is exact up to the quadrature.
    """
    if scheme not in MASK_SCHEMES:
        raise ValueError(f"unknown mask scheme {scheme!r}; expected one of {MASK_SCHEMES}")
    t = (torch.arange(num_points, dtype=torch.float64) + 0.5) / num_points
    r = cosine_schedule(t)
    counts = random_mask_1d_count(r, T, D) if scheme == "1d" else temporal_spatial_mask_count(r, T, D)
    return counts.double().mean().item() / (T * D)


def mask_structure(mask: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-sample structure of a (batch, T, D) mask: masked fraction, whole frames, whole dimensions.

    ``whole_frames`` counts frames with all D tokens masked (a gap in time the model must bridge);
    ``whole_dims`` counts dimensions masked at every one of the T steps.
    """
    if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool or mask.dim() != 3:
        raise ValueError("mask must be a bool tensor of shape (batch, T, D)")
    return {
        "fraction": mask.float().mean(dim=(1, 2)),
        "whole_frames": mask.all(dim=2).sum(dim=1),
        "whole_dims": mask.all(dim=1).sum(dim=1),
    }
