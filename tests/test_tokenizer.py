"""Tokenizer and normaliser (paper, Sec. "Uniform Quantized Action Tokenization")."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tsmask_lite.tokenizer import ActionNormalizer, UniformActionTokenizer

TOK = UniformActionTokenizer(256)
unit_floats = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False)


def test_paper_edges_and_centres():
    edges = TOK.bin_edges
    assert edges.shape == (257,)
    np.testing.assert_array_equal(edges, [-1 + 2 * j / 256 for j in range(257)])
    assert edges[0] == -1.0 and edges[-1] == 1.0
    assert TOK.bin_centers.shape == (256,)
    np.testing.assert_allclose(TOK.bin_centers, -1 + (2 * np.arange(256) + 1) / 256)
    assert TOK.max_error == 1 / 256


def test_left_closed_bins_and_last_bin_closed():
    edges = TOK.bin_edges
    # each interior edge starts its own bin; the value just below it belongs to the previous bin
    np.testing.assert_array_equal(TOK.encode(edges[:-1]), np.arange(256))
    np.testing.assert_array_equal(TOK.encode(np.nextafter(edges[1:-1], -2)), np.arange(255))
    assert TOK.encode(np.array([1.0]))[0] == 255
    assert TOK.encode(np.array([-1.0]))[0] == 0


def test_not_openvla_linspace():
    # OpenVLA's linspace(-1, 1, 256) edges give 255 bins; ours give 256 distinct tokens.
    assert len(np.unique(TOK.encode(np.linspace(-1, 1, 10001)))) == 256


def test_numpy_and_torch_in_same_kind_out():
    x = np.array([[-0.3, 0.7], [1.0, -1.0]], dtype=np.float32)
    q = TOK.encode(x)
    assert isinstance(q, np.ndarray) and q.dtype == np.int64 and q.shape == (2, 2)
    qt = TOK.encode(torch.from_numpy(x))
    assert isinstance(qt, torch.Tensor) and qt.dtype == torch.int64
    np.testing.assert_array_equal(qt.numpy(), q)
    d, dt = TOK.decode(q), TOK.decode(qt)
    assert isinstance(d, np.ndarray) and isinstance(dt, torch.Tensor)
    np.testing.assert_array_equal(dt.numpy(), d)


@settings(max_examples=300, deadline=None)
@given(hnp.arrays(np.float64, hnp.array_shapes(max_dims=3, max_side=6), elements=unit_floats),
       st.sampled_from([2, 7, 64, 256, 1000]))
def test_round_trip_bound(x, num_bins):
    tok = UniformActionTokenizer(num_bins)
    q = tok.encode(x)
    assert q.min(initial=0) >= 0 and q.max(initial=0) < num_bins
    err = np.abs(tok.decode(q).astype(np.float64) - x)
    assert err.max(initial=0) <= 1 / num_bins + 1e-7


@settings(max_examples=300, deadline=None)
@given(unit_floats)
def test_value_lies_in_its_bin(x):
    j = int(TOK.encode(np.array([x]))[0])
    lo, hi = TOK.bin_edges[j], TOK.bin_edges[j + 1]
    assert lo <= x < hi or (j == 255 and x == 1.0)
    assert int(TOK.encode(torch.tensor([x], dtype=torch.float64))[0]) == j


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 255))
def test_decode_then_encode_is_identity(j):
    assert TOK.encode(TOK.decode(np.array([j])))[0] == j


@pytest.mark.parametrize("bad, err, words", [
    (np.array([0.1, np.nan]), ValueError, "NaN"),
    (np.array([np.inf]), ValueError, "inf"),
    (torch.tensor([float("nan")]), ValueError, "NaN"),
    (np.array([1.0001]), ValueError, r"\[-1, 1\]"),
    (torch.tensor([-1.5]), ValueError, r"\[-1, 1\]"),
    (np.array([0, 1]), TypeError, "floating-point"),
    (torch.tensor([1]), TypeError, "floating-point"),
    ([0.1, 0.2], TypeError, "numpy.ndarray or torch.Tensor"),
])
def test_encode_errors(bad, err, words):
    with pytest.raises(err, match=words):
        TOK.encode(bad)


@pytest.mark.parametrize("bad, err, words", [
    (np.array([256]), ValueError, r"\[0, 256\)"),
    (torch.tensor([-1]), ValueError, r"\[0, 256\)"),
    (np.array([0.5]), TypeError, "integer"),
    (torch.tensor([0.5]), TypeError, "integer"),
])
def test_decode_errors(bad, err, words):
    with pytest.raises(err, match=words):
        TOK.decode(bad)


@pytest.mark.parametrize("num_bins", [0, -3, 2.5, True])
def test_bad_num_bins(num_bins):
    with pytest.raises(ValueError, match="num_bins"):
        UniformActionTokenizer(num_bins)


def test_normalizer_quantile_fit_clip_and_round_trip():
    rng = np.random.default_rng(0)
    actions = rng.normal(size=(5000, 4)) * [1.0, 0.1, 5.0, 0.0] + [0, 1, -2, 0.3]
    norm = ActionNormalizer.fit(actions)
    np.testing.assert_allclose(norm.low[:3], np.quantile(actions[:, :3], 0.01, axis=0))
    np.testing.assert_allclose(norm.high[:3], np.quantile(actions[:, :3], 0.99, axis=0))
    y = norm.normalize(actions)
    assert y.min() >= -1 and y.max() <= 1
    # about 1% clipped at each side in the varying dimensions
    assert 0.005 < (y[:, 0] == 1.0).mean() < 0.02
    # constant dimension: normalises to 0, unnormalises to the constant
    np.testing.assert_array_equal(y[:, 3], 0.0)
    inside = (np.abs(y[:, :3]) < 1).all(axis=1)
    np.testing.assert_allclose(norm.unnormalize(y)[inside], actions[inside], atol=1e-9)
    np.testing.assert_allclose(norm.unnormalize(y)[:, 3], 0.3)


def test_normalizer_minmax_torch_and_dict_round_trip():
    actions = torch.tensor([[0.0, -2.0], [1.0, 2.0], [0.5, 0.0]])
    norm = ActionNormalizer.fit(actions, method="minmax")
    y = norm.normalize(actions)
    assert isinstance(y, torch.Tensor) and y.dtype == torch.float32
    torch.testing.assert_close(y, torch.tensor([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0]]))
    back = ActionNormalizer.from_dict(norm.to_dict())
    assert back.method == "minmax"
    torch.testing.assert_close(back.unnormalize(y), actions)
    import json
    assert json.loads(json.dumps(norm.to_dict())) == norm.to_dict()


def test_normalizer_errors():
    with pytest.raises(ValueError, match="NaN"):
        ActionNormalizer.fit(np.array([[0.0], [np.nan]]))
    with pytest.raises(ValueError, match="unknown normalisation method"):
        ActionNormalizer.fit(np.zeros((3, 2)), method="zscore")
    norm = ActionNormalizer(np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="last dimension 3"):
        norm.normalize(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="high < low"):
        ActionNormalizer(np.ones(2), np.zeros(2))
    with pytest.raises(ValueError, match="lack field"):
        ActionNormalizer.from_dict({"low": [0.0]})
    with pytest.raises(TypeError, match="floating-point"):
        norm.normalize(np.zeros((2, 3), dtype=np.int64))


def test_numpy_bin_counts_and_overflowing_statistics():
    tokenizer = UniformActionTokenizer(np.int64(256))
    assert type(tokenizer.num_bins) is int and tokenizer.num_bins == 256
    with pytest.raises(ValueError, match="below 3.4e"):
        ActionNormalizer(np.array([-3e38, 0.0]), np.array([3e38, 1.0]))      # finite, but the span overflows float32
    with pytest.raises(ValueError, match="below 3.4e"):
        ActionNormalizer.from_dict({"method": "quantile", "low": [1e39], "high": [1e39]})
