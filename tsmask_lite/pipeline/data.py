"""Demonstration datasets: episode files, their validation, and training windows (T x D chunks).

An episode file (``.npz``, no pickled objects) holds one (n, H, W, 3) uint8 array per camera,
named in ``cameras`` (LIBERO-mini: ``front`` and ``wrist``; the ``dmc`` tasks: ``front``; a file
without ``cameras`` has LIBERO-mini's two), ``proprio`` (n, P), ``actions`` (n, D) float32,
``qpos`` (n, nq) (the physics state, for exact replay in the viewer), ``instruction``, ``task``,
``success`` and ``seed``. ``manifest.json`` beside the ``episodes/`` folder gives the schema
version, the cameras and the normalisation statistics. A training window at step t is the observation at t and the next T actions,
normalised to [-1, 1]; past the episode end the chunk is padded (with the last action) and
``valid`` marks which steps are real, so the loss can ignore the padding (the paper's T = 8).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from tsmask_lite.instruction import InstructionTable, WordTokenizer
from tsmask_lite.tokenizer import ActionNormalizer, UniformActionTokenizer

SCHEMA_VERSION = 1
EPISODE_KEYS = ("proprio", "actions", "qpos", "instruction", "task", "success", "seed")
DEFAULT_CAMERAS = ("front", "wrist")          # files and manifests written before cameras were recorded


def episode_cameras(episode: Mapping[str, np.ndarray]) -> tuple[str, ...]:
    """The camera names of a loaded episode (its ``cameras`` entry, LIBERO-mini's two if none)."""
    return tuple(str(c) for c in episode["cameras"]) if "cameras" in episode else DEFAULT_CAMERAS


def load_episode(path: str | Path) -> dict[str, np.ndarray]:
    """Read and check one episode file; a corrupt, truncated or incomplete file is an error naming it."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not an episode file; give the .npz files in it")
    if not path.exists():
        raise FileNotFoundError(f"episode file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"episode file {path} is corrupt or truncated: {exc}") from exc
    cameras = episode_cameras(data)
    missing = [k for k in (*cameras, *EPISODE_KEYS) if k not in data]
    if missing:
        raise ValueError(f"episode file {path} lacks {missing}")
    n = len(data["actions"])
    if n == 0 or any(len(data[k]) != n for k in (*cameras, "proprio", "qpos")):
        raise ValueError(f"episode file {path}: images, proprio and actions disagree in length or are empty")
    if any(data[c].dtype != np.uint8 or data[c].ndim != 4 or data[c].shape[-1] != 3 for c in cameras):
        raise ValueError(f"episode file {path}: images must be uint8 (n, H, W, 3)")
    if not np.isfinite(data["actions"]).all() or not np.isfinite(data["proprio"]).all():
        raise ValueError(f"episode file {path} holds NaN or inf actions or proprioception")
    return data


def gripper_releases(actions: np.ndarray) -> np.ndarray:
    """The steps s of an episode's actions (n, D) at which the gripper command (the last dimension:
    LIBERO-mini's suction, the dm_control hand's fingers; on when positive) goes from on at s - 1 to
    off at s."""
    on = np.asarray(actions)[:, -1] > 0
    return np.flatnonzero(on[:-1] & ~on[1:]) + 1


def release_counts(actions: np.ndarray) -> np.ndarray:
    """For every frame t of an episode, the gripper releases among the actions executed before it
    (a_0 ... a_{t-1}): what ``ChunkController`` counts while the policy runs."""
    counts = np.zeros(len(actions), dtype=np.float32)
    for s in gripper_releases(actions):
        counts[s + 1:] += 1
    return counts


def manifest_fingerprint(manifest: dict) -> str:
    """SHA-256 of a dataset manifest without its ``command``: it changes when the episodes, their
    settings or the normaliser change, not when the same data are collected by another command line."""
    content = {k: v for k, v in manifest.items() if k != "command"}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


class DemonstrationDataset(torch.utils.data.Dataset):
    """Training windows over every step of every episode listed in ``root/manifest.json``.

    Item: one (3, H, W) uint8 image per camera in ``cameras``; ``instruction_ids``, ``instruction_padding``;
    ``proprio`` (P,) float; ``actions`` (T, D) normalised to [-1, 1]; ``tokens`` (T, D) int64;
    ``valid`` (T,) bool, False on padding past the episode end. With ``release_count``, ``proprio``
    ends with one more value: the frame's ``release_counts`` (the gripper releases so far, a memory
    of the episode's stage that one frame does not show). ``batch(indices)`` gathers many
    windows at once (the training loop's fast path); ``select(entry)`` keeps a subset of the
    manifest's episodes (for example a held-out validation split).
    """

    def __init__(self, root: str | Path, T: int = 8, only_successful: bool = True,
                 select: Callable[[dict], bool] | None = None, release_count: bool = False) -> None:
        self.root, self.T, self.release_count = Path(root), T, release_count
        manifest_path = self.root / "manifest.json"
        try:
            self.manifest = json.loads(manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"dataset manifest {manifest_path} is missing or unreadable: {exc}") from exc
        if self.manifest.get("schema_version") != SCHEMA_VERSION:
            raise ValueError(f"{manifest_path}: schema version {self.manifest.get('schema_version')}, "
                             f"this code reads {SCHEMA_VERSION}")
        missing = [k for k in ("normalizer", "instructions", "episodes") if k not in self.manifest]
        if missing:
            raise ValueError(f"{manifest_path} lacks {missing}: it was not written by a finished collect run; "
                             f"run python -m tsmask_lite.collect --out {self.root} again to rewrite it")
        self.fingerprint = manifest_fingerprint(self.manifest)
        self.normalizer = ActionNormalizer.from_dict(self.manifest["normalizer"])
        self.words = WordTokenizer.from_texts(self.manifest["instructions"])
        self.tokenizer = UniformActionTokenizer(256)
        self.entries = [e for e in self.manifest["episodes"]
                        if (e["success"] or not only_successful) and (select is None or select(e))]
        if not self.entries:
            raise ValueError(f"{manifest_path}: no episodes left after filtering")
        self.cameras = tuple(self.manifest.get("cameras", DEFAULT_CAMERAS))
        self.episodes = [load_episode(self.root / e["file"]) for e in self.entries]
        for entry, ep in zip(self.entries, self.episodes):
            if episode_cameras(ep) != self.cameras:
                raise ValueError(f"{self.root / entry['file']} has cameras {episode_cameras(ep)}, "
                                 f"the manifest says {self.cameras}")
        lengths = np.array([len(ep["actions"]) for ep in self.episodes])
        self.episode_of = np.repeat(np.arange(len(lengths)), lengths)
        self.firsts = firsts = np.cumsum(lengths) - lengths                  # first frame of each episode
        self.start = np.repeat(firsts, lengths)                              # first frame of each frame's episode
        self.end = self.start + lengths[self.episode_of]                     # one past its last frame
        self.frames = {}
        for key in (*self.cameras, "proprio"):            # one key at a time, so that the episodes' own copy
            column = np.concatenate([ep[key] for ep in self.episodes])    # is freed before the next is made
            if key == "proprio" and release_count:
                counts = np.concatenate([release_counts(ep["actions"]) for ep in self.episodes])
                column = np.concatenate([column, counts[:, None]], axis=1)
            self.frames[key] = column
            for ep, first, n in zip(self.episodes, firsts, lengths):
                ep[key] = column[first:first + n]          # views: one copy of the images in memory
        self.actions = self.normalizer.normalize(
            np.concatenate([ep["actions"] for ep in self.episodes]).astype(np.float32)).astype(np.float32)
        ids, pad = self.words.encode([str(ep["instruction"]) for ep in self.episodes])
        self.instruction_ids, self.instruction_padding = ids, pad

    def use_instruction_tokenizer(self, words: WordTokenizer | InstructionTable) -> None:
        """Encode the instructions with ``words`` instead of the manifest's word vocabulary (a
        pretrained backbone reads its own tokenizer's ids)."""
        self.words = words
        self.instruction_ids, self.instruction_padding = words.encode([str(ep["instruction"]) for ep in self.episodes])

    def __len__(self) -> int:
        return len(self.actions)

    def batch(self, indices: np.ndarray | Sequence[int]) -> dict[str, torch.Tensor]:
        """The windows at frame ``indices`` stacked into one batch (keys as for one item, batched)."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= len(self))):
            raise IndexError(f"window indices must be a 1-D array in [0, {len(self)})")
        steps = idx[:, None] + np.arange(self.T)[None, :]
        valid = steps < self.end[idx, None]
        chunk = self.actions[np.minimum(steps, self.end[idx, None] - 1)]
        episode = torch.from_numpy(self.episode_of[idx])
        images = {k: torch.from_numpy(self.frames[k][idx]).permute(0, 3, 1, 2).contiguous() for k in self.cameras}
        return {**images, "instruction_ids": self.instruction_ids[episode],
                "instruction_padding": self.instruction_padding[episode],
                "proprio": torch.from_numpy(self.frames["proprio"][idx].astype(np.float32)),
                "actions": torch.from_numpy(chunk), "tokens": torch.from_numpy(self.tokenizer.encode(chunk)),
                "valid": torch.from_numpy(valid)}

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.batch([item]).items()}

    def second_stage_approach(self) -> np.ndarray:
        """True at the frames of each two-stage (``long/``) episode from its first release (``releases``)
        to the next grasp: where the policy must see in the scene that the first stage is done and
        turn to the second cube."""
        approach = np.zeros(len(self), dtype=bool)
        for entry, episode, first in zip(self.entries, self.episodes, self.firsts):
            if not entry["task"].startswith("long/"):
                continue
            on = episode["actions"][:, -1] > 0
            releases = gripper_releases(episode["actions"])
            if releases.size:
                grasps = np.flatnonzero(on[releases[0]:])
                end = releases[0] + (grasps[0] if grasps.size else len(on) - releases[0])
                approach[first + releases[0]:first + end] = True
        return approach

    def window_weights(self, task_weights: Mapping[str, float], second_stage_weight: float = 1.0) -> np.ndarray:
        """Sampling weight of every window: its task's weight in ``task_weights`` (1 for a task not
        named there), times ``second_stage_weight`` for a window starting in ``second_stage_approach``;
        a name that is not one of this dataset's tasks is an error."""
        tasks = [e["task"] for e in self.entries]
        unknown = sorted(set(task_weights) - set(tasks))
        if unknown:
            raise ValueError(f"task_weights names tasks this dataset does not hold: {unknown}")
        bad = {k: w for k, w in task_weights.items() if not (np.isfinite(w) and w > 0)}
        if bad:
            raise ValueError(f"task weights must be positive numbers, got {bad}")
        if not (np.isfinite(second_stage_weight) and second_stage_weight > 0):
            raise ValueError(f"second_stage_weight must be a positive number, got {second_stage_weight}")
        per_episode = np.array([task_weights.get(t, 1.0) for t in tasks], dtype=np.float64)
        weights = per_episode[self.episode_of]
        return weights * np.where(self.second_stage_approach(), second_stage_weight, 1.0) \
            if second_stage_weight != 1 else weights

    def proprio_statistics(self, floor: float = 1e-3) -> tuple[list[float], list[float]]:
        """Per-dimension mean and standard deviation (at least ``floor``) of the proprioception,
        for the lite VLM's ``ProprioEncoder``."""
        proprio = self.frames["proprio"].astype(np.float64)
        return proprio.mean(0).tolist(), np.maximum(proprio.std(0), floor).tolist()

    def chunks_crossing_end(self) -> float:
        """Share of windows whose T actions run past the episode end (and are padded)."""
        return float(np.mean(np.arange(len(self)) + self.T > self.end))
