r"""Uniform quantized action tokenization (paper, Sec. "Uniform Quantized Action Tokenization").

Two separate steps turn a continuous action into tokens:

1. ``ActionNormalizer`` maps each action dimension into :math:`\hat a_i \in [-1, 1]`
   with statistics fitted on a dataset (clipping what falls outside).
2. ``UniformActionTokenizer`` quantizes each normalised scalar into one of V = 256 equal bins with
   the paper's 257 edges

   .. math::  e_j = -1 + \frac{2j}{256}, \quad j = 0, \ldots, 256,

   left-closed bins :math:`[e_j, e_{j+1})`, the last bin closed at +1, and decodes token q to the
   bin centre. Inside [-1, 1] the round-trip error is at most half a bin, 1/V.

Both accept NumPy arrays and torch tensors and return the same kind.
"""

from __future__ import annotations

import numbers
from typing import Any, TypeVar

import numpy as np
import torch

ArrayLike = TypeVar("ArrayLike", np.ndarray, torch.Tensor)

NORMALIZATION_METHODS = ("quantile", "minmax")


def _check_float_array(x: Any, what: str) -> None:
    """Raise a clear error unless ``x`` is a floating-point NumPy array or torch tensor."""
    if isinstance(x, torch.Tensor):
        if not x.is_floating_point():
            raise TypeError(f"{what} must be a floating-point tensor, got dtype {x.dtype}")
    elif isinstance(x, np.ndarray):
        if not np.issubdtype(x.dtype, np.floating):
            raise TypeError(f"{what} must be a floating-point array, got dtype {x.dtype}")
    else:
        raise TypeError(f"{what} must be a numpy.ndarray or torch.Tensor, got {type(x).__name__}")


def _check_finite(x: ArrayLike, what: str) -> None:
    """Raise a clear error naming NaN or inf when ``x`` holds a non-finite value."""
    lib = torch if isinstance(x, torch.Tensor) else np
    if bool(lib.isnan(x).any()):
        raise ValueError(f"{what} contains NaN; actions must be finite numbers")
    if bool(lib.isinf(x).any()):
        raise ValueError(f"{what} contains inf; actions must be finite numbers")


