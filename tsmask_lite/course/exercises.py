"""Check functions for the notebooks' exercises (docs/design.md, section 7.3).

A student fills a small function in a notebook and passes it to a ``check_*`` helper, which says
"correct", shows what is wrong, or says "not attempted yet" while the stub still raises
``NotImplementedError``, so the notebook runs top to bottom either way. Each checker compares the
student's function with the library's own implementation (``UniformActionTokenizer.encode``,
``masking.temporal_stage``, ``BridgeAttention``, ``decoding.remask_decode``, ``PickPlaceTask.stage_done``,
``losses.masked_token_loss``, ``pipeline.evaluate.wilson_interval`` and ``paired_comparison``,
``envs.dmc.SuccessTracker``, ``utils.cost_model.PassProfile``) on probes that no rounding decides;
worked answers, written as a student would, are in ``course/solutions.py``.
Modules that need MuJoCo or the pipeline are imported inside the checkers that use them, so that
importing this module stays light.
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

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


def _away_from_edges(points: np.ndarray, tok: UniformActionTokenizer) -> np.ndarray:
    """``points`` without those within 1e-9 of a bin edge (where float rounding, not the bin rule, decides)."""
    return points[np.abs(points[:, None] - tok.bin_edges[None, :]).min(axis=1) > 1e-9]


def check_encode_scalar(encode_scalar: Callable[[float], int]) -> CheckResult:
    """Check a student's scalar encoder against the paper's rule (V = 256, 257 edges, left-closed
    bins, the last bin closed at +1) on edges, centres, both ends, points 1e-9 either side of an
    edge and random points. No probe lies within a few float steps of an edge (other than the edges
    themselves, which are exact): there, ``(x + 1) * 128`` rounds and may land in the next bin, a
    rounding question and not the bin rule this exercise is about."""
    tok = UniformActionTokenizer(256)
    rng = np.random.default_rng(0)
    probes = np.concatenate([
        [-1.0, 1.0, 0.0, 1.0 - 1e-9, -1.0 + 1e-9],
        tok.bin_edges[1:-1:17], tok.bin_centers[::13].astype(np.float64),
        tok.bin_edges[1:-1:29] - 1e-9, tok.bin_edges[1:-1:31] + 1e-9, _away_from_edges(rng.uniform(-1, 1, 200), tok),
    ])
    expected = tok.encode(probes)
    for x, want in zip(probes.tolist(), expected.tolist()):
        got, failed = _attempt(encode_scalar, (x,), f"encode_scalar({x!r})")
        if failed:
            return failed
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
    frames, failed = _attempt(temporal_stage, (batch, T, ratio, torch.Generator().manual_seed(0)), "temporal_stage")
    if failed:
        return failed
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
    again, failed = _attempt(temporal_stage, (batch, T, ratio, torch.Generator().manual_seed(0)), "temporal_stage")
    if failed:
        return failed
    if not isinstance(again, torch.Tensor) or not torch.equal(frames, again):
        return CheckResult(WRONG, "the same seeded generator gave different frames: draw all randomness "
                                  "from the generator argument")
    half, failed = _attempt(temporal_stage, (2000, T, 0.5, torch.Generator().manual_seed(1)),
                            "temporal_stage(2000, 8, 0.5, generator)")
    if failed:
        return failed
    if not isinstance(half, torch.Tensor):
        return CheckResult(WRONG, f"with a float ratio (r = 0.5) return a bool tensor too, got {type(half).__name__}")
    half = half.float().mean(dim=0)
    if (half - 0.5).abs().max() > 0.06:
        return CheckResult(WRONG, f"at r = 0.5 each frame should be chosen about half the time; per-frame "
                                  f"rates were {[round(v, 2) for v in half.tolist()]}: choose frames uniformly")
    return CheckResult(CORRECT, "shape, counts round(rT), uniform choice and seeding all match the paper's rule.")


def _not_attempted(fn: Callable) -> CheckResult:
    return CheckResult(NOT_ATTEMPTED, f"{getattr(fn, '__name__', 'your function')} still raises "
                                      f"NotImplementedError: fill it in.")


def _raised(call: str, exc: Exception) -> CheckResult:
    return CheckResult(WRONG, f"{call} raised {type(exc).__name__}: {exc}")


def _attempt(fn: Callable, args: tuple, call: str) -> tuple[Any, CheckResult | None]:
    """``(fn(*args), None)``, or ``(None, the result to return)`` when the student's ``fn`` raises:
    "not attempted yet" for the untouched stub's NotImplementedError, else the error it raised."""
    try:
        return fn(*args), None
    except NotImplementedError:
        return None, _not_attempted(fn)
    except Exception as exc:  # the student's code failed: show how
        return None, _raised(call, exc)


