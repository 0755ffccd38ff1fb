"""Masks over the T x D grid (paper, Sec. "Temporal-spatial 2D Token Masking")."""

import math

import pytest
import torch

from tsmask_lite import masking as M

T, D = 8, 7


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_cosine_schedule():
    assert M.cosine_schedule(0.0) == 1.0
    assert M.cosine_schedule(1.0) == pytest.approx(0.0, abs=1e-12)
    assert M.cosine_schedule(1 / 3) == pytest.approx(math.cos(math.pi / 6))
    t = torch.linspace(0, 1, 11)
    r = M.cosine_schedule(t)
    assert torch.all(r[1:] <= r[:-1])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        M.cosine_schedule(1.5)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        M.cosine_schedule(torch.tensor([float("nan")]))


@pytest.mark.parametrize("r", [0.1, 0.3, 0.45, 0.6, 0.8, 1.0])
def test_2d_exact_counts_of_the_paper_rule(r):
    mask, temporal, spatial = M.temporal_spatial_mask(32, T, D, r, gen(), return_stages=True)
    frames, per_frame = round(r * T), round(r * D)   # no ties at these r: Python round is exact here
    # temporal stage: exactly round(rT) whole frames
    assert torch.all(temporal.all(dim=2).sum(dim=1) == frames)
    assert torch.equal(temporal, temporal[:, :, :1].expand_as(temporal))
    # spatial stage: exactly round(rD) tokens in every other frame, none in the temporal frames
    other = ~temporal[:, :, 0]
    assert torch.all(spatial.sum(dim=2)[other] == per_frame)
    assert not (spatial & temporal).any()
    # the union
    assert torch.equal(mask, temporal | spatial)
    total = frames * D + (T - frames) * per_frame
    assert torch.all(mask.sum(dim=(1, 2)) == total)
    assert torch.all(M.temporal_spatial_mask_count(r, T, D) == total)


def test_round_half_up_on_ties():
    # r = 0.5: rT = 4 and rD = 3.5 -> round half up gives 4 (torch.round would also give 4, 2.5 -> 2 would differ)
    frames, per_frame = M.temporal_spatial_counts(0.5, T, D)
    assert frames.item() == 4 and per_frame.item() == 4
    frames, per_frame = M.temporal_spatial_counts(0.5, 5, 5)
    assert frames.item() == 3 and per_frame.item() == 3


def test_1d_exact_counts_and_per_sample_ratio():
    ratio = torch.tensor([0.0, 0.01, 0.25, 0.5, 0.9, 1.0], dtype=torch.float64)
    mask = M.random_mask_1d(6, T, D, ratio, gen())
    expected = [1, 1, 14, 28, 50, 56]   # max(1, round(r * 56))
    assert mask.sum(dim=(1, 2)).tolist() == expected
    assert M.random_mask_1d_count(ratio, T, D).tolist() == expected


def test_per_sample_ratio_2d():
    ratio = torch.tensor([1.0, 0.5, 0.25, 0.0])
    mask = M.temporal_spatial_mask(4, T, D, ratio, gen())
    # r=1: all; r=0.5: 4*7 + 4*4; r=0.25: 2*7 + 6*2; r=0: at least one
    assert mask.sum(dim=(1, 2)).tolist() == [56, 44, 26, 1]


def test_matched_1d_has_the_2d_count_but_no_structure():
    ratio = M.sample_mask_ratio(4000, gen(3))
    m2 = M.temporal_spatial_mask(4000, T, D, ratio, gen(4))
    m1 = M.matched_random_mask_1d(4000, T, D, ratio, gen(5))
    assert torch.equal(m1.sum(dim=(1, 2)), m2.sum(dim=(1, 2)))
    # at a moderate ratio 2D hides round(rT) = 3 whole frames; 1D with the same count almost never one
    m2 = M.temporal_spatial_mask(4000, T, D, 0.35, gen(6))
    m1 = M.matched_random_mask_1d(4000, T, D, 0.35, gen(7))
    assert torch.all(M.mask_structure(m2)["whole_frames"] == 3)
    assert M.mask_structure(m1)["whole_frames"].float().mean() < 0.2


@pytest.mark.parametrize("fn", [M.random_mask_1d, M.temporal_spatial_mask, M.matched_random_mask_1d])
def test_at_least_one_masked_token(fn):
    mask = fn(500, T, D, torch.zeros(500), gen())
    assert torch.all(mask.sum(dim=(1, 2)) == 1)
    # the fallback token is placed uniformly, not always at (0, 0)
    assert mask.flatten(1).float().argmax(dim=1).unique().numel() > 30
    mask = fn(200, 2, 2, 0.05, gen())
    assert torch.all(mask.sum(dim=(1, 2)) >= 1)


