"""``python -m tsmask_lite.experiments.ablations``: the paper's ablations at course scale (notebook 07).

``--table masks`` (Table III: 2D masks against 1D at the same r and 1D at a matched masked fraction),
``--table unroll`` (Table IV: lambda in {0, 0.5, 1}), ``--table bridge`` (layer-aligned against
last-layer-only conditioning, which the paper does not show) and ``--table targets`` (this course's
Gaussian neighbour-bin targets against the paper's plain one-hot cross-entropy). The base recipe is
``TrainConfig``'s defaults, or the ``"train"`` section of ``--config FILE`` (for example
``configs/policy.json``), with ``--steps`` and ``--batch-size`` replacing its budget. Each variant is trained with the same
reduced budget (``--steps``, ``--batch-size``) for every ``--seeds`` value into
``--runs DIR/<run_name>`` (a killed run resumes; runs shared by two tables are trained once), then scored on the held-out
demonstration episodes (greedy ReMask: action MAE, exact tokens, tokens within 2 bins) and, with
``--episodes-per-task N``, by success in the environment. The JSON holds every run and, per
variant, the mean and a 95% t-interval over seeds, and (``paired``) each variant's per-seed difference
from the table's first variant with its 95% t-interval: runs with one seed share their data order,
initial weights and held-out windows, so the paired difference is the sharper comparison.
"""

from __future__ import annotations

import argparse
import math
import sys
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
}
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
    lambda = 0.5 run and the bridge table's layer-aligned run are one and the same)."""
    bridge = "aligned" if config.model.layer_aligned else "lastlayer"
    return f"{config.loss.mask_scheme}_lam{config.loss.lam:g}_{bridge}_sigma{config.loss.bin_sigma:g}_seed{config.seed}"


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
                from tsmask_lite.envs import list_tasks
                from tsmask_lite.pipeline.evaluate import evaluate

                summary = evaluate(Path(config.out) / "policy.safetensors", list_tasks(), episodes_per_task, seed=seed,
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


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.experiments.ablations", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--table", choices=sorted(TABLES), required=True)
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
    args = parser.parse_args(argv)
    require_writable(parser, [args.json], [args.runs])                      # before any variant trains
    if args.episodes_per_task:
        from tsmask_lite.utils.runtime import configure_rendering
        configure_rendering()
    base = train_config_from_file(args.config) if args.config else TrainConfig()
    base = base.override(data=args.data or base.data.path, steps=args.steps, batch_size=args.batch_size, threads=args.threads,
                                  warmup_steps=min(OptimConfig.warmup_steps, args.steps // 10 + 1),
                                  eval_every=args.steps, checkpoint_every=max(1, args.steps // 4))
    results = run_table(args.table, base, args.seeds, args.runs, args.episodes_per_task, args.workers)
    results["command"] = "python -m tsmask_lite.experiments.ablations " + " ".join(sys.argv[1:] if argv is None else argv)
    write_json_atomic(args.json, results)
    for variant, stats in results["variants"].items():
        print(f"{variant:>14}: " + ", ".join(f"{k} {v['mean']:.4f}" for k, v in stats.items()))


if __name__ == "__main__":
    main()