def _bridge_probes() -> list[dict]:
    """Inputs and the library's alpha for ``check_bridge_scores``: a real ``BridgeAttention`` layer
    (random weights, its gate set to g) computes Q and the three key blocks and its own alpha."""
    from tsmask_lite.bridge import BridgeAttention

    probes = []
    # (batch, heads, self tokens M, AQ keys, task keys, head dim, g); g = 0 first: the initial layer
    for k, (b, h, m, n_aq, n_task, hd, g) in enumerate([(1, 1, 3, 2, 4, 8, 0.0), (2, 2, 5, 3, 6, 16, 0.8),
                                                        (1, 4, 6, 2, 5, 8, -1.5), (2, 1, 4, 1, 3, 4, 3.0)]):
        with torch.random.fork_rng(devices=[]):        # seeded weights; the notebook's random stream is left alone
            torch.manual_seed(100 + k)
            attn = BridgeAttention(h * hd, h, cond_width=12).eval()
        gen = torch.Generator().manual_seed(k)
        x = torch.randn(b, m, h * hd, generator=gen)
        aq, task = torch.randn(b, n_aq, 12, generator=gen), 2 * torch.randn(b, n_task, 12, generator=gen)
        with torch.no_grad():
            attn.gate.fill_(g)
            _, alpha = attn(x, aq, task, return_attention=True)
            q = attn.rope(attn._heads(attn.q_proj(x)))
            keys = [attn._kv(proj, states)[0] for proj, states in
                    [(attn.kv_self, x), (attn.kv_aq, aq), (attn.kv_task, task)]]
        probes.append({"q": q, "k_self": keys[0], "k_aq": keys[1], "k_task": keys[2], "g": torch.tensor(g),
                       "alpha": alpha, "label": f"probe {k + 1} (g = {g}, batch {b}, {h} head(s), {m} self, "
                                                f"{n_aq} AQ and {n_task} task keys, d_h = {hd})"})
    return probes


def check_bridge_scores(bridge_scores: Callable[..., torch.Tensor]) -> CheckResult:
    """Check a student's ``bridge_scores(q, k_self, k_aq, k_task, g)``, the paper's Bridge Attention
    weights softmax([Q K_self^T, Q K_AQ^T, tanh(g) Q K_task^T] / sqrt(d_h)), against the alpha that
    ``BridgeAttention`` itself returns, on four probes (g = 0, 0.8, -1.5, 3; one to four heads)."""
    for p in _bridge_probes():
        args = [p[k].clone() for k in ("q", "k_self", "k_aq", "k_task", "g")]
        got, failed = _attempt(bridge_scores, args, f"bridge_scores on {p['label']}")
        if failed:
            return failed
        want = p["alpha"]
        if not isinstance(got, torch.Tensor) or got.shape != want.shape:
            return CheckResult(WRONG, f"{p['label']}: expected a tensor of shape {tuple(want.shape)} "
                                      f"(batch, heads, queries, self + AQ + task keys), got "
                                      f"{type(got).__name__} {tuple(getattr(got, 'shape', ()))}")
        got = got.detach().to(want.dtype)
        if torch.allclose(got, want, atol=1e-5, rtol=1e-4):
            continue
        n_self, n_aq = p["k_self"].shape[2], p["k_aq"].shape[2]
        error = (got - want).abs()
        where = np.unravel_index(int(error.argmax()), tuple(error.shape))
        key = int(where[-1])
        block = "self" if key < n_self else "AQ" if key < n_self + n_aq else "task"
        if torch.allclose(got[..., :n_self].sum(-1), torch.ones_like(want[..., 0]), atol=1e-4):
            hint = "the self block alone sums to 1: one joint softmax over [self, AQ, task], not one per stream"
        elif not torch.allclose(got.sum(-1), torch.ones_like(got.sum(-1)), atol=1e-4):
            hint = "each query's row must sum to 1: one softmax over all the keys, along the last axis"
        elif p["g"] == 0 and not torch.allclose(got[..., n_self + n_aq:], got[..., n_self + n_aq:n_self + n_aq + 1]
                                                .expand_as(got[..., n_self + n_aq:]), atol=1e-6):
            hint = "at g = 0, tanh(g) = 0: every task logit is exactly 0, so the task keys share equally"
        else:
            hint = "scale only the task logits by tanh(g), then divide every logit by sqrt(d_h)"
        return CheckResult(WRONG, f"{p['label']}: alpha differs from BridgeAttention's by up to "
                                  f"{error.max().item():.4f} (query {where[2]}, key {key}, in the {block} "
                                  f"block); {hint}")
    return CheckResult(CORRECT, "your alpha equals BridgeAttention's on all 4 probes (g = 0, 0.8, -1.5 and 3).")


