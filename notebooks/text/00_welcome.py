# ---
# jupyter:
#   jupytext:
#     formats: ipynb,text//py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 00 · Welcome to tsmask_lite
#
# This course teaches, step by step and on a laptop CPU, the method of the paper
# **"TS-Mask VLA: 2D Temporal-Spatial Masking for Vision-Language-Action Model with Effective Bridging"**.
# By the end you will have trained a small policy that reads an instruction, looks through two cameras,
# and moves a robot in a dm-control tabletop, and you will watch its rollouts in 3D in the browser.
#
# **In this notebook you will learn**
# 1. whether your machine is ready: the libraries, the CPU threads torch uses, and an offscreen MuJoCo render;
# 2. the big picture of the paper's architecture (its Fig. 1, "Overview of TS-Mask VLA");
# 3. the map of the course, and how its *fast mode* works.
#
# **Time:** about 14 s in full, 11 s in fast mode. **Needs:** nothing; start here.
#
# Where this sits in the paper: the whole Method section. The paper's one-sentence summary is
# > "The framework consists of three core components: (1) a VLM backbone that encodes visual observations and
# > text instructions [...]; (2) a Discrete Diffusion Action Expert that generates discrete action tokens [...];
# > and (3) a temporal–spatial masking module that applies 2D masking over discretized action tokens."

# %%
# Setup: the rendering back-end must be chosen before mujoco is imported.
import os
import platform
import time

from tsmask_lite.utils.runtime import FAST_MODE_ENV, configure_rendering, fast_mode, seed_everything

MUJOCO_GL = configure_rendering()      # egl on Linux, glfw on macOS, unless you set MUJOCO_GL yourself
FAST = fast_mode()                     # True when TSMASK_FAST=1 (CI sets it): smaller loops, same steps
generator = seed_everything(0)

import dm_control
import matplotlib
import matplotlib.pyplot as plt
import mujoco
import numpy as np
import torch

import tsmask_lite
from tsmask_lite import COURSE_MAP
from tsmask_lite.course import viz

print(f"MUJOCO_GL={MUJOCO_GL}  fast mode={FAST}")

# %% [markdown]
# ## Step 1 · The libraries
#
# The course stands on a few well-kept libraries: **torch** (the model), **mujoco** and **dm-control** (physics
# and the task suite), **viser** (the 3D viewer in the browser), **matplotlib** (every figure) and
# **opencv-python-headless** (image and video handling). The set-up command installs torch at the version the
# course is tested with (on Linux PyPI serves its CUDA build; README, Troubleshooting, shows how to take the small
# CPU wheel instead).

# %%
import cv2
import viser

versions = {
    "python": platform.python_version(), "torch": torch.__version__, "mujoco": mujoco.__version__,
    "dm_control": getattr(dm_control, "__version__", "installed"), "viser": viser.__version__,
    "matplotlib": matplotlib.__version__, "opencv": cv2.__version__, "numpy": np.__version__,
    "tsmask_lite": tsmask_lite.__version__,
}
for name, version in versions.items():
    print(f"{name:>12}  {version}")
assert tuple(int(v) for v in platform.python_version_tuple()[:2]) >= (3, 10), "the course needs Python 3.10+"
assert int(torch.__version__.split(".")[0]) >= 2

# %% [markdown]
# ## Step 2 · CPU threads
#
# Everything in the course runs on the CPU. torch parallelises one operation over several threads; by
# default it uses one thread per physical core. Later notebooks quote timings "on one thread" and "on all
# threads", so it is worth knowing what you have.

# %%
threads, cores = torch.get_num_threads(), os.cpu_count()
x = torch.randn(512, 512)
start = time.perf_counter()
for _ in range(20):
    x @ x
matmul_ms = (time.perf_counter() - start) / 20 * 1e3
print(f"torch uses {threads} thread(s) on {cores} logical core(s); a 512x512 matmul takes {matmul_ms:.2f} ms")
print("CUDA available:", torch.cuda.is_available(), "(not needed: the course is sized for a CPU)")
assert 1 <= threads <= max(cores, 1)

