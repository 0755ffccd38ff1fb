r"""ReMask decoding (paper, Sec. "Training and Inference", Fig. "Inference procedure").

Inference starts from a fully masked T x D grid. At iteration i = 1..I the model predicts every
masked position; tokens are sampled from the softmax (or taken greedily) and the confidence of a
token is the probability of the chosen id. :math:`\Omega_i` is the set filled at iteration i; the

.. math::  m_i = \left\lceil \gamma\!\left(\tfrac{i}{I}\right) |\Omega_i| \right\rceil,
           \qquad \gamma(u) = \cos\left(\tfrac{\pi u}{2}\right)

lowest-confidence tokens of :math:`\Omega_i` are masked again; tokens kept at an earlier iteration
are never masked again. :math:`\gamma(1) = 0`, so the grid is fully determined after iteration I.

``rule="maskgit"`` uses MaskGIT's rule instead for comparison: after iteration i,
:math:`\lfloor \gamma(i/I) N \rfloor` tokens stay masked, counted from the initial number N and
clipped so that each iteration fixes at least one new token.

An iteration whose count keeps nothing (:math:`m_i = |\Omega_i|`; with the paper's rule the first
iteration on a 32-token grid at I = 8, since :math:`\lceil 0.98 \cdot 32 \rceil = 32`) leaves the grid
as it was, so the next iteration's logits are the same: they are reused, not recomputed (``predict``
must be a deterministic function of the grid, as an eval-mode model is). Tokens are still drawn
afresh from them, so the result and the random stream are those of calling ``predict`` every time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from tsmask_lite.masking import lowest_k

REMASK_RULES = ("remask", "maskgit")


def remask_gamma(u: float) -> float:
    r"""The re-masking schedule :math:`\gamma(u) = \cos(\pi u / 2)` on [0, 1], exactly 0 at u = 1."""
    if not 0 <= u <= 1:
        raise ValueError(f"u must lie in [0, 1], got {u}")
    return 0.0 if u == 1 else math.cos(math.pi * u / 2)


def remask_counts(num_tokens: int, num_iters: int, rule: str = "remask") -> list[int]:
    """Tokens still masked after each of the ``num_iters`` iterations, starting from ``num_tokens``."""
    if num_tokens < 1 or num_iters < 1:
        raise ValueError(f"num_tokens and num_iters must be positive, got {num_tokens} and {num_iters}")
    if rule not in REMASK_RULES:
        raise ValueError(f"unknown re-masking rule {rule!r}; expected one of {REMASK_RULES}")
    counts, masked = [], num_tokens
    for i in range(1, num_iters + 1):
        gamma = remask_gamma(i / num_iters)
        if rule == "remask":
            masked = math.ceil(gamma * masked)          # m_i = ceil(gamma(i/I) |Omega_i|), |Omega_i| = masked
        elif i < num_iters:
            masked = max(1, min(masked - 1, math.floor(gamma * num_tokens)))
        else:
            masked = 0
        counts.append(masked)
    return counts


def _new_grid(num_tokens: int, counts: list[int]) -> list[bool]:
    """Per iteration, whether its input grid differs from the previous iteration's: always for the
    first, afterwards only if the previous iteration kept a token (kept tokens are never re-masked)."""
    before = [num_tokens, *counts]
    return [True] + [after < masked for masked, after in zip(before[:-2], before[1:-1])]


def remask_passes(num_tokens: int, num_iters: int, rule: str = "remask") -> int:
    """How many times ``remask_decode`` calls ``predict``: once per iteration whose grid is new (an
    iteration that keeps nothing leaves the grid and its logits as they were)."""
    return sum(_new_grid(num_tokens, remask_counts(num_tokens, num_iters, rule)))


@dataclass
class DecodeStep:
    """One ReMask iteration: what was filled, what is masked again, tokens and confidences after it."""

    filled: torch.Tensor        # (B, T, D) bool: Omega_i, the positions predicted at this iteration
    mask: torch.Tensor          # (B, T, D) bool: masked after this iteration (the re-masked part of Omega_i)
    tokens: torch.Tensor        # (B, T, D) int64: the grid after this iteration ([MASK] where masked)
    confidence: torch.Tensor    # (B, T, D) float: probability of the chosen token where filled, else 0
    argmax: torch.Tensor        # (B, T, D) int64: the model's most likely token at every position this iteration


def draw_uniform(shape: tuple[int, ...], generator: torch.Generator | None) -> torch.Tensor:
    """The uniform numbers one sampled iteration draws for logits of ``shape``, in the order it draws them."""
    return torch.rand(shape, generator=generator)


def gumbel_noise(uniform: torch.Tensor) -> torch.Tensor:
    """log(-log u) of uniform numbers u: argmax(logits - gumbel_noise(u)) samples softmax(logits)."""
    return uniform.clamp(1e-12, 1 - 1e-12).log().neg().log()


def _choose(logits: torch.Tensor, temperature: float, greedy: bool, generator: torch.Generator | None,
            gumbel: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample (Gumbel-max) or take the arg-max of softmax(logits / temperature); return ids and probs.
    ``gumbel`` replaces this iteration's ``gumbel_noise(draw_uniform(...))`` (computed before, e.g.
    outside an exported graph)."""
    scaled = logits.float() if temperature == 1 else logits.float() / temperature
    if greedy:
        choice = scaled.argmax(dim=-1)
    else:
        noise = gumbel_noise(draw_uniform(scaled.shape, generator).to(scaled.device)) if gumbel is None else gumbel
        choice = (scaled - noise.to(scaled.device)).argmax(dim=-1)
    confidence = scaled.softmax(dim=-1).gather(-1, choice.unsqueeze(-1)).squeeze(-1)
    return choice, confidence