def _remask_count_probes() -> list[tuple[int, int, int, int]]:
    """(|Omega_i|, i, I, m_i) along the decoding schedules ``remask_counts`` gives, keeping only
    well-posed cases: gamma(i/I) |Omega_i| at least 1e-6 from an integer (else a last-digit difference
    in the cosine flips the ceiling), except i = I, where gamma(1) = 0 exactly."""
    from tsmask_lite.decoding import remask_counts, remask_gamma

    probes = []
    for n in (1, 5, 12, 24, 32, 56, 100, 1000):
        for num_iters in (1, 2, 3, 4, 8, 10, 16):
            before = [n, *remask_counts(n, num_iters)]
            for i in range(1, num_iters + 1):
                product = remask_gamma(i / num_iters) * before[i - 1]
                if i == num_iters or abs(product - round(product)) > 1e-6:
                    probes.append((before[i - 1], i, num_iters, before[i]))
    return probes


def check_remask_count(remask_count: Callable[[int, int, int], int]) -> CheckResult:
    """Check a student's ``remask_count(filled, i, I)``, the paper's m_i = ceil(gamma(i/I) |Omega_i|)
    with gamma(u) = cos(pi u / 2), against the schedules of ``decoding.remask_counts``."""
    probes = _remask_count_probes()
    for filled, i, num_iters, want in probes:
        call = f"remask_count({filled}, {i}, {num_iters})"
        got, failed = _attempt(remask_count, (filled, i, num_iters), call)
        if failed:
            return failed
        if isinstance(got, (bool, np.bool_)) or not isinstance(got, (int, np.integer)):
            return CheckResult(WRONG, f"{call} returned {got!r}; return a Python int (a number of tokens)")
        if got != want:
            if i == num_iters:
                hint = ("gamma(1) = cos(pi / 2) is exactly 0, so nothing stays masked after the last iteration; "
                        "in floating point math.cos(math.pi / 2) is 6.1e-17, not 0")
            elif got == want - 1:
                hint = "round up (ceil), not down"
            else:
                hint = "m_i = ceil(gamma(i / I) * |Omega_i|), gamma(u) = cos(pi u / 2)"
            return CheckResult(WRONG, f"{call} returned {got}, expected {want}: {hint}")
    return CheckResult(CORRECT, f"all {len(probes)} probes match the paper's count rule.")


def _remask_step_probes() -> list[dict]:
    """One greedy ``remask_decode`` per (batch, T, D, I), every iteration recorded: its input grid and
    mask, the logits ``predict`` returned for that grid, m_i, and the grid and mask after it. ``predict``
    depends on the grid, so each iteration sees new logits, and is nearly flat at kept positions
    (decoding ignores those logits; ranking them would re-mask kept tokens first)."""
    from tsmask_lite.decoding import remask_counts, remask_decode

    probes = []
    for k, (b, T, D, num_iters, V) in enumerate([(1, 2, 3, 3, 6), (2, 4, 3, 4, 10), (3, 8, 4, 8, 16)]):
        gen = torch.Generator().manual_seed(10 + k)
        base, table = torch.randn(b, T, D, V, generator=gen), torch.randn(V + 1, V, generator=gen)

        def predict(tokens, mask, base=base, table=table):      # table row V: the [MASK] id
            logits = base + table[tokens].flatten(1, 2).mean(1)[:, None, None, :]
            # flat logits at kept positions: ranking those too would re-mask them first
            return torch.where(mask[..., None], logits, logits / 10)

        _, history = remask_decode(predict, b, T, D, num_iters, mask_id=V, greedy=True, return_history=True)
        tokens, mask = torch.full((b, T, D), V), torch.ones(b, T, D, dtype=torch.bool)
        for i, (step, m) in enumerate(zip(history, remask_counts(T * D, num_iters)), start=1):
            probes.append({"logits": predict(tokens, mask), "tokens": tokens, "mask": mask, "m": m, "mask_id": V,
                           "want_tokens": step.tokens, "want_mask": step.mask,
                           "label": f"batch {b}, T x D = {T} x {D}, iteration {i} of {num_iters}, "
                                    f"|Omega_i| = {int(mask[0].sum())}, m = {m}"})
            tokens, mask = step.tokens, step.mask
    return probes