@pytest.mark.parametrize("fn", [M.random_mask_1d, M.temporal_spatial_mask, M.matched_random_mask_1d])
def test_determinism_under_a_seed(fn):
    a = fn(16, T, D, 0.4, gen(7))
    b = fn(16, T, D, 0.4, gen(7))
    c = fn(16, T, D, 0.4, gen(8))
    assert a.dtype == torch.bool and a.shape == (16, T, D)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


@pytest.mark.parametrize("scheme, closed_form", [
    ("1d", 2 / math.pi),            # E[cos(pi t / 2)]
    ("2d", 4 / math.pi - 0.5),      # E[1 - (1 - r)^2], before rounding
    ("1d_matched", 4 / math.pi - 0.5),
])
def test_expected_masked_fraction(scheme, closed_form):
    n = 20000
    ratio = M.sample_mask_ratio(n, gen(11))
    mask = M.make_mask(scheme, n, T, D, ratio, gen(12))
    empirical = mask.float().mean().item()
    exact = M.expected_masked_fraction(scheme, T, D)
    assert empirical == pytest.approx(exact, abs=0.006)    # sampling error ~ 0.3 / sqrt(n)
    assert exact == pytest.approx(closed_form, abs=0.03)   # rounding to whole tokens moves it a little


def test_2d_masks_more_than_1d_at_same_ratio():
    assert M.expected_masked_fraction("2d", T, D) > M.expected_masked_fraction("1d", T, D) + 0.1


def test_stages_are_uniform():
    temporal = M.temporal_stage(4000, T, 0.5, gen(2)).float().mean(dim=0)
    assert torch.allclose(temporal, torch.full((T,), 0.5), atol=0.04)
    spatial = M.spatial_stage(4000, T, D, 3 / 7, gen(2)).float().mean(dim=(0, 1))
    assert torch.allclose(spatial, torch.full((D,), 3 / 7), atol=0.03)


@pytest.mark.parametrize("kwargs, err, words", [
    (dict(batch=0, T=T, D=D, ratio=0.5), ValueError, "batch must be a positive int"),
    (dict(batch=2, T=0, D=D, ratio=0.5), ValueError, "T must be a positive int"),
    (dict(batch=2, T=T, D=2.0, ratio=0.5), ValueError, "D must be a positive int"),
    (dict(batch=2, T=T, D=D, ratio=1.2), ValueError, r"\[0, 1\]"),
    (dict(batch=2, T=T, D=D, ratio=float("nan")), ValueError, "NaN"),
    (dict(batch=2, T=T, D=D, ratio=torch.tensor([0.1, 0.2, 0.3])), ValueError, r"shape \(2,\)"),
    (dict(batch=2, T=T, D=D, ratio=torch.tensor([1, 0])), TypeError, "floating-point"),
    (dict(batch=2, T=T, D=D, ratio="half"), TypeError, "ratio must be a float"),
    (dict(batch=2, T=T, D=D, ratio=0.5, generator=0), TypeError, "torch.Generator"),
])
@pytest.mark.parametrize("fn", [M.random_mask_1d, M.temporal_spatial_mask, M.matched_random_mask_1d])
def test_bad_arguments(fn, kwargs, err, words):
    with pytest.raises(err, match=words):
        fn(**kwargs)


def test_unknown_scheme():
    with pytest.raises(ValueError, match="unknown mask scheme 'diagonal'"):
        M.make_mask("diagonal", 2, T, D, 0.5)


def test_mask_structure():
    mask = torch.zeros(1, 3, 2, dtype=torch.bool)
    mask[0, 1] = True          # one whole frame
    mask[0, :, 0] = True       # one whole dimension
    s = M.mask_structure(mask)
    assert s["whole_frames"].item() == 1 and s["whole_dims"].item() == 1
    assert s["fraction"].item() == pytest.approx(4 / 6)
    with pytest.raises(ValueError, match="bool tensor"):
        M.mask_structure(mask.float())


def test_numpy_integer_sizes_are_accepted_as_ints():
    import numpy as np

    numpy_sized = M.temporal_spatial_mask(np.int64(2), np.int64(8), np.int32(4), 0.5, torch.Generator().manual_seed(0))
    plain = M.temporal_spatial_mask(2, 8, 4, 0.5, torch.Generator().manual_seed(0))
    assert torch.equal(numpy_sized, plain)
    with pytest.raises(ValueError, match="T must be a positive int"):
        M.temporal_spatial_mask(2, np.float64(8.0), 4, 0.5)