def _checked(logits: torch.Tensor, mask: torch.Tensor, batch: int, T: int, D: int, mask_id: int) -> torch.Tensor:
    """``logits`` if they are (batch, T, D, V) with V <= mask_id and finite at masked positions."""
    if logits.dim() != 4 or logits.shape[:3] != (batch, T, D):
        raise ValueError(f"predict must return logits (batch, T, D, V) = ({batch}, {T}, {D}, V), "
                         f"got {tuple(logits.shape)}")
    if logits.shape[-1] > mask_id:
        raise ValueError(f"predict returned {logits.shape[-1]} logits per token, but ids >= mask_id {mask_id} "
                         f"are reserved for [MASK]")
    # one reduction in the usual case; the position-wise check only when something is not finite (an
    # exported graph cannot branch on data: it reports finiteness as an output instead, onnx_decoding.py)
    if not torch.jit.is_tracing() and not torch.isfinite(logits.sum()) and (mask & ~torch.isfinite(logits).all(dim=-1)).any():
        raise ValueError("predict returned NaN or inf logits at masked positions")
    return logits


def remask_decode(predict: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], batch: int, T: int, D: int,
                  num_iters: int, mask_id: int = 256, temperature: float = 1.0, greedy: bool = False,
                  rule: str = "remask", generator: torch.Generator | None = None, return_history: bool = False,
                  device: torch.device | str = "cpu", gumbel: torch.Tensor | None = None):
    """Decode a (batch, T, D) token grid in ``num_iters`` parallel passes of ``predict(tokens, mask)``.

    ``predict`` gets the current grid (``mask_id`` at masked positions) and the bool mask and returns
    logits (batch, T, D, V); it is not called again for a grid that an iteration left unchanged.
    Returns the int64 tokens; with ``return_history=True`` returns ``(tokens, history)``, one
    ``DecodeStep`` per iteration. ``gumbel`` (num_iters, batch, T, D, V), when sampling, holds the
    noise each iteration would draw from ``generator`` (``gumbel_noise(draw_uniform(...))``), made beforehand.
    """
    if temperature <= 0 or not math.isfinite(temperature):
        raise ValueError(f"temperature must be a positive number, got {temperature}")
    counts = remask_counts(T * D, num_iters, rule)
    tokens = torch.full((batch, T, D), mask_id, dtype=torch.long, device=device)
    mask = torch.ones(batch, T, D, dtype=torch.bool, device=device)
    history = []
    for i, (still_masked, new_grid) in enumerate(zip(counts, _new_grid(T * D, counts))):
        if new_grid:                  # an iteration that kept nothing left the grid, so its logits, as they were
            logits = _checked(predict(tokens, mask), mask, batch, T, D, mask_id)
        choice, confidence = _choose(logits, temperature, greedy, generator, None if gumbel is None else gumbel[i])
        filled = mask
        tokens = torch.where(filled, choice, tokens)
        # re-mask the `still_masked` lowest-confidence tokens of Omega_i; kept tokens never come back
        ranked = torch.where(filled, confidence, torch.full_like(confidence, float("inf"))).flatten(1)
        mask = lowest_k(ranked, still_masked).view(batch, T, D) & filled
        tokens = torch.where(mask, torch.full_like(tokens, mask_id), tokens)
        if return_history:
            confidence = torch.where(filled, confidence, torch.zeros_like(confidence))
            history.append(DecodeStep(filled.clone(), mask.clone(), tokens.clone(), confidence, logits.argmax(dim=-1)))
    return (tokens, history) if return_history else tokens