def check_remask_step(remask_step: Callable[..., tuple[torch.Tensor, torch.Tensor]]) -> CheckResult:
    """Check a student's ``remask_step(logits, tokens, mask, m, mask_id)``, one greedy ReMask
    iteration (fill every masked position with its arg-max, confidence = its probability, re-mask the
    m least confident of them per sample), against every iteration of ``decoding.remask_decode``."""
    probes = _remask_step_probes()
    for p in probes:
        args = [p["logits"].clone(), p["tokens"].clone(), p["mask"].clone(), p["m"], p["mask_id"]]
        out, failed = _attempt(remask_step, args, f"remask_step ({p['label']})")
        if failed:
            return failed
        want_tokens, want_mask = p["want_tokens"], p["want_mask"]
        if not (isinstance(out, tuple) and len(out) == 2 and all(isinstance(t, torch.Tensor) for t in out)):
            return CheckResult(WRONG, f"{p['label']}: return a tuple (tokens, mask) of two tensors, got {type(out).__name__}")
        tokens, mask = out
        if tokens.shape != want_tokens.shape or mask.shape != want_mask.shape or mask.dtype != torch.bool:
            return CheckResult(WRONG, f"{p['label']}: expected tokens and a bool mask of shape "
                                      f"{tuple(want_mask.shape)}, got {tuple(tokens.shape)} and "
                                      f"{tuple(mask.shape)} {mask.dtype}")
        if (mask & ~p["mask"]).any():
            return CheckResult(WRONG, f"{p['label']}: a token kept at an earlier iteration was masked again; "
                                      f"only the positions filled now (Omega_i = the input mask) are ranked")
        counts = mask.flatten(1).sum(1)
        if (counts != p["m"]).any():
            s = int((counts != p["m"]).nonzero()[0])
            return CheckResult(WRONG, f"{p['label']}: sample {s} has {int(counts[s])} positions masked again, "
                                      f"expected m = {p['m']} in every sample")
        if not torch.equal(mask, want_mask):
            s = int((mask != want_mask).flatten(1).any(1).nonzero()[0])
            return CheckResult(WRONG, f"{p['label']}: sample {s} re-masks the wrong positions: re-mask, in each "
                                      f"sample, the m filled tokens with the lowest probability softmax(logits) "
                                      f"of their chosen id")
        if not torch.equal(tokens[~p["mask"]], p["tokens"][~p["mask"]]):
            return CheckResult(WRONG, f"{p['label']}: a token kept at an earlier iteration changed; fill only the "
                                      f"masked positions")
        if not torch.equal(tokens, want_tokens):
            where = tuple(int(v) for v in (tokens != want_tokens).nonzero()[0])
            return CheckResult(WRONG, f"{p['label']}: token at (sample, t, d) = {where} is {int(tokens[where])}, "
                                      f"expected {int(want_tokens[where])}: fill with the arg-max, keep earlier "
                                      f"tokens, write mask_id at the re-masked positions")
    return CheckResult(CORRECT, f"all {len(probes)} iterations match remask_decode (greedy), kept tokens untouched.")


