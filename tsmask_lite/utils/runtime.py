"""Run-time settings shared by the notebooks and the command lines.

Three things every notebook's setup cell needs, in one place:

* ``configure_rendering()`` picks MuJoCo's OpenGL back-end for the operating system
  (``MUJOCO_GL``) before mujoco or dm_control is first imported;
* ``fast_mode()`` reads the course's fast-mode switch, the ``TSMASK_FAST`` environment variable
  that CI sets: under it epochs, episodes and data shrink, nothing is skipped;
* ``seed_everything(seed)`` seeds Python, NumPy and torch.
"""

from __future__ import annotations

import contextlib
import os
import platform
import random
import sys

import numpy as np
import torch

FAST_MODE_ENV = "TSMASK_FAST"

# MuJoCo's OpenGL back-end per operating system: EGL renders offscreen on Linux without a display,
# macOS renders through GLFW (CGL underneath), Windows through WGL via GLFW.
_DEFAULT_MUJOCO_GL = {"Linux": "egl", "Darwin": "glfw", "Windows": "glfw"}


def default_mujoco_gl(system: str | None = None) -> str:
    """The ``MUJOCO_GL`` value the course uses on ``system`` (default: this machine's)."""
    system = platform.system() if system is None else system
    try:
        return _DEFAULT_MUJOCO_GL[system]
    except KeyError:
        raise ValueError(
            f"no default MUJOCO_GL for operating system {system!r}; "
            f"set MUJOCO_GL yourself (one of egl, osmesa, glfw)"
        ) from None


def configure_rendering() -> str:
    """Set ``MUJOCO_GL`` for this OS unless the user already set it; return the value in use.

    Must run before mujoco is imported: mujoco reads the variable once, at import.
    """
    if "mujoco" in sys.modules and "MUJOCO_GL" not in os.environ:
        raise RuntimeError(
            "mujoco was imported before MUJOCO_GL was set, so it cannot render offscreen; in a notebook, "
            "restart the kernel and run the setup cell first; in a script, import tsmask_lite before mujoco "
            f"or set MUJOCO_GL={default_mujoco_gl()} in the environment"
        )
    return os.environ.setdefault("MUJOCO_GL", default_mujoco_gl())


def fast_mode() -> bool:
    """True when the fast-mode variable ``TSMASK_FAST`` is set to 1/true/yes (CI sets it)."""
    value = os.environ.get(FAST_MODE_ENV, "").strip().lower()
    if value in ("", "0", "false", "no"):
        return False
    if value in ("1", "true", "yes"):
        return True
    raise ValueError(f"{FAST_MODE_ENV}={value!r}: expected 1/true/yes or 0/false/no")


def seed_everything(seed: int) -> torch.Generator:
    """Seed Python, NumPy and torch; return a ``torch.Generator`` seeded with ``seed``."""
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


def code_version() -> str:
    """``tsmask_lite`` version plus the git commit of the checkout when there is one (for checkpoints)."""
    import subprocess
    from pathlib import Path

    from tsmask_lite import __version__
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                                capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    return f"{__version__}+{commit}"


@contextlib.contextmanager
def layers_op_by_op():
    """Run ``nn.TransformerEncoderLayer`` without PyTorch's fused inference fast path inside the block
    (restored after it), so each of a layer's operations is a separate aten call: one a profiler or an
    exporter sees, where the fast path runs about 20 of them inside one."""
    enabled = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        yield
    finally:
        torch.backends.mha.set_fastpath_enabled(enabled)
