"""Demonstration datasets: episode files, their validation, and training windows (T x D chunks).

An episode file (``.npz``, no pickled objects) holds ``front`` and ``wrist`` (n, H, W, 3) uint8,
``proprio`` (n, P), ``actions`` (n, D) float32, ``qpos`` (n, nq) (the physics state, for exact
replay in the viewer), ``instruction``, ``task``, ``success`` and ``seed``.
``manifest.json`` beside the ``episodes/`` folder gives the schema version and the normalisation
statistics. A training window at step t is the observation at t and the next T actions,
normalised to [-1, 1]; past the episode end the chunk is padded (with the last action) and
``valid`` marks which steps are real, so the loss can ignore the padding (the paper's T = 8).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import torch

from tsmask_lite.instruction import WordTokenizer
from tsmask_lite.tokenizer import ActionNormalizer, UniformActionTokenizer

SCHEMA_VERSION = 1
EPISODE_KEYS = ("front", "wrist", "proprio", "actions", "qpos", "instruction", "task", "success", "seed")


def load_episode(path: str | Path) -> dict[str, np.ndarray]:
    """Read and check one episode file; a corrupt, truncated or incomplete file is an error naming it."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"episode file {path} is corrupt or truncated: {exc}") from exc
    missing = [k for k in EPISODE_KEYS if k not in data]
    if missing:
        raise ValueError(f"episode file {path} lacks {missing}")
    n = len(data["actions"])
    if n == 0 or any(len(data[k]) != n for k in ("front", "wrist", "proprio", "qpos")):
        raise ValueError(f"episode file {path}: images, proprio and actions disagree in length or are empty")
    if data["front"].dtype != np.uint8 or data["front"].ndim != 4:
        raise ValueError(f"episode file {path}: images must be uint8 (n, H, W, 3)")
    if not np.isfinite(data["actions"]).all() or not np.isfinite(data["proprio"]).all():
        raise ValueError(f"episode file {path} holds NaN or inf actions or proprioception")
    return data


class DemonstrationDataset(torch.utils.data.Dataset):
    """Training windows over every step of every episode listed in ``root/manifest.json``.

    Item: ``front``, ``wrist`` (3, H, W) uint8; ``instruction_ids``, ``instruction_padding``;
    ``proprio`` (P,) float; ``actions`` (T, D) normalised to [-1, 1]; ``tokens`` (T, D) int64;
    ``valid`` (T,) bool, False on padding past the episode end.
    """

    def __init__(self, root: str | Path, T: int = 8, only_successful: bool = True) -> None:
        self.root, self.T = Path(root), T
        manifest_path = self.root / "manifest.json"
        try:
            self.manifest = json.loads(manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"dataset manifest {manifest_path} is missing or unreadable: {exc}") from exc
        if self.manifest.get("schema_version") != SCHEMA_VERSION:
            raise ValueError(f"{manifest_path}: schema version {self.manifest.get('schema_version')}, "
                             f"this code reads {SCHEMA_VERSION}")
        self.normalizer = ActionNormalizer.from_dict(self.manifest["normalizer"])
        self.words = WordTokenizer.from_texts(self.manifest["instructions"])
        self.tokenizer = UniformActionTokenizer(256)
        entries = [e for e in self.manifest["episodes"] if e["success"] or not only_successful]
        self.episodes = [load_episode(self.root / e["file"]) for e in entries]
        self.index = [(i, t) for i, ep in enumerate(self.episodes) for t in range(len(ep["actions"]))]
        self._ids = {}

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        episode, t = self.index[item]
        ep = self.episodes[episode]
        n = len(ep["actions"])
        steps = np.arange(t, t + self.T)
        valid = steps < n
        chunk = self.normalizer.normalize(ep["actions"][np.minimum(steps, n - 1)].astype(np.float32))
        instruction = str(ep["instruction"])
        if instruction not in self._ids:
            self._ids[instruction] = self.words.encode([instruction])
        ids, pad = self._ids[instruction]
        return {
            "front": torch.from_numpy(ep["front"][t].transpose(2, 0, 1).copy()),
            "wrist": torch.from_numpy(ep["wrist"][t].transpose(2, 0, 1).copy()),
            "instruction_ids": ids[0], "instruction_padding": pad[0],
            "proprio": torch.from_numpy(ep["proprio"][t].astype(np.float32)),
            "actions": torch.from_numpy(chunk), "tokens": torch.from_numpy(self.tokenizer.encode(chunk)),
            "valid": torch.from_numpy(valid),
        }

    def chunks_crossing_end(self) -> float:
        """Share of windows whose T actions run past the episode end (and are padded)."""
        return float(np.mean([t + self.T > len(self.episodes[e]["actions"]) for e, t in self.index]))