@functools.lru_cache(maxsize=1)
def _stage_probes() -> tuple[dict, ...]:
    """Cube placements around each kind of goal (bin, plate, on a cube) in a real LIBERO-mini scene,
    with suction on or off, and the task's own ``stage_done`` verdict. Every probe lies well inside or
    well outside each tolerance (at least 2 mm from every threshold), so no rounding decides it."""
    from dm_control import mjcf

    from tsmask_lite.envs.props import BIN_HALF, BIN_WALL, CUBE_HALF, PLATE_RADIUS
    from tsmask_lite.envs.tasks import TASKS, PickPlaceTask, Stage

    task = PickPlaceTask(TASKS["long/red_in_bin_then_blue_on_plate"])
    physics = mjcf.Physics.from_mjcf_model(task.root_entity.mjcf_model)   # no cameras: nothing is rendered
    task.initialize_episode(physics, np.random.RandomState(0))
    inner = BIN_HALF - BIN_WALL - CUBE_HALF / 2
    offsets = {
        "bin": [((0, 0, 0), "resting on the bin floor"), ((0.6 * inner, -0.6 * inner, 0.01), "off-centre, inside"),
                ((inner + 0.003, 0, 0), "against the inner wall, past the tolerance"),
                ((0, -(inner + BIN_HALF) / 2, 0.02), "on the bin's wall"),
                ((0, 0, 3 * CUBE_HALF), "6 cm above its resting place in the bin"), ((0.1, 0.05, 0), "beside the bin")],
        "plate": [((0, 0, 0), "centred on the plate"), ((0.6 * PLATE_RADIUS, 0.5 * PLATE_RADIUS, 0.004), "inside the disc"),
                  ((0.8 * PLATE_RADIUS, 0.8 * PLATE_RADIUS, 0), "inside the square, outside the disc"),
                  ((0, 0, 0.02), "2 cm above the plate"), ((0, PLATE_RADIUS + 0.01, 0), "beside the plate")],
        "red": [((0, 0, 0), "squarely on the red cube"), ((0.6 * CUBE_HALF, -0.6 * CUBE_HALF, 0.004), "a little off"),
                ((1.3 * CUBE_HALF, 0, 0), "overhanging too far"), ((0, 0, 0.02), "2 cm above the red cube"),
                ((0, 0, -2 * CUBE_HALF), "level with the red cube, not on it")],
    }
    probes = []
    for pick, place in [("red", "bin"), ("blue", "plate"), ("green", "red")]:
        stage = Stage(pick, place)
        for suction in (False, True):
            for offset, where in offsets[place]:
                if suction and offset != (0, 0, 0):
                    continue                       # suction on: one placement says enough
                goal = task.place_position(physics, place)
                task.named[pick].set_pose(physics, position=goal + np.array(offset))
                physics.bind(task.robot.actuators[3]).ctrl = 1.0 if suction else 0.0
                physics.forward()
                probes.append({"cube": task.cube_position(physics, pick), "goal": task.place_position(physics, place),
                               "place": place, "suction_on": suction, "want": bool(task.stage_done(physics, stage)),
                               "label": f"{pick} cube {where}, place {place!r}, suction {'on' if suction else 'off'}"})
    return tuple(probes)            # built once (a MuJoCo scene); the checker passes copies of the arrays


def check_stage_done(stage_done: Callable[..., bool]) -> CheckResult:
    """Check a student's ``stage_done(cube, goal, place, suction_on)``, the success predicate of one
    pick-and-place stage, against ``PickPlaceTask.stage_done`` on cubes placed in a real scene."""
    probes = _stage_probes()
    for p in probes:
        args = (p["cube"].copy(), p["goal"].copy(), p["place"], p["suction_on"])
        got, failed = _attempt(stage_done, args, f"stage_done ({p['label']})")
        if failed:
            return failed
        if not isinstance(got, (bool, np.bool_)):
            return CheckResult(WRONG, f"{p['label']}: returned {got!r}; return True or False")
        if bool(got) != p["want"]:
            offset = np.round((p["cube"] - p["goal"]) * 1000, 1).tolist()
            return CheckResult(WRONG, f"{p['label']} (cube - goal = {offset} mm): returned {bool(got)}, the task "
                                      f"says {p['want']}")
    return CheckResult(CORRECT, f"all {len(probes)} placements agree with the task's own predicate.")


def _loss_probes() -> list[dict]:
    """Logits, targets and the two stages of 2D masks (the frames chosen by the temporal stage, the
    cells chosen by the spatial stage, overlapping as they do before the union), with
    ``masked_token_loss`` on their union as the expected value."""
    from tsmask_lite.losses import masked_token_loss
    from tsmask_lite.masking import spatial_stage, temporal_stage

    probes = []
    for k, (b, T, D, V, ratio) in enumerate([(4, 8, 4, 256, [0.9, 0.5, 0.3, 0.7]), (3, 4, 4, 12, [0.5, 0.25, 0.75]),
                                             (2, 3, 2, 5, [1.0, 0.4])]):
        gen = torch.Generator().manual_seed(20 + k)
        logits = 3 * torch.randn(b, T, D, V, generator=gen)
        targets = torch.randint(0, V, (b, T, D), generator=gen)
        r = torch.tensor(ratio, dtype=torch.float64)
        frames, cells = temporal_stage(b, T, r, gen), spatial_stage(b, T, D, r, gen)
        union = frames[:, :, None] | cells
        probes.append({"logits": logits, "targets": targets, "frames": frames, "cells": cells,
                       "want": masked_token_loss(logits, targets, union).item(), "union": union,
                       "label": f"batch {b}, T x D = {T} x {D}, V = {V}, masked per sample "
                                f"{union.flatten(1).sum(1).tolist()}"})
    # a sample with nothing masked must not change the mean
    p = probes[1]
    frames, cells = p["frames"].clone(), p["cells"].clone()
    frames[2], cells[2] = False, False
    union = frames[:, :, None] | cells
    probes.append({**p, "frames": frames, "cells": cells, "union": union,
                   "want": masked_token_loss(p["logits"], p["targets"], union).item(),
                   "label": p["label"].split(", masked")[0] + f", masked per sample {union.flatten(1).sum(1).tolist()}"})
    return probes


