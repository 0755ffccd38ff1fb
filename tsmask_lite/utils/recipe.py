"""Recipe files: the JSON files in ``configs/`` that say how every shipped artifact was made.

A recipe is one JSON object with a section per command: ``"collect"`` (the arguments of
``python -m tsmask_lite.collect``), ``"train"`` (a ``TrainConfig``, see ``config.py``), ``"toy"``
(the arguments of ``python -m tsmask_lite.course.toy_task``). Each command's ``--config FILE`` reads its
own section; flags given on the command line still win.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def load_recipe(path: str | Path) -> dict[str, Any]:
    """The JSON object in ``path``; a missing file, bad JSON or a non-object is an error naming it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {path} does not exist")
    try:
        recipe = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"config file {path} is not valid JSON: {exc}") from exc
    if not isinstance(recipe, dict):
        raise ValueError(f"config file {path} must hold a JSON object, got {type(recipe).__name__}")
    return recipe


def parse_with_recipe(parser: argparse.ArgumentParser, argv: list[str] | None, section: str) -> argparse.Namespace:
    """Parse ``argv``; when it names ``--config FILE``, that file's ``section`` gives the defaults
    (flags given still win). The parser must define ``--config``. Unknown fields are an error."""
    args = parser.parse_args(argv)
    if args.config is None:
        return args
    try:
        values = load_recipe(args.config).get(section)
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    if not isinstance(values, dict):
        parser.error(f"{args.config} has no {section!r} section")
    unknown = set(values) - set(vars(args))
    if unknown:
        parser.error(f"{args.config}: unknown {section} field(s) {sorted(unknown)}")
    paths = {a.dest for a in parser._actions if a.type is Path}
    parser.set_defaults(**{k: Path(v) if k in paths else v for k, v in values.items()})
    return parser.parse_args(argv)
