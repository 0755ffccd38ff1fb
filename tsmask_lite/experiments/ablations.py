"""``python -m tsmask_lite.experiments.ablations``: the paper's ablations at course scale (notebook 07).

``--table masks`` (Table III: 2D masks against 1D at the same r and 1D at a matched masked fraction),
``--table unroll`` (Table IV: lambda in {0, 0.5, 1}), ``--table bridge`` (layer-aligned against
last-layer-only conditioning, which the paper does not show) and ``--table targets`` (this course's
Gaussian neighbour-bin targets against the paper's plain one-hot cross-entropy) and ``--table recipe``
(levers for a steadier recipe against the base recipe: an EMA of the weights, decay 0.999; a
step-unroll pass that always back-fills at least one token; the long tasks' windows from the first
release to the next grasp sampled 3 times as often, ``DemonstrationDataset.second_stage_approach``; and
the gripper releases so far fed beside the proprioception, a memory of the stage, ``release_count``). The base recipe is
``TrainConfig``'s defaults, or the ``"train"`` section of ``--config FILE`` (for example
``configs/policy.json``), with ``--steps`` and ``--batch-size`` replacing its budget. Each variant is trained with the same
reduced budget (``--steps``, ``--batch-size``) for every ``--seeds`` value into
``--runs DIR/<run_name>`` (a killed run resumes; runs shared by two tables are trained once), then scored on the held-out
demonstration episodes (greedy ReMask: action MAE, exact tokens, tokens within 2 bins) and, with
``--episodes-per-task N``, by success in the environment. The JSON holds every run and, per
variant, the mean and a 95% t-interval over seeds, and (``paired``) each variant's per-seed difference
from the table's first variant with its 95% t-interval: runs with one seed share their data order,
initial weights and held-out windows, so the paired difference is the sharper comparison.

``--metric success`` scores the paper's way instead (Tables III and IV report success rates): each
variant of ``--table masks unroll bridge`` is trained for every seed, then evaluated in the environment
on ``--long-episodes`` layouts of each long task and ``--episodes`` of every other task, the same
layouts (``--eval-seed``) for every variant and seed. Seeds are taken in turn (every variant of seed 0,
then of seed 1, ...) and the JSON is rewritten after each run, so an interrupted sweep keeps complete
paired sets; a run's evaluation is kept in its folder and not repeated. The runs the ``--json`` file
(and any ``--reuse`` files) already finished at the same budget are taken from it, so a sweep resumed
in a fresh checkout, without ``runs/``, trains only what is missing. ``--only VARIANT ...`` trains just
those variants this time (the others are reported where a kept or earlier run has them): a sweep
resumed in the order that matters most.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tsmask_lite.pipeline.config import DataConfig, OptimConfig, TrainConfig, train_config_from_file
from tsmask_lite.pipeline.train import split_datasets, train, validation_metrics
from tsmask_lite.utils.atomic import require_writable, write_json_atomic

# table -> variant -> TrainConfig overrides (by flag name)
TABLES = {
    "masks": {"2d": {"mask_scheme": "2d"}, "1d": {"mask_scheme": "1d"}, "1d_matched": {"mask_scheme": "1d_matched"}},
    "unroll": {"lambda_0": {"lam": 0.0}, "lambda_0.5": {"lam": 0.5}, "lambda_1": {"lam": 1.0}},
    "bridge": {"layer_aligned": {"layer_aligned": True}, "last_layer": {"layer_aligned": False}},
    "targets": {"neighbour_bins": {"bin_sigma": 1.5}, "one_hot": {"bin_sigma": 0.0}},
    # levers for a steadier recipe, each against the base recipe as it is: an EMA of the weights, an unroll
    # pass that back-fills at least one token, the long tasks' turn to their second cube sampled 3x as often,
    # the gripper releases so far beside the proprioception
    "recipe": {"base": {}, "ema": {"ema_decay": 0.999}, "unroll_fill": {"unroll_fill_at_least_one": True},
               "second_stage": {"second_stage_weight": 3.0}, "release_count": {"release_count": True}},
}
# the reference variant of each table (the paper's method): closed-loop differences are taken from it
REFERENCE = {"masks": "2d", "unroll": "lambda_0.5", "bridge": "layer_aligned", "targets": "neighbour_bins",
             "recipe": "base"}
# two-sided 97.5% Student t quantiles by degrees of freedom (1..10)
_T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228]


def mean_interval(values: list[float]) -> dict:
    """Mean and 95% t-interval of a few runs (the interval is None for a single run)."""
    values = [float(v) for v in values]
    mean = float(np.mean(values))
    if len(values) < 2:
        return {"mean": mean, "interval": None, "n": len(values)}
    half = _T975[min(len(values) - 2, len(_T975) - 1)] * float(np.std(values, ddof=1)) / math.sqrt(len(values))
    return {"mean": mean, "interval": [mean - half, mean + half], "n": len(values)}


def paired_differences(table: dict, metric: str = "val_mae") -> dict:
    """Per variant after the first: ``metric`` minus the first variant's, seed by seed, and the mean
    and 95% t-interval of those differences (seeds missing from either variant are an error)."""
    variants = list(table["runs"])
    reference = {row["seed"]: row[metric] for row in table["runs"][variants[0]]}
    paired = {}
    for variant in variants[1:]:
        rows = {row["seed"]: row[metric] for row in table["runs"][variant]}
        if set(rows) != set(reference):
            raise ValueError(f"variant {variant!r} has seeds {sorted(rows)}, {variants[0]!r} has {sorted(reference)}")
        differences = [rows[seed] - reference[seed] for seed in sorted(reference)]
        paired[variant] = {"minus": variants[0], "differences": differences, **mean_interval(differences)}
    return paired


def run_name(config: TrainConfig) -> str:
    """Folder name of a run, from the switches the tables vary (so Table III's 2D run, Table IV's
    lambda = 0.5 run, the bridge table's layer-aligned run and the recipe table's base run are one and
    the same); the recipe levers are named only when they are on."""
    bridge = "aligned" if config.model.layer_aligned else "lastlayer"
    levers = (f"_ema{config.optim.ema_decay:g}" if config.optim.ema_decay else "") + \
             ("_fill" if config.loss.unroll_fill_at_least_one else "") + \
             (f"_stage{config.data.second_stage_weight:g}" if config.data.second_stage_weight != 1 else "") + \
             ("_releases" if config.model.release_count else "")
    return (f"{config.loss.mask_scheme}_lam{config.loss.lam:g}_{bridge}_sigma{config.loss.bin_sigma:g}{levers}"
            f"_seed{config.seed}")


def run_table(table: str, base: TrainConfig, seeds: list[int], runs: Path, episodes_per_task: int = 0,
              workers: int = 1) -> dict:
    """Train and score every variant of ``table`` for every seed; returns the results dict."""
    if table not in TABLES:
        raise ValueError(f"unknown table {table!r}; expected one of {sorted(TABLES)}")
    train_set, val_set = split_datasets(base)
    results: dict = {"table": table, "base_config": base.to_dict(), "seeds": seeds, "runs": {}, "variants": {},
                     "scored_on": "held-out episodes" if val_set is not None else "training episodes (no hold-out)"}
    val_set = val_set or train_set
    for variant, overrides in TABLES[table].items():
        rows = []
        for seed in seeds:
            config = base.override(**overrides, seed=seed)
            config = config.override(out=str(runs / run_name(config)))
            policy = train(config, command=f"ablations {table} {variant} seed {seed}")
            row = {"seed": seed, **validation_metrics(policy, val_set, base.data.val_windows, seed=0)}
            if episodes_per_task:
                from tsmask_lite.envs import SUITES, list_tasks
                from tsmask_lite.pipeline.evaluate import evaluate

                tasks = [t for s in SUITES for t in list_tasks(s)]
                summary = evaluate(Path(config.out) / "policy.safetensors", tasks, episodes_per_task, seed=seed,
                                   workers=workers, progress=False)
                row.update(average_success=summary["average_success"], suites=summary["suites"])
            rows.append(row)
        results["runs"][variant] = rows
        keys = [k for k in rows[0] if k not in ("seed", "suites", "val_mae_per_dim")]
        results["variants"][variant] = {k: mean_interval([r[k] for r in rows]) for k in keys}
        if episodes_per_task:
            for suite in rows[0]["suites"]:
                results["variants"][variant][suite] = mean_interval([r["suites"][suite] for r in rows])
    results["paired"] = paired_differences(results)
    return results


def closed_loop_evaluation(checkpoint: Path, eval_seed: int, long_episodes: int, episodes: int,
                           workers: int = 1) -> dict:
    """Success of one checkpoint on ``long_episodes`` layouts of each long task and ``episodes`` of
    every other task (layouts of ``evaluate --seed eval_seed``): the average over the twelve task
    rates, the per-suite rates, the failed layout seeds (for pairing) and the long-suite failures
    with their diagnoses (``long_stage_confusions`` counts the stage confusions among them)."""
    from tsmask_lite.envs import SUITES, list_tasks
    from tsmask_lite.pipeline.evaluate import evaluate

    rows, failed, failures = {}, {}, {}
    for count, suites in ((long_episodes, ["long"]), (episodes, [s for s in SUITES if s != "long"])):
        tasks = [t for s in suites for t in list_tasks(s)]
        summary = evaluate(checkpoint, tasks, count, seed=eval_seed, workers=workers, parallel=10, progress=False)
        rows.update(summary["tasks"])
        failed.update(summary["failed_seeds"])
        failures.update({t: summary["failures"][t] for t in tasks if t in list_tasks("long")})
    suites = {s: float(np.mean([rows[t] for t in list_tasks(s)])) for s in SUITES}
    return {"average_success": float(np.mean(list(rows.values()))), "long_success": suites["long"],
            "suites": suites, "tasks": rows, "failed_seeds": failed, "long_failures": failures}


def long_stage_confusions(result: dict) -> int:
    """Long-suite failures of one evaluation that are stage confusions (``evaluate.stage_confusion``)."""
    from tsmask_lite.pipeline.evaluate import stage_confusion

    return sum(stage_confusion(f) for task_failures in result["long_failures"].values() for f in task_failures)


KEPT_EVALUATION = "closed_loop_eval.json"


def _kept_evaluation(out: Path, eval_settings: dict) -> dict | None:
    """The evaluation kept in run folder ``out`` at ``eval_settings``, or None (none kept, other
    settings, or kept before the failures' diagnoses were recorded: evaluated again)."""
    kept = out / KEPT_EVALUATION
    if not kept.exists():
        return None
    record = json.loads(kept.read_text())
    if record.get("settings") == eval_settings and "long_failures" in record["result"]:
        return record["result"]
    return None


def _closed_loop_row(config: TrainConfig, eval_settings: dict, workers: int) -> dict:
    """Train ``config`` (resuming its run) and evaluate it, reusing an evaluation kept in its folder;
    returns the run's scores (average and long success, long stage confusions)."""
    out = Path(config.out)
    result = _kept_evaluation(out, eval_settings)
    if result is None:
        train(config, progress=False, command=f"ablations --metric success {out.name}")
        result = closed_loop_evaluation(out / "policy.safetensors", workers=workers, **eval_settings)
        write_json_atomic(out / KEPT_EVALUATION, {"settings": eval_settings, "result": result})
    return _scores(result)


def _scores(result: dict) -> dict:
    """A closed-loop evaluation's average and long success and long stage confusions."""
    return {"average_success": result["average_success"], "long_success": result["long_success"],
            "long_stage_confusions": long_stage_confusions(result)}


def scores_of_earlier_sweeps(paths: list[Path], budget: dict) -> dict[str, dict]:
    """Run name -> scores, for every run that the sweep JSONs at ``paths`` finished at ``budget``
    (the same steps, data, recipe and evaluation layouts): a sweep resumed on a machine without its
    run folders does not train those runs again. A JSON at another budget contributes nothing."""
    scores: dict[str, dict] = {}
    for path in paths:
        if not Path(path).exists():
            continue
        earlier = json.loads(Path(path).read_text())
        if earlier.get("budget") != budget:
            continue
        for row in earlier["variants"].values():
            for i, name in enumerate(row["runs"]):
                scores[name] = {k: row[k][i] for k in ("average_success", "long_success", "long_stage_confusions")}
    return scores


def closed_loop_tables(tables: list[str], base: TrainConfig, seeds: list[int], runs: Path, eval_settings: dict,
                       workers: int = 1, on_run: Callable[[dict], None] | None = None,
                       earlier: dict[str, dict] | None = None, only: set[str] | None = None) -> dict:
    """Every variant of ``tables`` trained for every seed and evaluated by success (``closed_loop_evaluation``);
    a run shared by two tables (Table III's 2D, Table IV's lambda 0.5, the layer-aligned bridge) is
    trained and evaluated once. Runs named in ``earlier`` (``scores_of_earlier_sweeps``; listed in
    ``reused``) and runs with an evaluation kept in their folder are counted first, neither trained
    nor evaluated; the others are then trained in turn (every variant of the first seed, then of the
    next), or, with ``only``, just those of its variants. ``on_run(results)`` is called with the
    results so far once those are counted and after each run: ``paired`` holds, per table, each
    variant minus the table's reference, over the seeds both have finished."""
    unknown = [t for t in tables if t not in TABLES]
    if unknown:
        raise ValueError(f"unknown table(s) {unknown}; expected some of {sorted(TABLES)}")
    variants = {v: o for t in tables for v, o in TABLES[t].items()}
    if only is not None and not only <= set(variants):
        raise ValueError(f"unknown variant(s) {sorted(only - set(variants))}; the tables have {sorted(variants)}")
    plan = [(seed, variant, base.override(**overrides, seed=seed)) for seed in seeds
            for variant, overrides in variants.items()]
    done: dict[str, dict] = {}
    reused: list[str] = []
    for _, _, config in plan:                 # what earlier sweeps and kept evaluations already hold
        name = run_name(config)
        if name in (earlier or {}) and name not in done:
            done[name] = earlier[name]
            reused.append(name)
        elif name not in done and (kept := _kept_evaluation(runs / name, eval_settings)) is not None:
            done[name] = _scores(kept)

    def report() -> dict:
        results: dict = {"variants": {v: {"runs": [], "seeds": [], "average_success": [], "long_success": [],
                                          "long_stage_confusions": []} for v in variants}, "reused": reused}
        for seed, variant, config in plan:
            name = run_name(config)
            if name in done:
                row = results["variants"][variant]
                row["runs"].append(name)
                row["seeds"].append(seed)
                for metric in ("average_success", "long_success", "long_stage_confusions"):
                    row[metric].append(done[name][metric])
        results["paired"] = closed_loop_paired(results["variants"], tables)
        if on_run is not None:
            on_run(results)
        return results

    results = report()
    for _, variant, config in plan:
        name = run_name(config)
        if name not in done and (only is None or variant in only):
            done[name] = _closed_loop_row(config.override(out=str(runs / name)), eval_settings, workers)
            results = report()
    return results


def closed_loop_paired(variants: dict, tables: list[str]) -> dict:
    """``"<variant>-<reference>"``: the per-seed differences of average and long success from the
    table's reference variant, their mean and 95% t-interval, over the seeds both have finished;
    the entry's own ``mean`` and ``interval`` are the long suite's (the paper's central claim)."""
    paired = {}
    for table in tables:
        reference = variants[REFERENCE[table]]
        for variant in TABLES[table]:
            if variant == REFERENCE[table]:
                continue
            seeds = [s for s in variants[variant]["seeds"] if s in reference["seeds"]]
            if not seeds:
                continue
            entry: dict = {"seeds": seeds}
            for metric in ("average_success", "long_success"):
                mine = dict(zip(variants[variant]["seeds"], variants[variant][metric]))
                theirs = dict(zip(reference["seeds"], reference[metric]))
                differences = [mine[s] - theirs[s] for s in seeds]
                entry[metric] = {"differences": differences, **mean_interval(differences)}
            entry.update(mean=entry["long_success"]["mean"], interval=entry["long_success"]["interval"])
            paired[f"{variant}-{REFERENCE[table]}"] = entry
    return paired


def _without_only(argv: list[str]) -> list[str]:
    """The command line without ``--only`` and its variants: the command that reproduces the whole
    table (``--only`` orders the work, it does not change a result)."""
    kept, skipping = [], False
    for arg in argv:
        skipping = arg == "--only" or (skipping and not arg.startswith("--"))
        if not skipping:
            kept.append(arg)
    return kept


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.experiments.ablations", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--table", choices=sorted(TABLES), nargs="+", required=True,
                        help="one table, or several with --metric success")
    parser.add_argument("--metric", choices=("offline", "success"), default="offline",
                        help="held-out action error, or success in the environment (the paper's)")
    parser.add_argument("--eval-seed", type=int, default=2000,
                        help="layouts of the success evaluation (Table I uses 0, validation 1000)")
    parser.add_argument("--long-episodes", type=int, default=50, help="per long task, with --metric success")
    parser.add_argument("--episodes", type=int, default=20, help="per other task, with --metric success")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--config", type=Path, default=None, help="base recipe: this file's train section")
    parser.add_argument("--data", default=None, help=f"demonstrations (default: the recipe's, else {DataConfig.path})")
    parser.add_argument("--runs", type=Path, default=Path("runs/ablations"))
    parser.add_argument("--episodes-per-task", type=int, default=0, help="also evaluate in the environment")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("--reuse", type=Path, nargs="*", default=[],
                        help="with --metric success: earlier sweep JSONs whose finished runs at the same budget are "
                             "not trained again (--json itself is always read)")
    parser.add_argument("--only", nargs="+", default=None, metavar="VARIANT",
                        help="with --metric success: train only these variants this time (the others are "
                             "reported where finished runs have them)")
    args = parser.parse_args(argv)
    require_writable(parser, [args.json], [args.runs])                      # before any variant trains
    if args.only and args.metric != "success":
        parser.error("--only goes with --metric success")
    if args.metric == "offline" and len(args.table) > 1:
        parser.error("--metric offline scores one --table at a time")
    for flag in ("long_episodes", "episodes"):
        if getattr(args, flag) < 1:
            parser.error(f"--{flag.replace('_', '-')} must be at least 1, got {getattr(args, flag)}")
    if args.episodes_per_task or args.metric == "success":
        from tsmask_lite.utils.runtime import configure_rendering
        configure_rendering()
    base = train_config_from_file(args.config) if args.config else TrainConfig()
    base = base.override(data=args.data or base.data.path, steps=args.steps, batch_size=args.batch_size, threads=args.threads,
                                  warmup_steps=min(OptimConfig.warmup_steps, args.steps // 10 + 1),
                                  eval_every=args.steps, checkpoint_every=max(1, args.steps // 4))
    command = "python -m tsmask_lite.experiments.ablations " + " ".join(_without_only(sys.argv[1:] if argv is None else argv))
    if args.metric == "success":
        settings = {"eval_seed": args.eval_seed, "long_episodes": args.long_episodes, "episodes": args.episodes}
        budget = {"steps": base.optim.steps, "batch_size": base.optim.batch_size, "warmup_steps": base.optim.warmup_steps,
                  "data": base.data.path, "recipe": str(args.config) if args.config else "TrainConfig defaults",
                  "threads": args.threads, **settings}

        def write(partial: dict) -> None:
            finished = min(len(v["seeds"]) for v in partial["variants"].values()) == len(args.seeds)
            write_json_atomic(args.json, {"budget": budget, "command": command, "complete": finished, **partial})
            print(json.dumps({k: {"seeds": v["seeds"], "average": v["average_success"], "long": v["long_success"]}
                              for k, v in partial["variants"].items()}), flush=True)

        earlier = scores_of_earlier_sweeps([*args.reuse, args.json], budget)
        closed_loop_tables(args.table, base, args.seeds, args.runs, settings, args.workers, on_run=write, earlier=earlier,
                           only=set(args.only) if args.only else None)
        return
    results = run_table(args.table[0], base, args.seeds, args.runs, args.episodes_per_task, args.workers)
    results["command"] = command
    write_json_atomic(args.json, results)
    for variant, stats in results["variants"].items():
        print(f"{variant:>14}: " + ", ".join(f"{k} {v['mean']:.4f}" for k, v in stats.items()))


if __name__ == "__main__":
    main()
