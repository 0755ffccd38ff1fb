"""Atomic file writes: write to a temporary file in the target's folder, then ``os.replace`` it.

An interrupted write (a killed process, a full disk) never leaves a half-written checkpoint,
episode, manifest or HTML page behind: the target either keeps its old content or gets the new one.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def atomic_path(path: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on a clean exit it replaces ``path`` (mode 0644),
    on an exception it is removed. ``suffix`` helps writers that append an extension (numpy's .npz)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def check_writable(path: str | Path, folder: bool = False) -> Path:
    """Fail now, not after the work, if ``path`` cannot be written: a parent that is a file, a file
    where a folder is wanted (or the reverse), or no permission. Creates the missing parent folders
    (and ``path`` itself when ``folder``); raises ``ValueError`` naming the path and the problem."""
    path = Path(path)
    if folder and path.exists() and not path.is_dir():
        raise ValueError(f"output folder {path} is a file")
    if not folder and path.is_dir():
        raise ValueError(f"output file {path} is a folder")
    target = path if folder else path.parent
    try:
        target.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=target, prefix=".write-check.")
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from exc
    return path


def require_writable(parser: argparse.ArgumentParser, files: Iterable[str | Path | None] = (),
                     folders: Iterable[str | Path | None] = ()) -> None:
    """``check_writable`` for a command's outputs before its work (``None`` entries are skipped); a
    problem ends the command through ``parser.error`` with the path named."""
    try:
        for path, folder in [(f, False) for f in files] + [(f, True) for f in folders]:
            if path is not None:
                check_writable(path, folder)
    except ValueError as exc:
        parser.error(str(exc))


def write_json_atomic(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1))
    return Path(path)


def save_npz_atomic(path: str | Path, arrays: dict) -> Path:
    """Write ``arrays`` as a compressed ``.npz`` (no pickled objects) to ``path`` atomically."""
    import numpy as np

    with atomic_path(path, suffix=".tmp.npz") as tmp:
        np.savez_compressed(tmp, **arrays)
    return Path(path)
