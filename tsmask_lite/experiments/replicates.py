"""``python -m tsmask_lite.experiments.replicates``: how much a recipe's success varies with its seed.

One recipe trained with several seeds, each run evaluated with the validation, weak-task and Table I
commands (RESULTS.md, "How the numbers are made"). A spec file names, per run, its recipe, seed and
the ``evaluate`` JSONs and training log it produced, the rule that chooses the shipped run (stated
before the runs) and the targets. This command reads them and writes one JSON: per run its average
and long success on Table I with their Wilson intervals, the validation episodes solved ("of 170"),
the long-suite stage confusions (``evaluate.stage_confusion``; None for an evaluation older than
that diagnosis), the training minutes and seconds per step from its log (hosts differ: compare
those as ratios only), and its Table I layouts paired with the shipped run's
(``evaluate.paired_comparison``); then the spread over the replicate runs, how many meet each
target (``targets_met`` stays false while a run is missing) and the run the rule chooses. It
evaluates nothing itself; a run whose files are missing is listed under ``missing`` and left out,
so the table can be made while runs go on.

    python -m tsmask_lite.experiments.replicates --config configs/experiments/replicates.json \\
        --json data/results/replicates.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from tsmask_lite.envs import list_tasks
from tsmask_lite.experiments.choose_decoding import solved_of_validation
from tsmask_lite.pipeline.evaluate import paired_comparison
from tsmask_lite.pipeline.train import read_log
from tsmask_lite.utils.atomic import require_writable, write_json_atomic

RUN_FILES = ("validation", "weak_tasks", "table1", "train_log")
RUN_FIELDS = ("name", "recipe", "seed", "replicate", *RUN_FILES)


def load_spec(path: str | Path) -> dict:
    """A replicates spec, checked: its recipe, rule, shipped run, targets and runs (each with every
    field of ``RUN_FIELDS``, names unique, the shipped run one of them)."""
    spec = json.loads(Path(path).read_text())
    for key in ("recipe", "rule", "shipped", "targets", "runs"):
        if key not in spec:
            raise ValueError(f"{path}: the spec has no '{key}'")
    names = [run.get("name") for run in spec["runs"]]
    for run in spec["runs"]:
        absent = [f for f in RUN_FIELDS if f not in run]
        if absent:
            raise ValueError(f"{path}: run {run.get('name')!r} has no {', '.join(absent)}")
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: run names repeat: {names}")
    if spec["shipped"] not in names:
        raise ValueError(f"{path}: the shipped run {spec['shipped']!r} is not one of the runs {names}")
    return spec


def run_row(run: dict, root: Path) -> dict:
    """One run's row from its files (paths relative to ``root``)."""
    files = {key: json.loads((root / run[key]).read_text()) for key in ("validation", "weak_tasks", "table1")}
    table1, log = files["table1"], read_log(root / run["train_log"])
    if table1["episodes_per_task"] != 50 or table1["seed"] != 0:
        raise ValueError(f"{run['table1']}: not the Table I command (seed {table1['seed']}, "
                         f"{table1['episodes_per_task']} episodes per task; Table I is seed 0, 50)")
    solved, of = solved_of_validation(files["validation"], files["weak_tasks"])
    timed = [r for r in log if "elapsed_s" in r]
    steps, seconds = timed[-1]["step"], timed[-1]["elapsed_s"]
    # evaluations written before the diagnoses measured the distance to earlier goals cannot tell: None
    confusions = (sum(table1["stage_confusions"][t] for t in list_tasks("long"))
                  if "stage_confusions" in table1 else None)
    return {"name": run["name"], "recipe": run["recipe"], "seed": run["seed"], "replicate": run["replicate"],
            "average_success": table1["average_success"], "average_interval": list(table1["intervals"]["average"]),
            "long_success": table1["suites"]["long"], "long_interval": list(table1["intervals"]["long"]),
            "validation_solved": solved, "validation_of": of, "long_stage_confusions": confusions,
            "train_steps": steps, "train_minutes": round(seconds / 60, 1),
            "seconds_per_step": round(seconds / steps, 3), **{key: run[key] for key in RUN_FILES}}


def replicates(spec: dict, root: Path) -> dict:
    """The replicates table of ``spec`` (see the module docstring)."""
    rows, missing = [], []
    for run in spec["runs"]:
        absent = [run[key] for key in RUN_FILES if not (root / run[key]).exists()]
        if absent:
            missing.append({"name": run["name"], "files": absent})
        else:
            rows.append(run_row(run, root))
    shipped = next((r for r in rows if r["name"] == spec["shipped"]), None)
    if shipped is None:
        raise ValueError(f"the shipped run {spec['shipped']!r} has no files: nothing to pair with")
    shipped_table1 = json.loads((root / shipped["table1"]).read_text())
    for row in rows:
        if row is not shipped:
            row["paired_with_shipped"] = paired_comparison(json.loads((root / row["table1"]).read_text()),
                                                           shipped_table1)
    seeds = [r for r in rows if r["replicate"]]
    targets = spec["targets"]
    summary = {key: {"median": float(np.median([r[key] for r in seeds])), "min": min(r[key] for r in seeds),
                     "max": max(r[key] for r in seeds)} for key in ("average_success", "long_success")}
    summary["runs_meeting_long"] = sum(r["long_success"] >= targets["long_success"] for r in seeds)
    summary["runs_meeting_average"] = sum(r["average_success"] >= targets["average_success"] for r in seeds)
    summary["targets_met"] = (not missing and summary["runs_meeting_long"] >= targets["long_runs"]
                              and summary["runs_meeting_average"] == len(seeds))
    best = max(r["validation_solved"] for r in seeds)
    chosen = shipped if shipped["validation_solved"] == best else next(r for r in seeds if r["validation_solved"] == best)
    return {"recipe": spec["recipe"], "rule": spec["rule"], "targets": targets, "replicates": len(seeds),
            "runs": rows, "missing": missing, "summary": summary, "chosen": chosen["name"]}


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.experiments.replicates", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, required=True, help="the replicates spec")
    parser.add_argument("--root", type=Path, default=Path("."), help="the folder the spec's paths start from")
    parser.add_argument("--json", type=Path, required=True)
    args = parser.parse_args(argv)
    require_writable(parser, [args.json])
    try:
        result = replicates(load_spec(args.config), args.root)
    except (OSError, ValueError, KeyError) as error:
        sys.exit(f"replicates: {error}")
    result["command"] = "python -m tsmask_lite.experiments.replicates " + " ".join(argv or sys.argv[1:])
    write_json_atomic(args.json, result)
    for row in result["runs"]:
        print(f"{row['name']:>16}: Table I {100 * row['average_success']:.1f}%, long {100 * row['long_success']:.1f}%, "
              f"validation {row['validation_solved']} of {row['validation_of']}")
    summary = result["summary"]
    print(f"long >= target in {summary['runs_meeting_long']} of {result['replicates']}, average >= target in "
          f"{summary['runs_meeting_average']}; chosen by the rule: {result['chosen']}")
    for run in result["missing"]:
        print(f"missing: {run['name']} ({', '.join(run['files'])})")


if __name__ == "__main__":
    main()
