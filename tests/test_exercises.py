"""The exercise checkers: correct for the reference, wrong for typical mistakes, not attempted for the stub."""

import math

import numpy as np
import torch
import torch.nn.functional as F

from tsmask_lite import masking
from tsmask_lite.course import exercises, solutions
from tsmask_lite.course.exercises import (
    check_bridge_scores,
    check_encode_scalar,
    check_masked_cross_entropy,
    check_mcnemar,
    check_remask_count,
    check_remask_step,
    check_stage_done,
    check_temporal_stage,
    check_wilson,
)
from tsmask_lite.tokenizer import UniformActionTokenizer

TOK = UniformActionTokenizer()


def stub(*args):
    raise NotImplementedError


def test_encode_scalar_checker():
    assert check_encode_scalar(lambda x: int(TOK.encode(np.array([x]))[0])).passed
    assert check_encode_scalar(stub).status == "not attempted yet"
    off_by_one = check_encode_scalar(lambda x: int((x + 1) * 128))          # +1 -> 256
    assert off_by_one.status == "wrong" and "255" in off_by_one.message
    openvla = check_encode_scalar(lambda x: int(np.digitize(x, np.linspace(-1, 1, 256)) - 1))
    assert openvla.status == "wrong"
    assert check_encode_scalar(lambda x: float(TOK.encode(np.array([x]))[0])).status == "wrong"


def test_encode_scalar_checker_accepts_the_natural_answer_and_its_probes_are_well_posed():
    # min(int((x + 1) * 128), 255) is right wherever (x + 1) * 128 rounds to the right side of an edge;
    # the probes keep clear of the few float steps below an edge where it does not
    assert check_encode_scalar(solutions.encode_scalar).passed
    below_edge = np.nextafter(-0.3125, -2.0)                 # one float step below edge 88
    assert solutions.encode_scalar(below_edge) == 88 and TOK.encode(np.array([below_edge]))[0] == 87
    captured = []
    check_encode_scalar(lambda x: captured.append(x) or int(TOK.encode(np.array([x]))[0]))
    distance = np.abs(np.array(captured)[:, None] - TOK.bin_edges[None, :]).min(axis=1)
    assert ((distance == 0) | (distance > 1e-10)).all(), "a probe within a few float steps of an edge"


def test_temporal_stage_checker():
    assert check_temporal_stage(masking.temporal_stage).passed
    assert check_temporal_stage(solutions.temporal_stage).passed
    assert check_temporal_stage(stub).status == "not attempted yet"

    def first_frames(batch, T, ratio, generator=None):       # right counts, not random
        k = masking.temporal_spatial_counts(ratio, T, 1)[0]
        return torch.arange(T)[None, :] < k[:, None]

    def floor_count(batch, T, ratio, generator=None):        # int() instead of round()
        r = ratio if isinstance(ratio, torch.Tensor) else torch.full((batch,), ratio)
        return masking._choose_k(torch.rand(batch, T, generator=generator), (r * T).long())

    def unseeded(batch, T, ratio, generator=None):
        return masking.temporal_stage(batch, T, ratio, None)

    assert "uniformly" in check_temporal_stage(first_frames).message
    assert "round(rT)" in check_temporal_stage(floor_count).message
    assert "generator" in check_temporal_stage(unseeded).message
    assert "shape" in check_temporal_stage(lambda b, T, r, g=None: torch.zeros(b, T, 1, dtype=torch.bool)).message

    def tensor_ratios_only(batch, T, ratio, generator=None):      # a float ratio has no .clone: it raises
        return masking.temporal_stage(batch, T, ratio.clone(), generator)

    floats = check_temporal_stage(tensor_ratios_only)               # reported, not raised out of the checker
    assert floats.status == "wrong" and "AttributeError" in floats.message