def check_masked_cross_entropy(masked_cross_entropy: Callable[..., torch.Tensor]) -> CheckResult:
    """Check a student's ``masked_cross_entropy(logits, targets, frames, cells)``: the cross-entropy
    averaged over the 2D mask's union (whole ``frames`` (B, T) or single ``cells`` (B, T, D)) of the
    batch, against ``losses.masked_token_loss`` on that union."""
    import torch.nn.functional as F

    probes = _loss_probes()
    for p in probes:
        args = [p[k].clone() for k in ("logits", "targets", "frames", "cells")]
        got, failed = _attempt(masked_cross_entropy, args, f"masked_cross_entropy ({p['label']})")
        if failed:
            return failed
        if isinstance(got, torch.Tensor) and got.numel() == 1:
            got = got.item()
        if isinstance(got, bool) or not isinstance(got, (float, int, np.floating)):
            return CheckResult(WRONG, f"{p['label']}: return the loss as a scalar tensor or a float, "
                                      f"got {type(got).__name__}")
        if math.isclose(got, p["want"], rel_tol=1e-5, abs_tol=1e-6):
            continue
        ce = F.cross_entropy(p["logits"].flatten(0, 2), p["targets"].flatten(), reduction="none").view(p["targets"].shape)
        union = p["union"]
        per_sample = [ce[s][union[s]].mean().item() for s in range(len(ce)) if union[s].any()]
        guesses = {
            "the sum over the masked positions; divide by their number |M| (the paper writes the sum; the course "
            "averages, which only rescales it)": ce[union].sum().item(),
            "the mean over every position: only the masked ones count": ce.mean().item(),
            "the mean over the spatial cells only: the union also holds every cell of the chosen frames":
                ce[p["cells"]].mean().item(),
            "a mean per sample, then over samples: average over all masked positions of the batch, so every "
            "masked token weighs the same": float(np.mean(per_sample)),
        }
        hint = next((h for h, v in guesses.items() if math.isclose(got, v, rel_tol=1e-5)), None)
        message = f"{p['label']}: returned {got:.5f}, expected {p['want']:.5f}"
        return CheckResult(WRONG, message + (f"; that looks like {hint}" if hint else
                                             ": average the cross-entropy over the union frames[:, :, None] | cells"))
    return CheckResult(CORRECT, f"all {len(probes)} batches give masked_token_loss's value.")


WILSON_PROBES = ((561, 600), (130, 150), (5, 10), (0, 10), (10, 10), (1, 1), (0, 1), (49, 50), (3, 7), (280, 300))


def check_wilson(wilson: Callable[[int, int], tuple[float, float]]) -> CheckResult:
    """Check a student's ``wilson(successes, n)``, the 95% Wilson score interval (z = 1.96), against
    ``pipeline.evaluate.wilson_interval`` on rates from 0% to 100% and 1 to 600 episodes."""
    from tsmask_lite.pipeline.evaluate import wilson_interval

    for successes, n in WILSON_PROBES:
        call = f"wilson({successes}, {n})"
        got, failed = _attempt(wilson, (successes, n), call)
        if failed:
            return failed
        want = wilson_interval(successes, n)
        try:
            low, high = (float(v) for v in got)
        except (TypeError, ValueError):
            return CheckResult(WRONG, f"{call} returned {got!r}; return a pair (low, high) of floats")
        if not (math.isclose(low, want[0], abs_tol=1e-9) and math.isclose(high, want[1], abs_tol=1e-9)):
            p, z = successes / n, 1.96
            wald = z * math.sqrt(p * (1 - p) / n)
            hint = (": that is the normal (Wald) interval p +- z sqrt(p(1-p)/n), which collapses at 0% and 100%"
                    if math.isclose(low, max(0.0, p - wald), abs_tol=1e-9) and math.isclose(high, min(1.0, p + wald), abs_tol=1e-9)
                    else "; clip to [0, 1]" if (low < 0 or high > 1) else "")
            return CheckResult(WRONG, f"{call} returned ({low:.6f}, {high:.6f}), expected "
                                      f"({want[0]:.6f}, {want[1]:.6f}){hint}")
    return CheckResult(CORRECT, f"all {len(WILSON_PROBES)} intervals match wilson_interval.")


