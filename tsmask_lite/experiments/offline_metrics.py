"""``python -m tsmask_lite.experiments.offline_metrics``: held-out action error of trained policies, beside a floor.

Scores each ``--checkpoints`` policy with ``train.validation_metrics`` (greedy decoding on the held-out
demonstration windows that training and the ablations use) and adds the error of always predicting the
training set's median action: the scale on which the ablation tables' errors are read (notebook 07).
Offline error is not success: a head can predict the expert's chunks well on average and still fail in
the environment (the L1-regression baseline does: RESULTS.md, "Action heads").
The JSON keys each result by the checkpoint's path, not by its weights: ``data/results/heads/offline_mae.json``
names ``data/checkpoints/policy/tsmask_policy.safetensors``, which held the 40-demonstration policy when it
ran (its ``val_mae`` equals that run's last one in ``data/results/other_recipes/demos40/train_log.jsonl``),
not the policy shipped there now.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from tsmask_lite.pipeline.config import DataConfig, TrainConfig
from tsmask_lite.pipeline.data import DemonstrationDataset
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.pipeline.train import split_datasets, validation_metrics
from tsmask_lite.utils.atomic import require_writable, write_json_atomic


def median_action_error(train_set: DemonstrationDataset, val_set: DemonstrationDataset, windows: int,
                        seed: int = 0) -> float:
    """Mean absolute error (normalised units, valid steps) of the training median action on the same
    held-out windows ``validation_metrics`` draws with ``seed``."""
    rng = np.random.default_rng(seed)
    held = val_set.batch(np.sort(rng.choice(len(val_set), size=min(windows, len(val_set)), replace=False)))
    seen = train_set.batch(np.arange(len(train_set)))
    median = seen["actions"][seen["valid"]].median(dim=0).values
    error = (median - held["actions"]).abs()
    return error[held["valid"][..., None].expand_as(error)].mean().item()


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.experiments.offline_metrics", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoints", type=Path, nargs="+", required=True)
    parser.add_argument("--data", default=DataConfig.path)
    parser.add_argument("--windows", type=int, default=DataConfig.val_windows)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    require_writable(parser, [args.json])
    try:
        train_set, val_set = split_datasets(TrainConfig().override(data=args.data))
    except ValueError as exc:
        parser.error(f"{exc} (the data needs training episodes and the {DataConfig.val_episodes_per_task} "
                     f"held-out episodes per task that training holds out)")
    result = {"data": args.data, "windows": args.windows,
              "median_action_mae": median_action_error(train_set, val_set, args.windows), "checkpoints": {}}
    for path in args.checkpoints:
        policy, _ = TSMaskPolicy.load(path)
        result["checkpoints"][str(path)] = validation_metrics(policy, val_set, args.windows, seed=0)
        print(f"{str(path):>60}: val_mae {result['checkpoints'][str(path)]['val_mae']:.4f}")
    print(f"{'always the median action':>60}: val_mae {result['median_action_mae']:.4f}")
    result["command"] = "python -m tsmask_lite.experiments.offline_metrics " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.json:
        write_json_atomic(args.json, result)


if __name__ == "__main__":
    main()
