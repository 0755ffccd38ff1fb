"""Worked answers to the notebooks' exercises (docs/design.md, section 7.3), one function per exercise.

Each has the name and signature of its notebook's stub (the cell that starts ``# EXERCISE: <name>``)
and is written as a student would write it, from the equation, without calling the library function
its checker compares against. ``tests/test_solutions_run.py`` runs every notebook with these filled
in and expects each check to say "correct". Try the exercise before reading on.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F


def encode_scalar(x: float) -> int:
    """Notebook 01: the bin j with e_j <= x < e_{j+1} of the 257 edges e_j = -1 + 2j/256; 255 for x = 1.

    ``int((x + 1) * 128)`` is exact on the checker's probes; one float step below an edge it may round
    up into the next bin, which is why the library compares x with the stored edges instead."""
    return min(int((x + 1) * 128), 255)


def temporal_stage(batch: int, T: int, ratio, generator: torch.Generator | None = None) -> torch.Tensor:
    """Notebook 02: round(rT) frames per sample, chosen uniformly; bool (batch, T)."""
    r = ratio if isinstance(ratio, torch.Tensor) else torch.full((batch,), float(ratio))
    k = torch.floor(r * T + 0.5).long()                      # round half up
    scores = torch.rand(batch, T, generator=generator)
    ranks = scores.argsort(dim=1).argsort(dim=1)             # rank of each frame's random score
    return ranks < k[:, None]


def bridge_scores(q: torch.Tensor, k_self: torch.Tensor, k_aq: torch.Tensor, k_task: torch.Tensor,
                  g: torch.Tensor) -> torch.Tensor:
    """Notebook 03: alpha = softmax([Q K_self^T, Q K_AQ^T, tanh(g) Q K_task^T] / sqrt(d_h)), one softmax
    over all keys; q (..., M, d_h), keys (..., N, d_h), returns (..., M, M + N_aq + N_task)."""
    logits = torch.cat([q @ k_self.transpose(-1, -2), q @ k_aq.transpose(-1, -2),
                        torch.tanh(g) * (q @ k_task.transpose(-1, -2))], dim=-1)
    return (logits / math.sqrt(q.shape[-1])).softmax(dim=-1)


def remask_count(filled: int, i: int, I: int) -> int:  # noqa: E741 (the paper's name)
    """Notebook 04: m_i = ceil(gamma(i/I) |Omega_i|), gamma(u) = cos(pi u / 2), gamma(1) = 0 exactly."""
    if i == I:
        return 0
    return math.ceil(math.cos(math.pi * i / I / 2) * filled)


def remask_step(logits: torch.Tensor, tokens: torch.Tensor, mask: torch.Tensor, m: int,
                mask_id: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Notebook 04: one greedy ReMask iteration on (B, T, D) grids. Fill every masked position with
    its arg-max; among them, re-mask the m with the lowest probability, per sample."""
    confidence, choice = logits.softmax(dim=-1).max(dim=-1)
    tokens = torch.where(mask, choice, tokens)
    ranked = torch.where(mask, confidence, torch.inf).flatten(1)       # kept tokens are never chosen
    lowest = ranked.argsort(dim=1)[:, :m]
    new_mask = torch.zeros_like(ranked, dtype=torch.bool).scatter(1, lowest, True).view_as(mask)
    return torch.where(new_mask, mask_id, tokens), new_mask


def stage_done(cube: np.ndarray, goal: np.ndarray, place: str, suction_on: bool) -> bool:
    """Notebook 05: is a stage's cube (centre ``cube``) where it belongs (``goal``: the centre it
    should have), released? Bin: inside the walls with room to spare, below one cube height above
    the floor; plate: within the disc, at its height; on a cube: centre over that cube's top."""
    from tsmask_lite.envs.props import BIN_HALF, BIN_WALL, CUBE_HALF, PLATE_RADIUS  # lazily: MuJoCo only here

    if suction_on:
        return False
    dx, dy, dz = np.abs(cube - goal)
    if place == "bin":
        inner = BIN_HALF - BIN_WALL - CUBE_HALF / 2
        return bool(dx < inner and dy < inner and cube[2] < goal[2] + 2 * CUBE_HALF)
    if place == "plate":
        return bool(math.hypot(dx, dy) < PLATE_RADIUS and dz < 0.01)
    return bool(dx < CUBE_HALF and dy < CUBE_HALF and dz < 0.01)


def masked_cross_entropy(logits: torch.Tensor, targets: torch.Tensor, frames: torch.Tensor,
                         cells: torch.Tensor) -> torch.Tensor:
    """Notebook 06: the mean cross-entropy over the 2D mask's union, whole ``frames`` (B, T) or single
    ``cells`` (B, T, D), over the whole batch; logits (B, T, D, V), targets (B, T, D)."""
    mask = frames[:, :, None] | cells
    return F.cross_entropy(logits[mask], targets[mask])


def wilson(successes: int, n: int) -> tuple[float, float]:
    """Notebook 07: the 95% Wilson score interval of a success rate, clipped to [0, 1]."""
    z, p = 1.96, successes / n
    centre = (p + z ** 2 / (2 * n)) / (1 + z ** 2 / n)
    half = z / (1 + z ** 2 / n) * math.sqrt(p * (1 - p) / n + z ** 2 / (4 * n ** 2))
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar(a: list[bool], b: list[bool]) -> tuple[int, int, float]:
    """Notebook 07: two policies' outcomes on the same layouts; (layouts only a solved, only b solved,
    exact two-sided McNemar p-value: a Binomial(a_only + b_only, 1/2) test, both tails)."""
    a_only = sum(x and not y for x, y in zip(a, b))
    b_only = sum(y and not x for x, y in zip(a, b))
    n, k = a_only + b_only, min(a_only, b_only)
    tail = sum(math.comb(n, j) for j in range(k + 1)) / 2 ** n
    return a_only, b_only, min(1.0, 2 * tail)


def first_success(rewards: list) -> int | None:
    """Notebook 08: the step (counted from 1) that completes 10 consecutive rewards of at least 0.9."""
    streak = 0
    for step, reward in enumerate(rewards, start=1):
        streak = streak + 1 if reward is not None and reward >= 0.9 else 0
        if streak == 10:
            return step
    return None


def product_ms(flops: float, weight_bytes: float, rows: float, host) -> float:
    """Notebook 09: one matrix product's time, the slower of its arithmetic and its weight reads, in ms."""
    return 1000 * max(flops / host.rate(rows), weight_bytes / host.bandwidth)
