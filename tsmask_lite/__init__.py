"""tsmask_lite: the library behind the TS-Mask VLA course.

The layout shows the method. Top-level modules are the paper's concepts, bottom of the import
graph first: ``tokenizer`` (uniform action tokens), ``masking`` (1D and 2D temporal-spatial
masks), ``instruction`` (word tokenizer), ``bridge`` (RoPE, Bridge Attention), ``vlm`` (the lite
VLM and the backbone interface), ``decoding`` (ReMask), ``losses``, ``action_expert`` (the discrete
diffusion action expert), ``model`` (backbone + expert), ``baselines`` (autoregressive and
regression heads), ``heads`` (the interface they share) and ``hf_backbone`` (a Hugging Face LM as
the VLM). Around them: ``envs`` (LIBERO-mini in dm-control), ``pipeline`` (config, demonstrations,
policy, training, evaluation, 3D viewer), ``course`` (notebook helpers), ``experiments`` (leaves:
ablations, benchmark, probes) and ``utils``. ``collect``, ``train``, ``evaluate`` and ``bench`` at
the top level only start those commands: ``python -m tsmask_lite.train``.

Importing the package sets ``MUJOCO_GL`` to this operating system's back-end (unless it is set, or
mujoco is already imported): MuJoCo reads it once, at its own import, so every command and notebook
renders offscreen whichever module it imports first.
"""

import sys as _sys

__version__ = "0.1.0"

if "mujoco" not in _sys.modules:
    from tsmask_lite.utils.runtime import configure_rendering as _configure_rendering

    _configure_rendering()

# The notebooks in order: (file stem, what it teaches). Notebook 00 draws this as the course map.
COURSE_MAP = [
    ("00_welcome", "set-up check, the big picture"),
    ("01_action_tokenizer", "uniform action tokens"),
    ("02_masking_1d_vs_2d", "1D vs 2D masking"),
    ("03_bridge_attention", "VLM + Bridge Attention"),
    ("04_remask_inference", "ReMask decoding, losses"),
    ("05_dm_control_tasks", "LIBERO-mini tasks, viewer"),
    ("06_train_policy", "train the policy"),
    ("07_evaluate_and_view", "evaluate, 3D rollouts"),
    ("08_dm_control_own_tasks", "dm_control's Jaco-arm tasks"),
    ("09_decoding_at_scale", "decoding speed at scale"),
]