def test_bridge_scores_checker():
    assert check_bridge_scores(solutions.bridge_scores).passed
    assert check_bridge_scores(stub).status == "not attempted yet"

    def logits(q, k_self, k_aq, k_task, g, gate=torch.tanh):
        return torch.cat([q @ k_self.transpose(-1, -2), q @ k_aq.transpose(-1, -2),
                          gate(g) * (q @ k_task.transpose(-1, -2))], dim=-1) / math.sqrt(q.shape[-1])

    def per_stream(q, k_self, k_aq, k_task, g):            # three softmaxes, one per stream
        parts = logits(q, k_self, k_aq, k_task, g).split([k.shape[2] for k in (k_self, k_aq, k_task)], dim=-1)
        return torch.cat([p.softmax(-1) for p in parts], dim=-1)

    wrong = {
        "g instead of tanh(g)": lambda *a: logits(*a, gate=lambda g: g).softmax(-1),
        "softmax over the queries": lambda *a: logits(*a).softmax(-2),
        "no 1/sqrt(d_h)": lambda *a: (logits(*a) * math.sqrt(a[0].shape[-1])).softmax(-1),
        "tanh(g) on every logit": lambda q, ks, ka, kt, g: (torch.tanh(g) * logits(q, ks, ka, kt, torch.tensor(1.0),
                                                                                  gate=lambda g: g)).softmax(-1),
    }
    for name, fn in wrong.items():
        result = check_bridge_scores(fn)
        assert result.status == "wrong", name
    assert "sum to 1" in check_bridge_scores(wrong["softmax over the queries"]).message
    assert "not one per stream" in check_bridge_scores(per_stream).message
    # g = 0 comes first: tanh on the logits gives task logits 0; gating with g itself is caught at g = 0.8
    assert "g = 0.8" in check_bridge_scores(wrong["g instead of tanh(g)"]).message
    every_logit = check_bridge_scores(wrong["tanh(g) on every logit"]).message
    assert "g = 0.0" in every_logit and "only the task logits" in every_logit
    forgot_gate = check_bridge_scores(lambda q, ks, ka, kt, g: logits(q, ks, ka, kt, g, gate=lambda g: 1).softmax(-1))
    assert "g = 0.0" in forgot_gate.message and "every task logit is exactly 0" in forgot_gate.message
    assert "shape" in check_bridge_scores(lambda q, *a: q).message


def test_remask_count_checker():
    assert check_remask_count(solutions.remask_count).passed
    assert check_remask_count(stub).status == "not attempted yet"
    naive = check_remask_count(lambda n, i, n_iter: math.ceil(math.cos(math.pi * i / n_iter / 2) * n))   # cos(pi/2) != 0
    assert naive.status == "wrong" and "6.1e-17" in naive.message
    floor = check_remask_count(lambda n, i, n_iter: 0 if i == n_iter else math.floor(math.cos(math.pi * i / n_iter / 2) * n))
    assert "ceil" in floor.message
    previous = check_remask_count(lambda n, i, n_iter: math.ceil(math.cos(math.pi * (i - 1) / n_iter / 2) * n))
    assert previous.status == "wrong"                        # gamma((i - 1)/I): off by one iteration
    assert "Python int" in check_remask_count(lambda n, i, n_iter: float(solutions.remask_count(n, i, n_iter))).message


def test_remask_count_probes_are_well_posed():
    from tsmask_lite.decoding import remask_gamma

    probes = exercises._remask_count_probes()
    assert len(probes) > 100 and any(i == n_iter for _, i, n_iter, _ in probes) and any(m == n for n, _, _, m in probes)
    for n, i, n_iter, _ in probes:
        x = remask_gamma(i / n_iter) * n
        assert i == n_iter or abs(x - round(x)) > 1e-6


def test_remask_step_checker():
    assert check_remask_step(solutions.remask_step).passed
    assert check_remask_step(stub).status == "not attempted yet"

    def step(logits, tokens, mask, m, mask_id, score=None, flat_batch=False, rank_all=False):
        confidence, choice = logits.softmax(-1).max(-1)
        if score is not None:
            confidence = score(logits)
        tokens = torch.where(mask, choice, tokens)
        ranked = confidence if rank_all else torch.where(mask, confidence, torch.inf)
        if flat_batch:                                        # one ranking over the whole batch
            flat = ranked.flatten()
            new = torch.zeros_like(flat, dtype=torch.bool)
            new[flat.argsort()[:m * len(mask)]] = True
        else:
            new = torch.zeros_like(ranked.flatten(1), dtype=torch.bool).scatter(1, ranked.flatten(1).argsort(1)[:, :m], True)
        new = new.view_as(mask)
        return torch.where(new, mask_id, tokens), new

    assert "kept at an earlier iteration" in check_remask_step(lambda *a: step(*a, rank_all=True)).message
    assert "wrong positions" in check_remask_step(lambda *a: step(*a, score=lambda lg: lg.max(-1).values)).message
    assert "wrong positions" in check_remask_step(lambda *a: step(*a, score=lambda lg: -lg.softmax(-1).max(-1).values)).message
    assert check_remask_step(lambda *a: step(*a, flat_batch=True)).status == "wrong"
    def fill_all(logits, tokens, mask, m, mask_id):             # every position overwritten by its arg-max
        _, new_mask = solutions.remask_step(logits, tokens, mask, m, mask_id)
        return torch.where(new_mask, mask_id, logits.argmax(-1)), new_mask

    fill_all = check_remask_step(fill_all)
    assert "changed" in fill_all.message
    off_by_one = check_remask_step(lambda lg, t, mk, m, mid: step(lg, t, mk, max(m - 1, 0), mid))
    assert "expected m =" in off_by_one.message
    no_mask_id = check_remask_step(lambda *a: (step(*a)[0].clamp(max=a[-1] - 1), step(*a)[1]))
    assert "mask_id" in no_mask_id.message


