"""The notebooks' setup helpers: rendering back-end, fast mode, seeds."""

import numpy as np
import pytest
import torch

from tsmask_lite.utils import runtime


def test_default_mujoco_gl_per_os():
    assert runtime.default_mujoco_gl("Linux") == "egl"
    assert runtime.default_mujoco_gl("Darwin") == "glfw"
    with pytest.raises(ValueError, match="set MUJOCO_GL yourself"):
        runtime.default_mujoco_gl("Plan9")


def test_configure_rendering_keeps_a_user_choice(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert runtime.configure_rendering() == "osmesa"


@pytest.mark.parametrize("value, expected", [("", False), ("0", False), ("no", False), ("1", True), ("TRUE", True)])
def test_fast_mode(monkeypatch, value, expected):
    monkeypatch.setenv(runtime.FAST_MODE_ENV, value)
    assert runtime.fast_mode() is expected


def test_fast_mode_rejects_typos(monkeypatch):
    monkeypatch.setenv(runtime.FAST_MODE_ENV, "fast")
    with pytest.raises(ValueError, match="TSMASK_FAST"):
        runtime.fast_mode()


def test_seed_everything_is_deterministic():
    g = runtime.seed_everything(5)
    a = (np.random.rand(), torch.rand(1).item(), torch.rand(1, generator=g).item())
    g = runtime.seed_everything(5)
    b = (np.random.rand(), torch.rand(1).item(), torch.rand(1, generator=g).item())
    assert a == b
    with pytest.raises(ValueError, match="non-negative int"):
        runtime.seed_everything(-1)
