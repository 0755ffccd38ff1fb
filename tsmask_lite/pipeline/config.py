"""The training recipe as nested dataclasses: data, model, loss, optimiser and decoding.

A ``TrainConfig`` is everything that defines a run of ``python -m tsmask_lite.train``. It is saved
in the run folder and in the checkpoint's header, and read from a JSON file in ``configs/``: the
shipped policy's recipe is ``configs/policy.json`` (its ``"train"`` section; its ``"collect"``
section holds the arguments of the demonstration collection it trains on).

Every leaf field is one command-line flag named after it (``--lr``, ``--width``, ``--execute``),
except ``data.path``, whose flag is ``--data``. Leaf names are unique across the groups, so a flat
dict (the form older run folders used) maps back onto the nesting without ambiguity.

The model sizes have one home: their defaults are read from ``VLMConfig`` and ``ExpertConfig``
(the method's own configs) instead of being repeated here. The course-scale additions, which a
bare ``VLMConfig`` / ``ExpertConfig`` leaves off (those are the paper's method), are switched on
here: the AQ read-out and AQ summary in ``ModelConfig`` and the auxiliary L1 regression in
``LossConfig`` (docs/design.md, "Deviations from the paper").
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tsmask_lite.action_expert import ExpertConfig
from tsmask_lite.baselines import HEADS as BASELINE_HEADS
from tsmask_lite.utils.recipe import load_recipe
from tsmask_lite.vlm import VLMConfig

HEADS = ("tsmask", *BASELINE_HEADS)
MASK_SCHEMES = ("2d", "1d", "1d_matched")


def _plain(kind: str, value: Any) -> Any:
    """``value`` as the plain Python type the field declares (``np.int64(8)`` for an ``int`` field is
    8), so configs from NumPy code validate and serialise to JSON; other values pass unchanged."""
    if kind == "int" and isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    if kind == "float" and isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    return value


def _default_of(cls: type, name: str) -> Any:
    """The default of ``cls``'s dataclass field ``name`` (so a default lives in one place)."""
    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


@dataclass
class DataConfig:
    """Which demonstrations, how they are sampled, augmented and held out."""

    path: str = field(default="data/cache/demos", metadata={"flag": "data"})
    tasks: str = ""                   # comma-separated task names to train on (empty: every task)
    task_weights: str = ""            # "task=w,...": sample that task's windows w times as often (others 1)
    second_stage_weight: float = 1.0  # long tasks: windows from the first release to the next grasp, this often
    augment_shift: int = 4            # random shift of up to this many pixels (pad and crop)
    val_episodes_per_task: int = 2    # the first N episodes of each task are held out
    val_windows: int = 512


@dataclass
class ModelConfig:
    """The architecture: lite VLM and action expert (or a baseline head) sizes and switches."""

    head: str = "tsmask"              # "tsmask", or a baseline head: "autoregressive" or "regression"
    T: int = _default_of(ExpertConfig, "T")
    width: int = _default_of(VLMConfig, "width")
    num_layers: int = _default_of(VLMConfig, "num_layers")
    num_heads: int = _default_of(VLMConfig, "num_heads")
    channels: int = _default_of(VLMConfig, "channels")
    image_grid: int = _default_of(VLMConfig, "image_grid")
    num_action_queries: int = _default_of(VLMConfig, "num_action_queries")
    film: bool = _default_of(VLMConfig, "film")
    keypoints: bool = _default_of(VLMConfig, "keypoints")
    pooling: str = _default_of(VLMConfig, "pooling")
    aq_readout: bool = True           # course-scale: the Action Queries start from a read-out of the vision tokens
    conv_norm: bool = _default_of(VLMConfig, "conv_norm")
    separate_encoders: bool = _default_of(VLMConfig, "separate_encoders")
    layer_aligned: bool = _default_of(ExpertConfig, "layer_aligned")
    aq_summary: bool = True           # course-scale: every action token gets a read-out of the AQ stream
    binary_dims: str = ""             # regression head: on/off command dimensions, "3" (LIBERO-mini's suction)
    backbone: str = "lite"            # "lite" (trained from scratch) or "hf:PATH", a Hugging Face causal LM
    lm_trainable_layers: int = 0      # with "hf:...": the LM's last layers trained (0: the LM stays frozen)
    release_count: bool = False       # the proprioception also carries the gripper releases so far (not the paper)