def test_remask_step_probes_are_well_posed():
    # the m-th and (m+1)-th lowest confidences of each sample differ clearly, so no rounding decides
    # which token is re-masked, and no two ids tie for the arg-max
    for p in exercises._remask_step_probes():
        probs = p["logits"].softmax(-1)
        top2 = probs.topk(2, dim=-1).values
        assert (top2[..., 0] - top2[..., 1])[p["mask"]].min() > 1e-4
        confidence = torch.where(p["mask"], top2[..., 0], torch.inf).flatten(1).sort(1).values
        m, n = p["m"], int(p["mask"][0].sum())
        if 0 < m < n:
            assert (confidence[:, m] - confidence[:, m - 1]).min() > 1e-4


def test_stage_done_checker():
    from tsmask_lite.envs.props import BIN_HALF, CUBE_HALF, PLATE_RADIUS

    assert check_stage_done(solutions.stage_done).passed
    assert check_stage_done(stub).status == "not attempted yet"
    ignores_suction = check_stage_done(lambda c, g, place, s: solutions.stage_done(c, g, place, False))
    assert ignores_suction.status == "wrong" and "suction on" in ignores_suction.message

    def outer_walls(cube, goal, place, suction_on):           # the bin's outer half instead of its inside
        if place == "bin" and not suction_on:
            dx, dy, _ = np.abs(cube - goal)
            return bool(dx < BIN_HALF and dy < BIN_HALF and cube[2] < goal[2] + 2 * CUBE_HALF)
        return solutions.stage_done(cube, goal, place, suction_on)

    def square_plate(cube, goal, place, suction_on):
        if place == "plate" and not suction_on:
            dx, dy, dz = np.abs(cube - goal)
            return bool(dx < PLATE_RADIUS and dy < PLATE_RADIUS and dz < 0.01)
        return solutions.stage_done(cube, goal, place, suction_on)

    assert "wall" in check_stage_done(outer_walls).message
    assert "outside the disc" in check_stage_done(square_plate).message
    no_height = check_stage_done(lambda c, g, place, s: not s and bool(np.all(np.abs(c - g)[:2] < 0.01)))
    assert no_height.status == "wrong"
    assert "True or False" in check_stage_done(lambda *a: 1).message


def test_masked_cross_entropy_checker():
    assert check_masked_cross_entropy(solutions.masked_cross_entropy).passed
    assert check_masked_cross_entropy(stub).status == "not attempted yet"

    def ce(logits, targets):
        return F.cross_entropy(logits.flatten(0, 2), targets.flatten(), reduction="none").view(targets.shape)

    def union(frames, cells):
        return frames[:, :, None] | cells

    wrong = {
        "sum": (lambda lg, t, f, c: ce(lg, t)[union(f, c)].sum(), "the sum over the masked positions"),
        "every position": (lambda lg, t, f, c: ce(lg, t).mean(), "the mean over every position"),
        "cells only": (lambda lg, t, f, c: ce(lg, t)[c].mean(), "spatial cells only"),
        "per sample": (lambda lg, t, f, c: torch.stack([ce(lg, t)[s][union(f, c)[s]].mean() for s in range(len(t))
                                                        if union(f, c)[s].any()]).mean(), "a mean per sample"),
        "frames along D": (lambda lg, t, f, c: ce(lg, t)[f[:, None, :] | c].mean(), ""),     # raises, T != D
        "intersection": (lambda lg, t, f, c: ce(lg, t)[f[:, :, None] & c].mean(), "expected"),
    }
    for name, (fn, words) in wrong.items():
        result = check_masked_cross_entropy(fn)
        assert result.status == "wrong" and words in result.message, (name, result)


