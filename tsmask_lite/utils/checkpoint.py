"""Checkpoints as safetensors weights plus JSON metadata: no pickle, atomic writes, clear errors.

``safetensors`` stores tensors only, so loading a checkpoint cannot run arbitrary code (a
``torch.load`` of a pickle can). The metadata (configs, vocabulary, the command that made it) is a
JSON string in the file's header. Writes go to a temporary file in the same folder, then
``os.replace``, so an interrupted save never leaves a half-written checkpoint behind. The header
also holds a SHA-256 of the tensors (names, dtypes, shapes and bytes), checked on load, so bytes
changed inside a tensor are an error rather than a policy that silently acts on garbage.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from tsmask_lite.utils.atomic import atomic_path

_META_KEY = "tsmask_lite"
_DIGEST_KEY = "tsmask_lite.tensors_sha256"


def tensors_digest(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 over every tensor's name, dtype, shape and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        tensor = tensors[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def save_checkpoint(path: str | Path, state_dict: dict[str, torch.Tensor], metadata: dict[str, Any]) -> Path:
    """Write ``state_dict`` and JSON-serialisable ``metadata`` to ``path`` atomically."""
    path = Path(path)
    tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    header = {_META_KEY: json.dumps(metadata, sort_keys=True), _DIGEST_KEY: tensors_digest(tensors)}
    with atomic_path(path) as tmp:
        save_file(tensors, tmp, metadata=header)
    return path


def load_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read (state_dict, metadata); a missing, truncated, altered or foreign file is an error naming it.

    Files written before the header carried a tensor hash load unchecked."""
    path = Path(path)
    if path.is_dir():
        raise FileNotFoundError(f"checkpoint {path} is a folder; give the .safetensors file in it "
                                f"(for a training run: {path / 'policy.safetensors'})")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        tensors = load_file(path)
        with safe_open(path, framework="pt") as f:
            header = f.metadata() or {}
    except (SafetensorError, OSError, ValueError) as exc:
        raise ValueError(f"checkpoint {path} is corrupt or not a safetensors file: {exc}") from exc
    if _META_KEY not in header:
        raise ValueError(f"checkpoint {path} has no tsmask_lite metadata (not written by save_checkpoint?)")
    try:
        metadata = json.loads(header[_META_KEY])
    except json.JSONDecodeError as exc:
        raise ValueError(f"checkpoint {path} has unreadable metadata: {exc}") from exc
    if _DIGEST_KEY in header and tensors_digest(tensors) != header[_DIGEST_KEY]:
        raise ValueError(f"checkpoint {path} is corrupt: its tensors do not match the SHA-256 in its header "
                         "(bytes were changed after it was saved); restore it or train again")
    return tensors, metadata