@dataclass
class LossConfig:
    """The paper's loss, L = (L_mask + lam L_unroll) / (1 + lam), and the course's additions."""

    mask_scheme: str = "2d"           # "2d", "1d" (same r) or "1d_matched" (same masked fraction)
    lam: float = 0.5                  # weight of the step-unroll loss
    bin_sigma: float = 1.5            # > 0: Gaussian neighbour-bin targets (not in the paper; 0 = plain CE)
    label_smoothing: float = 0.0
    aux_weight: float = 1.0           # > 0: auxiliary L1 regression of the chunk from the AQ stream
    unroll_fill_at_least_one: bool = False   # the unroll pass back-fills >= 1 token when |M| >= 2 (not the paper)


@dataclass
class OptimConfig:
    """AdamW with linear warm-up and cosine decay."""

    steps: int = 6000
    batch_size: int = 64
    lr: float = 1e-3
    warmup_steps: int = 300
    min_lr_ratio: float = 0.05        # cosine decays to lr * min_lr_ratio
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    ema_decay: float = 0.0            # > 0: validate and save an EMA of the weights (weight_average.py)


@dataclass
class DecodingConfig:
    """ReMask decoding written into the checkpoint: I iterations, actions executed per chunk,
    sampling temperature (or greedy). Validation during training always decodes greedily, so
    these settings never change the trained weights; they may be chosen after training."""

    num_iters: int = 8
    execute: int = 4
    temperature: float = 1.0
    greedy: bool = False


GROUPS = {"data": DataConfig, "model": ModelConfig, "loss": LossConfig, "optim": OptimConfig,
          "decoding": DecodingConfig}


