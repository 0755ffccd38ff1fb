"""tsmask_lite: the library behind the TS-Mask VLA course.

Modules, bottom of the import graph first: ``tokenizer`` (uniform action tokens), ``masking``
(1D and 2D temporal-spatial masks), ``instruction`` (word tokenizer), ``bridge`` (RoPE, Bridge
Attention), ``vlm`` (the lite VLM and the backbone interface), ``decoding`` (ReMask), ``losses``,
``expert`` (the discrete diffusion action expert), ``model`` (backbone + expert), ``toy_task``
(notebook 04), ``envs`` (LIBERO-mini in dm-control), ``data`` and ``collect`` (demonstrations),
``viewer`` (3D replays in viser), ``policy`` (observation to action chunk), ``train`` and
``evaluate`` (the command lines of notebooks 06-07), ``ablations``, ``baselines`` (autoregressive
and regression heads), ``bench`` (speed) and ``hf_backbone`` (a Hugging Face LM as the VLM); helpers: ``runtime`` (rendering back-end, fast mode, seeds),
``atomic``, ``checkpoint``, ``timing``, ``viz``, ``exercises``, ``synthetic``, ``vq_baseline``.
"""

__version__ = "0.1.0"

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
]
