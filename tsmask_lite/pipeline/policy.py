r"""The TS-Mask policy: observation and instruction in, a T x D chunk of real actions out.

The pieces from the earlier notebooks joined into one controller (paper, Fig. "Overview"): the
lite VLM encodes the cameras (``front`` and ``wrist`` on LIBERO-mini), the instruction and the proprioception once per chunk; the
Discrete Diffusion Action Expert fills the T x D token grid in I ReMask iterations with the VLM's
per-layer task/AQ keys and values cached; the uniform tokenizer's bin centres and the dataset's
normaliser turn tokens back into actions, :math:`a = \mathrm{unnorm}(c_{q})`.

**Chunk execution.** The policy predicts T = 8 actions and executes the first ``execute`` of them
(default 4; the shipped checkpoint's header says 2) before predicting again: a receding horizon.
Executing all 8 reacts to nothing for 0.4 s of robot time; executing 1 costs a full decode per
control step. ``ChunkController`` holds the queue; notebook 07 and ``python -m tsmask_lite.evaluate
--execute K`` measure the choice.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tsmask_lite.action_expert import ActionExpert, ExpertConfig
from tsmask_lite.heads import action_model_from_header
from tsmask_lite.hf_backbone import HFCausalLMBackbone
from tsmask_lite.instruction import InstructionTable, WordTokenizer, instruction_tokenizer_from_dict
from tsmask_lite.model import TSMaskModel
from tsmask_lite.pipeline.onnx_decoding import OnnxReMask
from tsmask_lite.tokenizer import ActionNormalizer, UniformActionTokenizer
from tsmask_lite.utils.checkpoint import load_checkpoint, save_checkpoint
from tsmask_lite.utils.runtime import code_version
from tsmask_lite.vlm import LiteVLM, VLMConfig


def build_model(vlm: VLMConfig, expert: ExpertConfig) -> TSMaskModel:
    """A TS-Mask model (lite VLM + action expert) from its two configs."""
    return TSMaskModel(LiteVLM(vlm), ActionExpert(expert))


RUNTIMES = ("torch", "onnx")


class TSMaskPolicy:
    """A trained action model with its normaliser, vocabulary and decoding settings.

    ``predict(observations, instructions)`` returns real actions (B, T, D) as a float32 array; the
    VLM runs once per call (once per chunk). The model is a ``TSMaskModel`` or any other action
    head with the interface of ``heads.py`` (the autoregressive and regression baselines), saved,
    loaded and evaluated the same way.
    """

    def __init__(self, model: nn.Module, normalizer: ActionNormalizer, words: WordTokenizer | InstructionTable,
                 num_iters: int = 8, execute: int = 4, greedy: bool = False, temperature: float = 1.0,
                 runtime: str = "torch", release_count: bool = False) -> None:
        """``runtime="onnx"`` decodes through ONNX Runtime (``onnx_decoding.py``: the same tokens, faster;
        needs the ``onnx`` extra); it is how this process runs the model, not part of the checkpoint.
        ``release_count``: the model was trained with ``DemonstrationDataset(release_count=True)`` and
        reads each observation's ``releases`` (which ``ChunkController`` counts) after its ``proprio``."""
        T, D = model.T, model.D
        if runtime not in RUNTIMES:
            raise ValueError(f"runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
        if normalizer.dim != D:
            raise ValueError(f"normaliser has {normalizer.dim} dimensions, the model predicts D = {D}")
        if not 1 <= execute <= T:
            raise ValueError(f"execute must lie in [1, T = {T}], got {execute}")
        if num_iters < 1:
            raise ValueError(f"num_iters must be at least 1, got {num_iters}")
        self.model = model.eval()
        self.normalizer, self.words = normalizer, words
        self.tokenizer = UniformActionTokenizer(model.num_bins)
        self.num_iters, self.execute, self.greedy, self.temperature = num_iters, execute, greedy, temperature
        self.runtime, self.release_count = runtime, release_count
        self.onnx = OnnxReMask(model) if runtime == "onnx" else None

    @property
    def cameras(self) -> tuple[str, ...]:
        """The camera observations the policy reads."""
        return tuple(self.model.backbone.config.cameras)

    @property
    def image_size(self) -> int:
        """The side of the square camera images the policy reads."""
        return int(self.model.backbone.config.image_size)

    @property
    def T(self) -> int:
        """Chunk length."""
        return self.model.T

    def observation_batch(self, observations: Sequence[Mapping[str, np.ndarray]],
                          instructions: Sequence[str]) -> dict[str, torch.Tensor]:
        """Stack dm_control observations (the model's cameras, H x W x 3 uint8, and ``proprio``) and
        instructions into the VLM's input batch."""
        if len(observations) != len(instructions) or not observations:
            raise ValueError(f"give one instruction per observation (got {len(observations)} and {len(instructions)})")
        batch = {}
        for cam in self.cameras:
            if cam not in observations[0]:
                raise ValueError(f"the policy reads camera {cam!r}, the observation has {sorted(observations[0])}")
            # dm_control renders can have negative strides: copy before torch.from_numpy
            images = np.stack([np.ascontiguousarray(o[cam]) for o in observations])
            if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
                raise ValueError(f"observation {cam!r} must be uint8 (H, W, 3) images, got {images.dtype} "
                                 f"{images.shape[1:]}")
            batch[cam] = torch.from_numpy(images).permute(0, 3, 1, 2).contiguous()
        proprio = np.stack([np.asarray(o["proprio"], dtype=np.float32) for o in observations])
        if self.release_count:
            if any("releases" not in o for o in observations):
                raise ValueError("this policy reads the gripper releases so far: give each observation a "
                                 "'releases' count (ChunkController keeps it)")
            proprio = np.concatenate([proprio, [[o["releases"]] for o in observations]], axis=1, dtype=np.float32)
        if not np.isfinite(proprio).all():
            raise ValueError("observation 'proprio' contains NaN or inf")
        batch["proprio"] = torch.from_numpy(proprio)
        batch["instruction_ids"], batch["instruction_padding"] = self.words.encode(list(instructions))
        return batch

    @torch.inference_mode()
    def predict_tokens(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None,
                       return_history: bool = False, cached: bool = True, greedy: bool | None = None):
        """ReMask-decode token grids (B, T, D) for an observation batch (and the history if asked);
        ``greedy`` overrides the policy's setting for this call."""
        greedy = self.greedy if greedy is None else greedy
        if self.onnx is not None and cached and not return_history:
            return self.onnx.decode(dict(batch), self.num_iters, self.temperature, greedy, generator=generator)
        return self.model.decode(dict(batch), num_iters=self.num_iters, cached=cached, greedy=greedy,
                                 temperature=self.temperature, generator=generator, return_history=return_history)

    def tokens_to_actions(self, tokens: torch.Tensor) -> np.ndarray:
        """Token grids (B, T, D) to real actions: bin centres, then the inverse normalisation."""
        return self.normalizer.unnormalize(self.tokenizer.decode(tokens).numpy()).astype(np.float32)

    def predict(self, observations: Sequence[Mapping[str, np.ndarray]], instructions: Sequence[str],
                generator: torch.Generator | None = None) -> np.ndarray:
        """Real action chunks (B, T, D) for a list of observations and their instructions."""
        tokens = self.predict_tokens(self.observation_batch(observations, instructions), generator)
        return self.tokens_to_actions(tokens)

    def save(self, path: str | Path, training: Mapping[str, Any] | None = None) -> Path:
        """Write weights (safetensors) and a JSON header: configs, normaliser, vocabulary, decoding,
        code version and ``training`` information (config, steps, wall time)."""
        backbone = self.model.backbone
        metadata = {"kind": "tsmask_policy", "vlm": backbone.config.to_dict(), **self.model.header(),
                    **(backbone.header() if isinstance(backbone, HFCausalLMBackbone) else {}),
                    "normalizer": self.normalizer.to_dict(),
                    "words": self.words.to_dict(),
                    "decoding": {"num_iters": self.num_iters, "execute": self.execute, "greedy": self.greedy,
                                 "temperature": self.temperature},
                    **({"release_count": True} if self.release_count else {}),
                    "code_version": code_version(), "training": dict(training or {})}
        return save_checkpoint(path, self.model.state_dict(), metadata)

    @classmethod
    def load(cls, path: str | Path, **decoding: Any) -> tuple[TSMaskPolicy, dict]:
        """Rebuild a saved policy; keyword arguments override its decoding settings. Returns
        (policy, metadata)."""
        state, meta = load_checkpoint(path)
        if meta.get("kind") != "tsmask_policy":
            raise ValueError(f"checkpoint {path} is not a TS-Mask policy (kind {meta.get('kind')!r})")
        try:
            backbone = (HFCausalLMBackbone.from_header(meta) if meta.get("backbone") == "hf"
                        else LiteVLM(VLMConfig.from_dict(meta["vlm"])))
            model = action_model_from_header(backbone, meta)
            model.load_state_dict(state)
            words = instruction_tokenizer_from_dict(meta["words"])
            normalizer = ActionNormalizer.from_dict(meta["normalizer"])
        except (KeyError, TypeError, RuntimeError, ValueError) as exc:
            raise ValueError(f"checkpoint {path} does not match this code's TS-Mask policy: {exc}") from exc
        return cls(model, normalizer, words, release_count=bool(meta.get("release_count", False)),
                   **{**meta["decoding"], **decoding}), meta


class ChunkController:
    """Receding-horizon execution for a batch of environments: each keeps a queue of actions,
    refilled with the first ``policy.execute`` actions of a fresh chunk when it runs empty.

    ``act(observations, instructions)`` returns one action per environment (B, D); ``chunks``
    keeps the last full chunk predicted per environment (for drawing the predicted path);
    ``releases`` counts each environment's gripper releases (``data.gripper_releases``) among the
    actions it returned this episode, which a ``release_count`` policy reads.
    """

    def __init__(self, policy: TSMaskPolicy, batch: int, generator: torch.Generator | None = None) -> None:
        self.policy, self.generator = policy, generator
        self.queues: list[list[np.ndarray]] = [[] for _ in range(batch)]
        self.chunks: list[np.ndarray | None] = [None] * batch
        self.releases, self.gripper_on = [0] * batch, [False] * batch
        self.decodes = 0

    def reset(self, index: int) -> None:
        """Forget environment ``index``'s queue and releases (at the start of its episode)."""
        self.queues[index], self.chunks[index] = [], None
        self.releases[index], self.gripper_on[index] = 0, False

    def act(self, observations: Sequence[Mapping[str, np.ndarray]], instructions: Sequence[str],
            active: Sequence[bool] | None = None) -> np.ndarray:
        """One action per environment; only ``active`` ones (default all) are planned for."""
        active = [True] * len(self.queues) if active is None else list(active)
        need = [i for i, q in enumerate(self.queues) if active[i] and not q]
        if need:
            chunks = self.policy.predict([{**observations[i], "releases": self.releases[i]} for i in need],
                                         [instructions[i] for i in need], self.generator)
            self.decodes += 1
            for i, chunk in zip(need, chunks):
                self.chunks[i] = chunk
                self.queues[i] = list(chunk[:self.policy.execute])
        dim = self.policy.normalizer.dim
        actions = np.stack([self.queues[i].pop(0) if active[i] else np.zeros(dim, np.float32)
                            for i in range(len(self.queues))])
        for i in np.flatnonzero(active):
            on = bool(actions[i, -1] > 0)
            self.releases[i] += self.gripper_on[i] and not on
            self.gripper_on[i] = on
        return actions
