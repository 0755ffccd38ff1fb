"""``python -m tsmask_lite.experiments.choose_decoding``: a checkpoint's decoding settings, chosen on validation.

Every setting of a grid (``--execute``, ``--decode``, ``--temperature``, ``--num-iters``; each left out
keeps the checkpoint's value) is evaluated on the validation layouts, never on Table I's: 10 layouts
of every trained task and 20 of each of the five weakest tasks, both at seed 1000 (RESULTS.md, "How
the numbers are made"). The weak-task set's first 10 layouts of a task are the validation set's, so a
setting's score is the number of distinct validation episodes it solves ("of 170" for LIBERO-mini's
12 tasks). The chosen setting has the highest score; a tie goes to the higher rate on the 10-layout
set, then to the earlier setting of the grid. Greedy decoding has no temperature, so it is run once.
Each setting's two evaluations are kept in ``--runs DIR``; a killed run resumes from them.
``--write-checkpoint OUT`` writes the checkpoint's weights with the chosen setting in its header.

    python -m tsmask_lite.experiments.choose_decoding --checkpoint CKPT --execute 1 2 4 \\
        --decode sample greedy --workers 2 --runs runs/choose --json OUT.json
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import sys
from pathlib import Path

from tsmask_lite.envs import list_tasks
from tsmask_lite.pipeline.evaluate import evaluate, evaluation_seed, trained_tasks
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.utils.atomic import require_writable, write_json_atomic
from tsmask_lite.utils.checkpoint import load_checkpoint, save_checkpoint

VALIDATION_SEED = 1000
VALIDATION_EPISODES = 10
WEAK_EPISODES = 20
WEAK_TASKS = ("goal/blue_on_red", "goal/green_on_blue", "long/red_in_bin_then_blue_on_plate",
              "long/green_on_plate_then_red_on_green", "long/blue_in_bin_then_green_on_red")


def settings_grid(header: dict, execute: list[int] | None = None, decode: list[str] | None = None,
                  temperature: list[float] | None = None, num_iters: list[int] | None = None) -> list[dict]:
    """Every combination of the given values (the checkpoint's ``header`` decoding where a list is
    None), greedy decoding once (without a temperature)."""
    lists = {"execute": execute or [header["execute"]], "num_iters": num_iters or [header["num_iters"]],
             "greedy": [d == "greedy" for d in decode] if decode else [header["greedy"]],
             "temperature": temperature or [header["temperature"]]}
    grid = []
    for values in itertools.product(*lists.values()):
        setting = dict(zip(lists, values))
        if setting["greedy"]:
            setting["temperature"] = lists["temperature"][0]
        if setting not in grid:
            grid.append(setting)
    return grid


def setting_name(setting: dict) -> str:
    """A file name for one setting."""
    decode = "greedy" if setting["greedy"] else f"temperature_{setting['temperature']:g}"
    return f"{decode}_execute_{setting['execute']}_iters_{setting['num_iters']}"


def solved_of_validation(validation: dict, weak: dict) -> tuple[int, int]:
    """(distinct validation episodes solved, their number): the weak-task set's episodes replace the
    10-layout set's for its tasks (the first 10 layouts of each are the same)."""
    all_tasks = list_tasks()
    solved = total = 0
    for task, failed in validation["failed_seeds"].items():
        if task in weak["failed_seeds"]:
            continue
        solved += validation["episodes_per_task"] - len(failed)
        total += validation["episodes_per_task"]
    for task, failed in weak["failed_seeds"].items():
        seeds = {evaluation_seed(weak["seed"], all_tasks.index(task), e) for e in range(weak["episodes_per_task"])}
        solved += len(seeds - set(failed))
        total += len(seeds)
    return solved, total