def test_wilson_checker():
    assert check_wilson(solutions.wilson).passed
    assert check_wilson(stub).status == "not attempted yet"

    def wald(k, n):
        p = k / n
        half = 1.96 * math.sqrt(p * (1 - p) / n)
        return max(0.0, p - half), min(1.0, p + half)

    assert "Wald" in check_wilson(wald).message
    no_denominator = check_wilson(lambda k, n: (k / n + 1.96 ** 2 / (2 * n) - 1.96 * math.sqrt(
        k / n * (1 - k / n) / n + 1.96 ** 2 / (4 * n * n)), k / n + 1.96 ** 2 / (2 * n) + 1.96 * math.sqrt(
        k / n * (1 - k / n) / n + 1.96 ** 2 / (4 * n * n))))
    assert no_denominator.status == "wrong"
    unclipped = check_wilson(lambda k, n: (solutions.wilson(k, n)[0] - 1e-3, solutions.wilson(k, n)[1]))
    assert unclipped.status == "wrong"
    assert "pair" in check_wilson(lambda k, n: k / n).message


def test_mcnemar_checker():
    assert check_mcnemar(solutions.mcnemar).passed
    assert check_mcnemar(stub).status == "not attempted yet"

    def one_sided(a, b):
        a_only, b_only, p = solutions.mcnemar(a, b)
        return a_only, b_only, min(1.0, p / 2) if p < 1 else 0.5

    def uncapped(a, b):
        a_only, b_only, _ = solutions.mcnemar(a, b)
        n, k = a_only + b_only, min(a_only, b_only)
        return a_only, b_only, 2 * sum(math.comb(n, j) for j in range(k + 1)) / 2 ** n

    def chi_square(a, b):                                      # the large-sample approximation, not exact
        a_only, b_only, _ = solutions.mcnemar(a, b)
        if a_only + b_only == 0:
            return a_only, b_only, 1.0
        stat = (abs(a_only - b_only) - 1) ** 2 / (a_only + b_only)
        return a_only, b_only, math.erfc(math.sqrt(stat / 2))

    def swapped(a, b):
        a_only, b_only, p = solutions.mcnemar(a, b)
        return b_only, a_only, p

    assert "double the smaller tail" in check_mcnemar(one_sided).message
    assert "at most 1" in check_mcnemar(uncapped).message
    assert check_mcnemar(chi_square).status == "wrong"
    assert "solved by one run only" in check_mcnemar(swapped).message


def test_first_success_checker():
    from tsmask_lite.course.exercises import check_first_success

    assert check_first_success(solutions.first_success).passed
    assert check_first_success(stub).status == "not attempted yet"

    def strictly_above(rewards):
        streak = 0
        for k, r in enumerate(rewards, 1):
            streak = streak + 1 if r is not None and r > 0.9 else 0
            if streak == 10:
                return k
        return None

    def total_not_consecutive(rewards):
        count = 0
        for k, r in enumerate(rewards, 1):
            count += r is not None and r >= 0.9
            if count == 10:
                return k
        return None

    assert "at least" in check_first_success(strictly_above).message
    assert "restarts the count" in check_first_success(total_not_consecutive).message
    zero_based = check_first_success(lambda r: None if solutions.first_success(r) is None else solutions.first_success(r) - 1)
    assert "count steps from 1" in zero_based.message


def test_product_ms_checker():
    from tsmask_lite.course.exercises import check_product_ms

    assert check_product_ms(solutions.product_ms).passed
    assert check_product_ms(stub).status == "not attempted yet"

    def summed(flops, weight_bytes, rows, host):
        return 1000 * (flops / host.rate(rows) + weight_bytes / host.bandwidth)

    def peak_rate(flops, weight_bytes, rows, host):
        return 1000 * max(flops / host.flop_rate[-1][1], weight_bytes / host.bandwidth)

    def seconds(flops, weight_bytes, rows, host):
        return solutions.product_ms(flops, weight_bytes, rows, host) / 1000

    assert "max, not sum" in check_product_ms(summed).message
    assert "host.rate(rows)" in check_product_ms(peak_rate).message
    assert "milliseconds" in check_product_ms(seconds).message

    def arithmetic_only(flops, weight_bytes, rows, host):
        return 1000 * flops / host.rate(rows)

    def as_tensor(flops, weight_bytes, rows, host):
        return torch.tensor(solutions.product_ms(flops, weight_bytes, rows, host))

    assert "max of both terms" in check_product_ms(arithmetic_only).message
    assert "return a number" in check_product_ms(as_tensor).message
