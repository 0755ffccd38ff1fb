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


@pytest.mark.parametrize("module", ["tsmask_lite.pipeline.evaluate", "tsmask_lite.pipeline.viewer",
                                    "tsmask_lite.envs", "tsmask_lite.pipeline.collect"])
def test_every_entry_point_sets_the_rendering_back_end_before_mujoco_is_imported(module):
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    probe = (f"import {module}, os, mujoco, tsmask_lite.utils.runtime as r; "
             "print(os.environ['MUJOCO_GL'], r.configure_rendering())")
    done = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == [runtime.default_mujoco_gl()] * 2


def test_mujoco_imported_first_is_named_with_the_fix():
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    probe = "import mujoco, tsmask_lite.utils.runtime as r; r.configure_rendering()"
    done = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    assert "import tsmask_lite before mujoco or set MUJOCO_GL=" in done.stderr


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