def choose(checkpoint: Path, grid: list[dict], runs: Path, workers: int = 1, progress: bool = True) -> dict:
    """Evaluate every setting of ``grid`` on the validation layouts (kept in ``runs``) and choose one."""
    digest = hashlib.sha256(Path(checkpoint).read_bytes()).hexdigest()
    tasks = trained_tasks(checkpoint)
    weak = [t for t in WEAK_TASKS if t in tasks]
    rows = []
    for setting in grid:
        kept = runs / f"{setting_name(setting)}.json"
        record = json.loads(kept.read_text()) if kept.exists() else None
        if record is None or record.get("checkpoint_sha256") != digest:
            record = {"checkpoint_sha256": digest, "setting": setting,
                      "validation": evaluate(checkpoint, tasks, VALIDATION_EPISODES, VALIDATION_SEED,
                                             parallel=10, workers=workers, decoding=setting, progress=progress)}
            record["weak_tasks"] = (evaluate(checkpoint, weak, WEAK_EPISODES, VALIDATION_SEED, parallel=10,
                                             workers=workers, decoding=setting, progress=progress) if weak else None)
            write_json_atomic(kept, record)
        validation, weak_run = record["validation"], record["weak_tasks"]
        solved, total = (solved_of_validation(validation, weak_run) if weak_run else
                         (round(validation["average_success"] * validation["episodes"]), validation["episodes"]))
        rows.append({"setting": setting, "validation": validation["average_success"],
                     "weak_tasks": weak_run["average_success"] if weak_run else None,
                     "solved": solved, "of": total, "file": str(kept)})
    best = max(range(len(rows)), key=lambda i: (rows[i]["solved"], rows[i]["validation"], -i))
    return {"checkpoint": str(checkpoint), "checkpoint_sha256": digest, "seed": VALIDATION_SEED,
            "rows": rows, "chosen": rows[best]["setting"]}


def write_chosen_decoding(choice: dict, out: Path) -> Path:
    """The chosen checkpoint's weights, with ``choice["chosen"]`` as its header's decoding, written to ``out``.

    Training reads no decoding setting but ``num_iters`` (the unrolled loss and greedy validation
    use it), so these are the weights a run of the same recipe with the chosen execute, temperature
    and sampling would write; the header keeps the setting it was trained with and the choice."""
    state, meta = load_checkpoint(choice["checkpoint"])
    if hashlib.sha256(Path(choice["checkpoint"]).read_bytes()).hexdigest() != choice["checkpoint_sha256"]:
        raise ValueError(f"checkpoint {choice['checkpoint']} changed since its decoding was chosen")
    trained_with, chosen = meta["decoding"], choice["chosen"]
    if chosen["num_iters"] != trained_with["num_iters"]:
        raise ValueError(f"num_iters {chosen['num_iters']} differs from the {trained_with['num_iters']} the "
                         "checkpoint was trained with (training reads it): train again with it instead")
    best = next(row for row in choice["rows"] if row["setting"] == chosen)
    meta["decoding"] = dict(chosen)
    meta["decoding_chosen_on_validation"] = {"trained_with": trained_with, "solved": best["solved"],
                                             "of": best["of"], "command": choice.get("command", "")}
    return save_checkpoint(out, state, meta)


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.experiments.choose_decoding", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--execute", type=int, nargs="+", default=None)
    parser.add_argument("--decode", choices=("sample", "greedy"), nargs="+", default=None)
    parser.add_argument("--temperature", type=float, nargs="+", default=None)
    parser.add_argument("--num-iters", type=int, nargs="+", default=None)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--runs", type=Path, required=True, help="keeps each setting's evaluations (resumes)")
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("--write-checkpoint", type=Path, default=None, metavar="OUT",
                        help="write the checkpoint with the chosen setting as its header's decoding")
    args = parser.parse_args(argv)
    require_writable(parser, [args.json, args.write_checkpoint], [args.runs])
    for flag in ("execute", "num_iters"):
        if any(v < 1 for v in getattr(args, flag) or []):
            parser.error(f"--{flag.replace('_', '-')} values must be at least 1")
    if any(not t > 0 for t in args.temperature or []):
        parser.error("--temperature values must be positive")
    from tsmask_lite.utils.runtime import configure_rendering
    configure_rendering()
    try:
        _, meta = TSMaskPolicy.load(args.checkpoint)
        grid = settings_grid(meta["decoding"], args.execute, args.decode, args.temperature, args.num_iters)
        result = choose(args.checkpoint, grid, args.runs, args.workers)
    except (ValueError, FileNotFoundError) as exc:
        parser.error(str(exc))
    result["command"] = "python -m tsmask_lite.experiments.choose_decoding " + " ".join(
        sys.argv[1:] if argv is None else argv)
    write_json_atomic(args.json, result)
    if args.write_checkpoint:
        try:
            print("written:", write_chosen_decoding(result, args.write_checkpoint))
        except ValueError as exc:
            parser.error(str(exc))
    for row in result["rows"]:
        print(f"{setting_name(row['setting']):>40}: {row['solved']} of {row['of']}")
    print("chosen:", result["chosen"])


if __name__ == "__main__":
    main()
