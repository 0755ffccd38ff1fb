"""``python -m tsmask_lite.collect``: run the scripted experts on the LIBERO-mini tasks.

``--expert-check --episodes-per-task N --seed S --json PATH`` runs every task's expert on N layouts
(seeds S, S+1, ...) without saving anything and writes
``{"tasks": {"suite/task": {"success_rate": ..., "episodes": N, "mean_steps": ...}}, ...}``.
Writing demonstration datasets is not built yet (issue 4, part 3).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from tqdm.auto import tqdm

from tsmask_lite.runtime import configure_rendering


def _write_json_atomic(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
    os.replace(tmp, path)


def expert_check(tasks: list[str], episodes: int, seed: int) -> dict:
    """Success rate and mean episode length of each task's expert over ``episodes`` seeds."""
    from tsmask_lite.envs import make
    from tsmask_lite.envs.experts import run_expert

    results = {}
    start = time.perf_counter()
    for name in tasks:
        env = make(name, seed=seed)
        outcomes = [run_expert(env, seed + k) for k in tqdm(range(episodes), desc=name, leave=False)]
        results[name] = {"success_rate": sum(ok for ok, _ in outcomes) / episodes, "episodes": episodes,
                         "mean_steps": sum(n for _, n in outcomes) / episodes,
                         "failed_seeds": [seed + k for k, (ok, _) in enumerate(outcomes) if not ok]}
    return {"tasks": results, "seed": seed, "seconds": round(time.perf_counter() - start, 1),
            "command": "python -m tsmask_lite.collect " + " ".join(sys.argv[1:])}


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.collect", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--expert-check", action="store_true", required=True,
                        help="run the experts without saving (the only mode built so far)")
    parser.add_argument("--episodes-per-task", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tasks", nargs="*", default=None, help="task names (default: all)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    if args.episodes_per_task < 1:
        parser.error("--episodes-per-task must be positive")
    configure_rendering()
    from tsmask_lite.envs import list_tasks
    tasks = args.tasks or list_tasks()
    unknown = [t for t in tasks if t not in list_tasks()]
    if unknown:
        parser.error(f"unknown task(s) {unknown}; valid tasks: {', '.join(list_tasks())}")
    results = expert_check(tasks, args.episodes_per_task, args.seed)
    for name, r in results["tasks"].items():
        print(f"{name:>42}: success {r['success_rate']:.2f} over {r['episodes']} episodes, {r['mean_steps']:.0f} steps")
    if args.json:
        _write_json_atomic(args.json, results)


if __name__ == "__main__":
    main()