@dataclass
class TrainConfig:
    """Everything that defines a training run (JSON-serialisable; saved with the policy)."""

    out: str = "runs/policy"
    seed: int = 0
    threads: int = 0                  # torch threads; 0 keeps torch's default
    log_every: int = 50
    eval_every: int = 1000
    checkpoint_every: int = 500
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    decoding: DecodingConfig = field(default_factory=DecodingConfig)

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.loss.mask_scheme not in MASK_SCHEMES:
            raise ValueError(f"mask_scheme must be 2d, 1d or 1d_matched, got {self.loss.mask_scheme!r}")
        counts = {"steps": self.optim.steps, "batch_size": self.optim.batch_size, "log_every": self.log_every,
                  "checkpoint_every": self.checkpoint_every, "eval_every": self.eval_every,
                  "num_iters": self.decoding.num_iters, "val_windows": self.data.val_windows}
        for name, value in counts.items():
            if value < 1:
                raise ValueError(f"{name} must be at least 1, got {value}")
        for name, value in (("augment_shift", self.data.augment_shift),
                            ("val_episodes_per_task", self.data.val_episodes_per_task)):
            if value < 0:
                raise ValueError(f"{name} must be at least 0, got {value}")
        numbers = {"lam": self.loss.lam, "lr": self.optim.lr, "bin_sigma": self.loss.bin_sigma,
                   "grad_clip": self.optim.grad_clip, "weight_decay": self.optim.weight_decay,
                   "min_lr_ratio": self.optim.min_lr_ratio, "aux_weight": self.loss.aux_weight,
                   "label_smoothing": self.loss.label_smoothing, "temperature": self.decoding.temperature,
                   "ema_decay": self.optim.ema_decay}
        for name, value in numbers.items():
            if not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value}")
        if not 0 <= self.optim.ema_decay < 1:
            raise ValueError(f"ema_decay must lie in [0, 1) (0: no average), got {self.optim.ema_decay}")
        if self.loss.lam < 0 or self.optim.lr <= 0 or self.loss.bin_sigma < 0 or self.optim.grad_clip <= 0:
            raise ValueError("need lam >= 0, lr > 0, bin_sigma >= 0 and grad_clip > 0")
        if not 1 <= self.decoding.execute <= self.model.T:
            raise ValueError(f"execute must lie in [1, T = {self.model.T}], got {self.decoding.execute}")
        if not self.decoding.temperature > 0:
            raise ValueError(f"temperature must be positive, got {self.decoding.temperature}")
        if self.model.backbone != "lite" and not (self.model.backbone.startswith("hf:") and len(self.model.backbone) > 3):
            raise ValueError(f"backbone must be 'lite' or 'hf:PATH' (a Hugging Face causal LM), got {self.model.backbone!r}")
        if self.model.backbone != "lite" and self.model.separate_encoders:
            raise ValueError("separate_encoders belongs to the lite VLM; the hf: backbone shares one image encoder")
        if self.model.backbone != "lite" and self.model.head != "tsmask":
            raise ValueError("a Hugging Face backbone is wired to the TS-Mask expert only")
        if self.model.backbone != "lite" and self.model.aq_readout:
            raise ValueError("aq_readout belongs to the lite VLM; give --aq-readout false with a Hugging Face backbone")
        if self.model.lm_trainable_layers < 0:
            raise ValueError(f"lm_trainable_layers must be at least 0, got {self.model.lm_trainable_layers}")
        if self.model.head not in HEADS:
            raise ValueError(f"head must be one of {', '.join(HEADS)}, got {self.model.head!r}")
        parse_task_weights(self.data.task_weights)
        if not (math.isfinite(self.data.second_stage_weight) and self.data.second_stage_weight > 0):
            raise ValueError(f"second_stage_weight must be a positive number, got {self.data.second_stage_weight}")
        if parse_dims(self.model.binary_dims) and self.model.head != "regression":
            raise ValueError(f"binary_dims belong to the regression head, not the {self.model.head} head")
        if self.model.head != "tsmask" and (self.loss.aux_weight > 0 or self.model.aq_summary):
            raise ValueError(f"aux_weight and aq_summary belong to the TS-Mask expert, not the {self.model.head} head")

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (the form of ``config.json`` and of ``configs/*.json``)."""
        return asdict(self)

    def flat(self) -> dict[str, Any]:
        """{flag name: value}, one entry per leaf field."""
        nested = self.to_dict()
        return {flag: nested[name] if group is None else nested[group][name]
                for flag, (group, name) in leaf_owners().items()}

    def override(self, **flags: Any) -> TrainConfig:
        """A copy with some fields replaced, by flag name: ``config.override(steps=800, lam=0.0)``."""
        return TrainConfig.from_dict({**self.flat(), **flags})

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """Defaults overridden by ``values``: nested groups (``{"optim": {"lr": ...}}``) or flat flag
        names (``{"lr": ...}``, ``{"data": "path"}``); an unknown name is an error naming it."""
        top: dict[str, Any] = {}
        groups: dict[str, dict[str, Any]] = {name: {} for name in GROUPS}
        owner = leaf_owners()
        for key, value in values.items():
            if key in GROUPS and isinstance(value, dict):
                known = {f.name for f in dataclasses.fields(GROUPS[key])}
                unknown = set(value) - known
                if unknown:
                    raise ValueError(f"unknown {key} config field(s) {sorted(unknown)}")
                groups[key].update(value)
            elif key in owner:
                group, name = owner[key]
                (groups[group] if group else top)[name] = value
            else:
                raise ValueError(f"unknown config field {key!r}")
        kinds = {f.name: f.type for f in dataclasses.fields(cls)}
        top = {k: _plain(kinds[k], v) for k, v in top.items()}
        for name, group in groups.items():
            kinds = {f.name: f.type for f in dataclasses.fields(GROUPS[name])}
            groups[name] = {k: _plain(kinds[k], v) for k, v in group.items()}
        return cls(**top, **{name: GROUPS[name](**groups[name]) for name in GROUPS})


def parse_dims(text: str) -> tuple[int, ...]:
    """``"3"`` or ``"2,3"`` as action dimensions; anything but comma-separated integers is an error naming it."""
    parts = [part.strip() for part in text.split(",") if part.strip()]
    if not all(part.isdigit() for part in parts):
        raise ValueError(f"binary_dims must be comma-separated action dimensions such as '3', got {text!r}")
    return tuple(int(part) for part in parts)


def parse_task_weights(text: str) -> dict[str, float]:
    """``"goal/blue_on_red=2,long/x=1.5"`` as ``{task: weight}``; a malformed entry is an error naming it."""
    weights = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        try:
            weight = float(value)
        except ValueError:
            weight = float("nan")
        if not sep or not name or not math.isfinite(weight) or weight <= 0:
            raise ValueError(f"task_weights entry {item!r} is not task=positive-number")
        weights[name] = weight
    return weights


def leaf_owners() -> dict[str, tuple[str | None, str]]:
    """Flag name -> (group, or None for a top-level field; field name). Flag names are unique, and
    are the keys of the flat form (``TrainConfig.flat``)."""
    owners: dict[str, tuple[str | None, str]] = {}
    for f in dataclasses.fields(TrainConfig):
        if f.name not in GROUPS:
            owners[f.name] = (None, f.name)
    for group, cls in GROUPS.items():
        for f in dataclasses.fields(cls):
            flag = f.metadata.get("flag", f.name)
            if flag in owners:
                raise RuntimeError(f"two config fields share the flag name {flag!r}")
            owners[flag] = (group, f.name)
    return owners


def train_config_from_file(path: str | Path) -> TrainConfig:
    """The ``TrainConfig`` of a recipe file (its ``"train"`` section if it has one)."""
    recipe = load_recipe(path)
    try:
        return TrainConfig.from_dict(recipe.get("train", recipe))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"config file {path}: {exc}") from exc
