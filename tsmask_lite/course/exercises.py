"""Check functions for the notebooks' exercises (docs/design.md, section 7.3).

A student fills a small function in a notebook and passes it to a ``check_*`` helper, which says
"correct", shows what is wrong, or says "not attempted yet" while the stub still raises
``NotImplementedError``, so the notebook runs top to bottom either way. The reference solutions are
the library's own functions (``UniformActionTokenizer.encode``, ``masking.temporal_stage``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from tsmask_lite.masking import temporal_spatial_counts
from tsmask_lite.tokenizer import UniformActionTokenizer

CORRECT, WRONG, NOT_ATTEMPTED = "correct", "wrong", "not attempted yet"


@dataclass(frozen=True)
class CheckResult:
    """Outcome of an exercise check: ``status`` is one of correct / wrong / not attempted yet."""

    status: str
    message: str

    @property
    def passed(self) -> bool:
        return self.status == CORRECT

    def __str__(self) -> str:
        return f"[{self.status}] {self.message}"


def check_encode_scalar(encode_scalar: Callable[[float], int]) -> CheckResult:
    """Check a student's scalar encoder against the paper's rule (V = 256, 257 edges, left-closed
    bins, the last bin closed at +1) on edges, centres, both ends and random points."""
    tok = UniformActionTokenizer(256)
    rng = np.random.default_rng(0)
    probes = np.concatenate([
        [-1.0, 1.0, 0.0, np.nextafter(1.0, 0.0), np.nextafter(-1.0, 0.0)],
        tok.bin_edges[1:-1:17], tok.bin_centers[::13].astype(np.float64),
        np.nextafter(tok.bin_edges[1:-1:29], -2.0), rng.uniform(-1, 1, 200),
    ])
    expected = tok.encode(probes)
    for x, want in zip(probes.tolist(), expected.tolist()):
        try:
            got = encode_scalar(x)
        except NotImplementedError:
            return CheckResult(NOT_ATTEMPTED, f"{encode_scalar.__name__} still raises NotImplementedError: fill it in.")
        except Exception as exc:  # the student's code failed: show how
            return CheckResult(WRONG, f"encode_scalar({x!r}) raised {type(exc).__name__}: {exc}")
        if isinstance(got, (bool, np.bool_)) or not isinstance(got, (int, np.integer)):
            return CheckResult(WRONG, f"encode_scalar({x!r}) returned {got!r}; return a Python int bin index")
        if got != want:
            hint = " (the right edge +1 belongs to the last bin, 255)" if x == 1.0 else ""
            return CheckResult(WRONG, f"encode_scalar({x!r}) returned {got}, expected {want}{hint}")
    return CheckResult(CORRECT, f"all {len(probes)} probes map to the paper's bins.")


def check_temporal_stage(temporal_stage: Callable[..., torch.Tensor]) -> CheckResult:
    """Check a student's ``temporal_stage(batch, T, ratio, generator)``: bool (batch, T), exactly
    round(rT) frames per sample (per-sample ratios honoured), frames chosen at random and
    reproducible under a seeded generator."""
    batch, T = 64, 8
    ratio = torch.linspace(0.0, 1.0, batch, dtype=torch.float64)
    want, _ = temporal_spatial_counts(ratio, T, 1)
    try:
        frames = temporal_stage(batch, T, ratio, torch.Generator().manual_seed(0))
    except NotImplementedError:
        return CheckResult(NOT_ATTEMPTED, f"{temporal_stage.__name__} still raises NotImplementedError: fill it in.")
    except Exception as exc:
        return CheckResult(WRONG, f"temporal_stage raised {type(exc).__name__}: {exc}")
    if not isinstance(frames, torch.Tensor) or frames.dtype != torch.bool:
        return CheckResult(WRONG, f"return a bool tensor, got {type(frames).__name__} "
                                  f"{getattr(frames, 'dtype', '')}")
    if frames.shape != (batch, T):
        return CheckResult(WRONG, f"expected shape ({batch}, {T}) (one flag per frame), got {tuple(frames.shape)}")
    got = frames.sum(dim=1)
    bad = (got != want).nonzero().flatten()
    if len(bad):
        i = bad[0].item()
        return CheckResult(WRONG, f"sample {i} with r = {ratio[i].item():.3f} masks {got[i].item()} frames; "
                                  f"the paper's rule round(rT) gives {want[i].item()}")
    again = temporal_stage(batch, T, ratio, torch.Generator().manual_seed(0))
    if not torch.equal(frames, again):
        return CheckResult(WRONG, "the same seeded generator gave different frames: draw all randomness "
                                  "from the generator argument")
    half = temporal_stage(2000, T, 0.5, torch.Generator().manual_seed(1)).float().mean(dim=0)
    if (half - 0.5).abs().max() > 0.06:
        return CheckResult(WRONG, f"at r = 0.5 each frame should be chosen about half the time; per-frame "
                                  f"rates were {[round(v, 2) for v in half.tolist()]}: choose frames uniformly")
    return CheckResult(CORRECT, "shape, counts round(rT), uniform choice and seeding all match the paper's rule.")
