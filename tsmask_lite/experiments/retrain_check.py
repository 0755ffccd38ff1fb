"""Does a from-scratch run of a recipe give the shipped checkpoint? Weights, header and time.

Compares a finished run folder (``policy.safetensors``, ``log.jsonl``) with a shipped checkpoint:
every tensor (``torch.equal``, and the largest absolute difference), the decoding settings and the
training config of the two headers (``out`` aside), and reports the run's time as its training loop
logged it (``elapsed_s``, data loading excluded) with the seconds per step by thousand steps.
``--time-log`` adds the wall clock and peak memory from a ``/usr/bin/time -v`` report.

``python -m tsmask_lite.experiments.retrain_check --run runs/policy
--shipped data/checkpoints/policy/tsmask_policy.safetensors [--time-log FILE] --json OUT``.
RESULTS.md ("Training time") quotes it.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import torch

from tsmask_lite.pipeline.config import TrainConfig
from tsmask_lite.pipeline.train import read_log
from tsmask_lite.utils.atomic import write_json_atomic
from tsmask_lite.utils.checkpoint import load_checkpoint


def compare_weights(run: dict[str, torch.Tensor], shipped: dict[str, torch.Tensor]) -> dict:
    """Tensor by tensor: how many are equal, the names that differ, the largest absolute difference."""
    if set(run) != set(shipped):
        raise ValueError(f"the checkpoints hold different tensors: only in the run {sorted(set(run) - set(shipped))}, "
                         f"only shipped {sorted(set(shipped) - set(run))}")
    differ = sorted(k for k in run if not torch.equal(run[k], shipped[k]))
    largest = max(((run[k].double() - shipped[k].double()).abs().max().item() for k in differ), default=0.0)
    return {"tensors_compared": len(run), "tensors_equal": len(run) - len(differ), "weights_equal": not differ,
            "differing_tensors": differ, "max_abs_difference": largest}


def seconds_per_step_by_thousand(log: list[dict]) -> dict[str, float]:
    """Mean seconds per step over each thousand steps (and the last, partial stretch) of a run's log."""
    marks = sorted({r["step"] for r in log if r["step"] % 1000 == 0} | {log[-1]["step"]})
    elapsed = {r["step"]: r["elapsed_s"] for r in log}
    result, before = {}, (0, 0.0)
    for mark in marks:
        result[str(mark)] = round((elapsed[mark] - before[1]) / (mark - before[0]), 4)
        before = (mark, elapsed[mark])
    return result


def parse_time_report(text: str) -> dict:
    """Wall clock and peak memory from a ``/usr/bin/time -v`` report."""
    wall = re.search(r"Elapsed \(wall clock\) time.*: (\S+)", text)
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    if not wall or not rss:
        raise ValueError("not a /usr/bin/time -v report (no wall clock or maximum resident set size)")
    parts = [float(p) for p in wall.group(1).split(":")]
    seconds = sum(p * 60 ** i for i, p in enumerate(reversed(parts)))
    return {"wall_clock_s": round(seconds, 1), "max_rss_gib": round(int(rss.group(1)) / 2 ** 20, 2)}


def retrain_check(run: Path, shipped: Path, time_log: Path | None = None) -> dict:
    """The comparison and the timing of ``run`` against ``shipped`` (see the module docstring)."""
    run_tensors, run_meta = load_checkpoint(run / "policy.safetensors")
    shipped_tensors, shipped_meta = load_checkpoint(shipped)
    log = read_log(run / "log.jsonl")
    trained = TrainConfig.from_dict(run_meta["training"]["config"])
    reference = TrainConfig.from_dict(shipped_meta["training"]["config"])
    result = {
        "run": str(run), "shipped": str(shipped),
        "command": run_meta["training"]["command"], "code_version": run_meta["training"]["code_version"],
        "torch_threads": run_meta["training"]["torch_threads"], "torch_version": torch.__version__,
        **compare_weights(run_tensors, shipped_tensors),
        "decoding_equal": run_meta["decoding"] == shipped_meta["decoding"],
        "training_config_equal": trained.override(out=reference.out) == reference,
        "steps": log[-1]["step"], "logged_elapsed_s": log[-1]["elapsed_s"],
        "seconds_per_step_by_thousand": seconds_per_step_by_thousand(log),
        "final_val_mae": next((r["val_mae"] for r in reversed(log) if "val_mae" in r), None),
    }
    if time_log is not None:
        result.update(parse_time_report(time_log.read_text()))
    return result


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.experiments.retrain_check", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, required=True, help="a finished run folder")
    parser.add_argument("--shipped", type=Path, required=True, help="the checkpoint to compare with")
    parser.add_argument("--time-log", type=Path, default=None, help="the /usr/bin/time -v report of the run")
    parser.add_argument("--json", type=Path, required=True)
    args = parser.parse_args(argv)
    result = retrain_check(args.run, args.shipped, args.time_log)
    write_json_atomic(args.json, result)
    print(f"{result['tensors_equal']} of {result['tensors_compared']} tensors equal "
          f"(max difference {result['max_abs_difference']:.3g}); decoding equal {result['decoding_equal']}, "
          f"config equal {result['training_config_equal']}; {result['steps']} steps in "
          f"{result['logged_elapsed_s'] / 60:.1f} min logged")


if __name__ == "__main__":
    main()