# %% [markdown]
# ## Step 3 · An offscreen render with dm_control
#
# MuJoCo renders without a window through the OpenGL back-end named by `MUJOCO_GL`: `egl` on Linux (also on
# a server with no display), `glfw` on macOS. The setup cell chose it for you *before* mujoco was imported,
# because mujoco reads the variable only once.
#
# Software rendering spends most of its time on the shadow map. The task suite of notebook 05 therefore
# renders with shadows, reflections and multi-sampling off; here we turn off the first two on a classic
# dm_control scene and see what that saves.

# %%
from dm_control import suite

env = suite.load("cartpole", "swingup", task_kwargs={"random": 0})
env.reset()
physics = env.physics
frames = 5 if FAST else 30


def frames_per_second(n):
    start = time.perf_counter()
    for _ in range(n):
        image = physics.render(height=120, width=160, camera_id=0)
    return n / (time.perf_counter() - start), image


fps_default, image_default = frames_per_second(frames)
physics.model.light_castshadow[:] = 0          # what the course's tasks do (in their MJCF)
physics.model.mat_reflectance[:] = 0
fps_plain, image_plain = frames_per_second(frames)

fig, axes = plt.subplots(1, 2, figsize=(7, 2.8))
for ax, img, title in zip(axes, (image_default, image_plain),
                          (f"default: {fps_default:.0f} frames/s", f"shadows and reflections off: {fps_plain:.0f} frames/s")):
    ax.imshow(img)
    ax.set_title(title, fontsize=9)
    ax.set_axis_off()
fig.suptitle(f"dm_control cartpole, rendered offscreen with MUJOCO_GL={MUJOCO_GL}", fontsize=10)
plt.show()

assert image_plain.shape == (120, 160, 3) and image_plain.dtype == np.uint8
assert image_plain.std() > 5, "the render is blank: check MUJOCO_GL (see README, Troubleshooting)"

# %% [markdown]
# ## Step 4 · The big picture
#
# The paper's Fig. 1 in one drawing. Two camera images (a third-view "front" camera and a wrist camera), the
# instruction, the robot's state and a set of learnable **Action Query** tokens enter a VLM of L transformer
# layers. The hidden
# states of *every* layer, $\mathbf{H}=\{H^{(l)}\}_{l=1}^{L}$, condition a **Discrete Diffusion Action Expert**
# whose block $l$ reads VLM layer $l$ ("layer-aligned conditioning") through **Bridge Attention**. The expert
# works on a $T \times D$ grid of action tokens ($T$ time steps, $D$ action dimensions), some of them
# `[MASK]`; during training the mask is the paper's **temporal-spatial 2D mask**, at inference a **ReMask**
# loop starts from an all-masked grid and fills it in a few parallel passes. That is *discrete diffusion*: the
# noise is replacing tokens by `[MASK]`, and the expert learns to undo it. ReMask fills every masked token,
# masks the least confident again, and repeats, I times in all (notebook 04). $D$ is 7 in the paper's LIBERO
# (and notebooks 02-03), 4 on the course's own tasks (notebooks 05-07), 9 on dm_control's Jaco arm (08).

# %%
fig, ax = plt.subplots(figsize=(11, 4.8))
viz.draw_architecture(ax, num_layers=3)
plt.show()
assert sum("expert block" in t.get_text() for t in ax.texts) == 3, "one expert block per VLM layer"