class ActionNormalizer:
    """Per-dimension affine map of actions into [-1, 1], fitted on a dataset, with clipping.

    ``method="quantile"`` (default) uses the 1st and 99th percentiles per dimension, as OpenVLA
    and VLA-Adapter do, so rare outliers do not waste bins; ``method="minmax"`` uses the extremes.
    Normalised values are clipped to [-1, 1], which is the tokenizer's domain (paper:
    :math:`\\hat a_i \\in [-1, 1]`). A dimension whose low and high coincide (a constant action)
    normalises to 0 and unnormalises to that constant.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, method: str = "quantile") -> None:
        low = np.asarray(low, dtype=np.float64)
        high = np.asarray(high, dtype=np.float64)
        if low.ndim != 1 or low.shape != high.shape or low.size == 0:
            raise ValueError(
                f"low and high must be non-empty 1-D arrays of equal length, got shapes "
                f"{low.shape} and {high.shape}"
            )
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError("low and high must be finite")
        limit = float(np.finfo(np.float32).max)        # actions are normalised in float32: the span must fit
        if (np.abs(low) > limit).any() or (np.abs(high) > limit).any() or (np.abs(high - low) > limit).any():
            raise ValueError(f"low, high and high - low must stay below {limit:.3g} in magnitude (float32), "
                             f"got low {low.tolist()} and high {high.tolist()}")
        if (high < low).any():
            dims = np.flatnonzero(high < low).tolist()
            raise ValueError(f"high < low in dimensions {dims}")
        if method not in NORMALIZATION_METHODS:
            raise ValueError(f"unknown normalisation method {method!r}; expected one of {NORMALIZATION_METHODS}")
        self.low = low
        self.high = high
        self.method = method

    @property
    def dim(self) -> int:
        """Number of action dimensions D."""
        return self.low.size

    @classmethod
    def fit(cls, actions: np.ndarray | torch.Tensor, method: str = "quantile") -> ActionNormalizer:
        """Fit statistics on ``actions`` of shape (..., D): every leading axis is pooled."""
        _check_float_array(actions, "actions")
        data = actions.detach().cpu().numpy() if isinstance(actions, torch.Tensor) else actions
        if data.ndim < 1 or data.shape[-1] == 0 or data.size == 0:
            raise ValueError(f"actions must have shape (..., D) with D >= 1 and data, got {data.shape}")
        _check_finite(data, "actions")
        flat = data.reshape(-1, data.shape[-1]).astype(np.float64)
        if method == "quantile":
            low, high = np.quantile(flat, [0.01, 0.99], axis=0)
        elif method == "minmax":
            low, high = flat.min(axis=0), flat.max(axis=0)
        else:
            raise ValueError(f"unknown normalisation method {method!r}; expected one of {NORMALIZATION_METHODS}")
        return cls(low, high, method)

    def _stats_like(self, x: ArrayLike) -> tuple[ArrayLike, ArrayLike]:
        if x.shape[-1:] != (self.dim,):
            raise ValueError(f"expected actions with last dimension {self.dim}, got shape {tuple(x.shape)}")
        if isinstance(x, torch.Tensor):
            return (torch.as_tensor(self.low, dtype=x.dtype, device=x.device),
                    torch.as_tensor(self.high, dtype=x.dtype, device=x.device))
        return self.low.astype(x.dtype), self.high.astype(x.dtype)

    def normalize(self, actions: ArrayLike) -> ArrayLike:
        """Map raw actions (..., D) to [-1, 1]: 2 (a - low) / (high - low) - 1, then clip."""
        _check_float_array(actions, "actions")
        _check_finite(actions, "actions")
        low, high = self._stats_like(actions)
        span = high - low
        if isinstance(actions, torch.Tensor):
            scaled = torch.where(span > 0, 2 * (actions - low) / torch.where(span > 0, span, 1) - 1, 0)
            return scaled.clamp(-1.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            scaled = np.where(span > 0, 2 * (actions - low) / np.where(span > 0, span, 1) - 1, 0)
        return np.clip(scaled, -1.0, 1.0).astype(actions.dtype)

    def unnormalize(self, normalized: ArrayLike) -> ArrayLike:
        """Map values in [-1, 1] (..., D) back to raw actions: low + (x + 1) (high - low) / 2."""
        _check_float_array(normalized, "normalized actions")
        _check_finite(normalized, "normalized actions")
        low, high = self._stats_like(normalized)
        return low + (normalized + 1) * (high - low) / 2

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable statistics (they travel with datasets and checkpoints)."""
        return {"method": self.method, "low": self.low.tolist(), "high": self.high.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ActionNormalizer:
        """Inverse of ``to_dict``; a missing or malformed field is an error naming it."""
        if not isinstance(data, dict):
            raise TypeError(f"normaliser statistics must be a dict, got {type(data).__name__}")
        missing = [k for k in ("method", "low", "high") if k not in data]
        if missing:
            raise ValueError(f"normaliser statistics lack field(s) {missing}")
        return cls(np.asarray(data["low"], dtype=np.float64), np.asarray(data["high"], dtype=np.float64),
                   data["method"])

    def __repr__(self) -> str:
        return f"ActionNormalizer(dim={self.dim}, method={self.method!r})"


class UniformActionTokenizer:
    r"""V equal-width bins over [-1, 1] (paper: V = 256, 257 edges :math:`e_j = -1 + 2j/V`).

    ``encode`` maps each normalised scalar to the index j with :math:`e_j \le x < e_{j+1}`
    (x = 1 goes to the last bin); ``decode`` maps an index to its bin centre
    :math:`-1 + (2j + 1)/V`. Note the count: V bins need V + 1 edges; ``linspace(-1, 1, 256)``
    as edges gives only 255 bins.
    """

    def __init__(self, num_bins: int = 256) -> None:
        if isinstance(num_bins, bool) or not isinstance(num_bins, numbers.Integral) or num_bins < 1:
            raise ValueError(f"num_bins must be a positive int, got {num_bins!r}")
        num_bins = self.num_bins = int(num_bins)
        # e_j = -1 + 2j / V, exact for the paper's V = 256 (dyadic numbers) and e_V = 1 exactly.
        self.bin_edges = -1.0 + 2.0 * np.arange(num_bins + 1, dtype=np.float64) / num_bins
        self.bin_centers = ((self.bin_edges[:-1] + self.bin_edges[1:]) / 2).astype(np.float32)
        self._edges_t = torch.from_numpy(self.bin_edges)
        self._centers_t = torch.from_numpy(self.bin_centers)

    @property
    def max_error(self) -> float:
        """The round-trip bound inside [-1, 1]: half a bin width, 1/V."""
        return 1.0 / self.num_bins

    def encode(self, x: ArrayLike) -> ArrayLike:
        """Normalised actions in [-1, 1] (any shape) to int64 token indices in [0, V)."""
        _check_float_array(x, "actions to encode")
        _check_finite(x, "actions to encode")
        if isinstance(x, torch.Tensor):
            if x.numel() and (x.min() < -1 or x.max() > 1):
                raise ValueError(
                    f"actions to encode must lie in [-1, 1], got range [{x.min().item():.4g}, "
                    f"{x.max().item():.4g}]; normalise them with ActionNormalizer first"
                )
            edges = self._edges_t.to(x.device)
            q = torch.searchsorted(edges, x.detach().to(torch.float64).contiguous(), right=True) - 1
            return q.clamp_(max=self.num_bins - 1)
        if x.size and (x.min() < -1 or x.max() > 1):
            raise ValueError(
                f"actions to encode must lie in [-1, 1], got range [{x.min():.4g}, {x.max():.4g}]; "
                f"normalise them with ActionNormalizer first"
            )
        q = np.searchsorted(self.bin_edges, x.astype(np.float64), side="right") - 1
        return np.minimum(q, self.num_bins - 1).astype(np.int64)

    def decode(self, q: ArrayLike) -> ArrayLike:
        """Token indices in [0, V) (any integer dtype, any shape) to float32 bin centres."""
        if isinstance(q, torch.Tensor):
            if q.is_floating_point() or q.is_complex() or q.dtype == torch.bool:
                raise TypeError(f"tokens to decode must be an integer tensor, got dtype {q.dtype}")
            if q.numel() and (q.min() < 0 or q.max() >= self.num_bins):
                raise ValueError(
                    f"tokens to decode must lie in [0, {self.num_bins}), got range "
                    f"[{q.min().item()}, {q.max().item()}] (a [MASK] id left in the grid?)"
                )
            return self._centers_t.to(q.device)[q.long()]
        if not isinstance(q, np.ndarray):
            raise TypeError(f"tokens to decode must be a numpy.ndarray or torch.Tensor, got {type(q).__name__}")
        if not np.issubdtype(q.dtype, np.integer):
            raise TypeError(f"tokens to decode must be an integer array, got dtype {q.dtype}")
        if q.size and (q.min() < 0 or q.max() >= self.num_bins):
            raise ValueError(
                f"tokens to decode must lie in [0, {self.num_bins}), got range [{q.min()}, {q.max()}] "
                f"(a [MASK] id left in the grid?)"
            )
        return self.bin_centers[q]

    def __repr__(self) -> str:
        return f"UniformActionTokenizer(num_bins={self.num_bins})"