def _paired_probes() -> list[tuple[list[bool], list[bool], str]]:
    """Pairs of episode outcomes on the same layouts: long random runs, identical runs, one flip."""
    rng = np.random.default_rng(0)
    probes = []
    for n, rate_a, rate_b in [(600, 0.935, 0.89), (600, 0.9, 0.9), (150, 0.87, 0.75), (40, 0.5, 0.6)]:
        a = rng.random(n) < rate_a
        b = np.where(rng.random(n) < 0.8, a, rng.random(n) < rate_b)       # mostly the same layouts solved
        probes.append((a.tolist(), b.tolist(), f"{n} layouts, {int(a.sum())} and {int(b.sum())} solved"))
    same = (rng.random(50) < 0.7).tolist()
    probes.append((same, list(same), "50 layouts, identical outcomes (no discordant layout)"))
    probes.append(([True] * 9 + [False], [True] * 10, "10 layouts, one flip"))
    probes.append(([True, False] * 6, [False, True] * 6, "12 layouts, 6 flips each way"))
    return probes


def check_mcnemar(mcnemar: Callable[[list, list], tuple[int, int, float]]) -> CheckResult:
    """Check a student's ``mcnemar(a, b)`` on two policies' outcomes on the same layouts (lists of
    bools): (layouts only a solved, only b solved, exact two-sided McNemar p-value), against
    ``pipeline.evaluate.paired_comparison`` of the same results."""
    from tsmask_lite.pipeline.evaluate import paired_comparison

    probes = _paired_probes()
    for a, b, label in probes:
        summaries = [{"seed": 0, "episodes_per_task": len(a),
                      "failed_seeds": {"task": [i for i, ok in enumerate(run) if not ok]}} for run in (a, b)]
        want = paired_comparison(*summaries)
        got, failed = _attempt(mcnemar, (list(a), list(b)), f"mcnemar ({label})")
        if failed:
            return failed
        try:
            a_only, b_only, p_value = got
            p_value = float(p_value)
        except (TypeError, ValueError):
            return CheckResult(WRONG, f"{label}: mcnemar returned {got!r}; return (a_only, b_only, p_value)")
        if (a_only, b_only) != (want["a_only"], want["b_only"]):
            return CheckResult(WRONG, f"{label}: counted a_only = {a_only}, b_only = {b_only}; expected "
                                      f"{want['a_only']} and {want['b_only']} (layouts solved by one run only)")
        if not math.isclose(p_value, want["p_value"], rel_tol=1e-9, abs_tol=1e-12):
            if math.isclose(2 * p_value, want["p_value"], rel_tol=1e-9) or (want["p_value"] == 1 and p_value < 1):
                hint = ": two-sided, so double the smaller tail (and cap at 1)"
            elif p_value > 1:
                hint = ": a p-value is at most 1 (cap 2 * tail at 1)"
            else:
                hint = ": under no difference each discordant layout is a fair coin: Binomial(a_only + b_only, 1/2)"
            return CheckResult(WRONG, f"{label}: p = {p_value:.6g}, expected {want['p_value']:.6g}{hint}")
    return CheckResult(CORRECT, f"all {len(probes)} paired comparisons match paired_comparison.")


def _reward_probes() -> list[tuple[list[float | None], str]]:
    """Reward sequences of dm_control episodes: a streak from the first step, exactly the threshold,
    a dip that restarts the count, a first step without reward (dm_env's None), one never long enough."""
    rng = np.random.default_rng(0)
    climb = np.clip(np.linspace(0.0, 1.2, 60) + rng.normal(0, 0.03, 60), 0, 1).round(3).tolist()
    return [([0.95] * 12, "a streak from the first step"),
            ([0.9] * 10, "exactly 0.9 for 10 steps"),
            ([0.95] * 9 + [0.5] + [0.92] * 10, "9 steps, a dip, then 10"),
            ([None] + [1.0] * 10, "the reset's reward None, then 10 at 1.0"),
            ([0.95] * 9 + [0.2] * 5, "9 steps only"),
            ([0.1, 0.3, 0.89, 0.899] * 5, "never at 0.9"),
            (climb, "a noisy climb to 1.0")]


