"""The exercise checkers: correct for the reference, wrong for typical mistakes, not attempted for the stub."""

import numpy as np
import torch

from tsmask_lite import masking
from tsmask_lite.course.exercises import check_encode_scalar, check_temporal_stage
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


def test_temporal_stage_checker():
    assert check_temporal_stage(masking.temporal_stage).passed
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