# %% [markdown]
# ## Step 5 · The course map
#
# Each notebook teaches one part and has a few modules of the `tsmask_lite` library behind it: the notebooks
# import the library and explain it; they never copy its code. Every step ends with a figure or a table and an
# `assert` that checks the claim just made.
#
# The library's layout (README, "Layout"): the method sits at the top level of `tsmask_lite/` (tokenizer,
# masking, instruction, vlm, bridge, action_expert, decoding, losses, model, heads and baselines, hf_backbone);
# `envs/` is LIBERO-mini in dm-control; `pipeline/` collects, trains, evaluates and views (config, data, collect,
# policy, train, evaluate, viewer); `course/` holds the notebooks' helpers (viz, exercises and their solutions,
# synthetic, toy_task, vq_baseline, the JupyterLab launcher); `experiments/` the ablations, bench, probes and
# other measurements; `utils/` atomic writes, checkpoints, recipe files and runtime set-up. Paths below are
# relative to `tsmask_lite/`.
#
# | notebook | library | paper section |
# |---|---|---|
# | 00 welcome | `utils/runtime.py`, `course/viz.py` | Method, Overview |
# | 01 action tokenizer | `tokenizer.py`, `course/synthetic.py`, `course/vq_baseline.py` | Uniform Quantized Action Tokenization |
# | 02 masking, 1D vs 2D | `masking.py` | Temporal-spatial 2D Token Masking |
# | 03 Bridge Attention | `vlm.py`, `instruction.py`, `bridge.py`, `action_expert.py`, `model.py` | Multimodal VLM encoding, Bridge Attention Block, Discrete Diffusion Action Expert |
# | 04 ReMask inference | `losses.py`, `decoding.py`, `course/toy_task.py` | Training and Inference |
# | 05 dm-control tasks | `envs/`, `pipeline/collect.py`, `pipeline/data.py`, `pipeline/viewer.py` | Experiment Setup (LIBERO, in miniature) |
# | 06 train a policy | `pipeline/config.py`, `pipeline/policy.py`, `pipeline/train.py` | Training and Inference |
# | 07 evaluate and view | `pipeline/evaluate.py`, `experiments/ablations.py`, `pipeline/viewer.py` | Experiments: Results and Analysis, Ablation Study |
# | 08 dm_control's own tasks | `envs/dmc.py`, `envs/__init__.py` | beyond the paper: a second benchmark |
# | 09 decoding at scale | `utils/cost_model.py`, `experiments/scales.py` | Training and Inference (the speed argument) |

# %%
fig, ax = plt.subplots(figsize=(12, 2.4))
viz.draw_course_map(COURSE_MAP, ax)
plt.show()

here = sorted(p[:-len(".ipynb")] for p in os.listdir(".") if p.endswith(".ipynb"))
print("notebooks present:", ", ".join(here))
assert "00_welcome" in here and all(name in dict(COURSE_MAP) for name in here)

# %% [markdown]
# ## Step 6 · Fast mode
#
# Training a policy takes minutes, not seconds. So that CI can execute every notebook on every change, the
# course has one switch: the environment variable **`TSMASK_FAST`**. With `TSMASK_FAST=1` loops, epochs,
# episodes and datasets shrink; no step is skipped, so every cell and every `assert` still runs. The test
# command (`make test`) sets it; `make course` does not, so you see the full-size results.
#
# Each notebook reads the switch once, in its setup cell, like this:

# %%
num_samples = 500 if FAST else 20_000
print(f"{FAST_MODE_ENV}={os.environ.get(FAST_MODE_ENV, '')!r} -> fast mode {FAST}: this notebook would use {num_samples} samples")
assert fast_mode() == FAST

# %% [markdown]
# ## Summary
#
# - Your environment imports everything the course needs and renders MuJoCo offscreen.
# - TS-Mask VLA = a VLM whose every layer conditions, layer by layer, a discrete diffusion action expert
#   (Bridge Attention), trained with temporal-spatial 2D masks and decoded with ReMask.
# - `TSMASK_FAST=1` shrinks the work, never the steps.
#
# **Next:** [01 · The action tokenizer](01_action_tokenizer.ipynb), how continuous robot actions become the
# $T \times D$ grid of tokens everything else works on.