def check_first_success(first_success: Callable[[list], int | None]) -> CheckResult:
    """Check a student's ``first_success(rewards)``: the number of steps after which a ``dmc`` episode
    has succeeded (reward at least 0.9 for 10 consecutive steps), or None, against
    ``envs.dmc.SuccessTracker`` folding in the same rewards."""
    from tsmask_lite.envs.dmc import SUCCESS_REWARD, SUCCESS_STEPS, SuccessTracker

    probes = _reward_probes()
    for rewards, label in probes:
        tracker = SuccessTracker()
        want = next((k + 1 for k, r in enumerate(rewards) if tracker.update(r)), None)
        got, failed = _attempt(first_success, (list(rewards),), f"first_success ({label})")
        if failed:
            return failed
        if got != want:
            hint = ""
            if want is not None and got == want - 1:
                hint = ": count steps from 1 (the step that completes the streak)"
            elif label.startswith("exactly"):
                hint = f": a reward equal to {SUCCESS_REWARD} counts (at least, not more than)"
            elif "dip" in label:
                hint = f": a step below {SUCCESS_REWARD} restarts the count; {SUCCESS_STEPS} must be consecutive"
            return CheckResult(WRONG, f"{label}: returned {got!r}, expected {want!r}{hint}")
    return CheckResult(CORRECT, f"all {len(probes)} reward sequences agree with SuccessTracker.")


def _product_probes():
    from tsmask_lite.utils.cost_model import HostConstants

    host = HostConstants(flop_rate=((1, 2e10), (32, 7e10), (1024, 9e10)), conv_rate=1e10, bandwidth=2.5e10,
                         element_s=1e-9, op_overhead_s=6e-6, module_overhead_s=7e-6, threads=1)
    width = 896                                       # one 896 x 4 * 896 FFN product, the paper backbone's shape
    weights = 4.0 * width * 4 * width
    return host, [(2.0 * rows * width * 4 * width, weights, rows, label)
                  for rows, label in ((1, "one token (bandwidth-bound)"), (32, "32 tokens"),
                                      (10, "10 rows, between the measured points"), (320, "320 rows"),
                                      (4096, "4096 rows, past the last measured point"))]


def check_product_ms(product_ms: Callable[..., float]) -> CheckResult:
    """Check a student's ``product_ms(flops, weight_bytes, rows, host)``: the cost model's time of one
    matrix product in ms, max(F / P(rows), W / B), against ``PassProfile.predict_s`` with the
    overheads taken out, on products from one row to 4096 at the paper backbone's width."""
    from tsmask_lite.utils.cost_model import PassProfile

    host, probes = _product_probes()
    for flops, weights, rows, label in probes:
        product = PassProfile(flops, weights, 1, 0, [("product", flops, weights, rows, 0.0)])
        want = 1e3 * (product.predict_s(host) - product.overhead_s(host))
        got, failed = _attempt(product_ms, (flops, weights, rows, host), f"product_ms ({label})")
        if failed:
            return failed
        if not isinstance(got, numbers.Real):
            return CheckResult(WRONG, f"{label}: returned a {type(got).__name__}; return a number (a float) of ms")
        if not math.isclose(float(got), want, rel_tol=1e-6):
            hint = ""
            compute, memory = 1e3 * flops / host.rate(rows), 1e3 * weights / host.bandwidth
            if math.isclose(float(got), compute + memory, rel_tol=1e-6):
                hint = ": the two costs overlap, so the slower one decides (max, not sum)"
            elif math.isclose(float(got), compute, rel_tol=1e-6) or math.isclose(float(got), memory, rel_tol=1e-6):
                hint = (": take the max of both terms (at one row the weight reads are slower, at many rows "
                        "the arithmetic)")
            elif math.isclose(float(got), 1e3 * flops / host.flop_rate[-1][1], rel_tol=1e-6) or math.isclose(
                    float(got), max(1e3 * flops / host.flop_rate[-1][1], memory), rel_tol=1e-6):
                hint = ": use host.rate(rows), the FLOP rate of a product with that many rows"
            elif math.isclose(float(got), want / 1e3, rel_tol=1e-6):
                hint = ": return milliseconds, not seconds"
            return CheckResult(WRONG, f"{label}: returned {got!r}, expected {want:.4g} ms{hint}")
    return CheckResult(CORRECT, f"all {len(probes)} products agree with the cost model, from bandwidth-bound to "
                                f"compute-bound.")
