"""``python -m tsmask_lite.experiments.heads_table``: the heads table, every row on the same layouts.

The paper frames its method against autoregressive tokens and continuous regression. Each row here is
one ``evaluate`` JSON of the Table I command (the same seed, tasks and episodes per task for every
row), named on the command line (``--row NAME=PATH``), with what its checkpoint says about it:
parameters, training minutes and the recipe file it was trained from. Measured here, in interleaved
rounds (medians): the chunk latency, batch 1 on one thread at the row's decoding settings, and one
training step of the row's recipe (its batch and loss, all threads), which compares the rows'
training cost where the minutes of their logs may come from machines of different speed. Every row
is paired with the ``--reference`` row layout by layout (``evaluate.paired_comparison``: the layouts
only one of the two solved and the exact McNemar p-value), and its difference in success is given per
suite. The rows must come from the same data and training steps, the table's claim; a row that does
not is an error naming it.

    python -m tsmask_lite.experiments.heads_table --reference tsmask \\
        --row tsmask=data/results/table1.json --row regression=PATH ... --json data/results/heads.json
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from tsmask_lite.experiments.scales import random_observation
from tsmask_lite.pipeline.config import TrainConfig
from tsmask_lite.pipeline.evaluate import paired_comparison
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.pipeline.train import TrainingLoss, make_optimizer
from tsmask_lite.utils.atomic import require_writable, write_json_atomic
from tsmask_lite.utils.timing import interleaved_median_ms

INSTRUCTION = "put the red cube in the bin"        # any instruction: latency does not depend on the words


def recipe_file(training: dict) -> str | None:
    """The ``--config FILE`` of the training command in a checkpoint's header, if it had one."""
    words = shlex.split(training.get("command", ""))
    return words[words.index("--config") + 1] if "--config" in words[:-1] else None


def _observation(policy: TSMaskPolicy) -> dict[str, np.ndarray]:
    """A blank observation of the shape the policy reads (cameras, proprioception)."""
    size = policy.image_size
    observation = {cam: np.zeros((size, size, 3), np.uint8) for cam in policy.cameras}
    observation["proprio"] = np.zeros(policy.model.backbone.config.proprio_dim, np.float32)
    return observation


def load_row(evaluation: dict) -> tuple[TSMaskPolicy, dict]:
    """The policy of an ``evaluate`` summary, at the decoding settings it was evaluated with, and the
    row's facts from its checkpoint: parameters, training steps, data, minutes and recipe file."""
    policy, meta = TSMaskPolicy.load(evaluation["checkpoint"], **evaluation["decoding"])
    training = meta.get("training", {})
    facts = {"params": sum(p.numel() for p in policy.model.parameters()), "steps": training.get("steps"),
             "data": training.get("config", {}).get("data", {}).get("path"),
             "train_minutes": round(training["wall_s"] / 60, 1) if "wall_s" in training else None,
             "train_threads": training.get("torch_threads"), "config": recipe_file(training),
             "train_command": training.get("command"),
             "head": training.get("config", {}).get("model", {}).get("head", "tsmask"),
             "recipe": training.get("config", {})}
    return policy, facts


def latencies_ms(policies: dict[str, TSMaskPolicy], repeats: int = 20) -> dict[str, float]:
    """Median time of one chunk per policy, batch 1 on one thread, in interleaved rounds (one noisy
    stretch of the machine does not fall on one row only)."""
    calls = {}
    for name, policy in policies.items():
        observation, generator = _observation(policy), torch.Generator().manual_seed(0)
        calls[name] = lambda p=policy, o=observation, g=generator: p.predict([o], [INSTRUCTION], g)
    timed = interleaved_median_ms(calls, repeats, 2, 1)
    return {name: timed[name]["median"] for name in policies}


def train_steps_ms(policies: dict[str, tuple[TSMaskPolicy, TrainConfig]], repeats: int = 5) -> dict[str, float]:
    """Median time of one optimiser step per row, at its recipe's batch size and loss, on all threads
    and a random batch of the data's shapes, in interleaved rounds: the rows' training cost measured
    in one run, where the minutes their logs record may come from machines of different speed."""
    calls = {}
    for name, (policy, config) in policies.items():
        model, cfg = policy.model, policy.model.backbone.config
        size, g = config.optim.batch_size, torch.Generator().manual_seed(0)
        batch = random_observation(cfg, size)
        batch["tokens"] = torch.randint(0, model.num_bins, (size, model.T, model.D), generator=g)
        batch["actions"] = policy.tokenizer.decode(batch["tokens"])
        batch["valid"] = torch.ones(size, model.T, dtype=torch.bool)
        loss, optimizer = TrainingLoss(model, config), make_optimizer(model, config)

        def step(loss=loss, optimizer=optimizer, batch=batch, g=g) -> None:
            value = loss(batch, g)["loss"]
            optimizer.zero_grad(set_to_none=True)
            value.backward()
            optimizer.step()

        calls[name] = step
    for policy, _ in policies.values():
        policy.model.train()
    try:
        timed = interleaved_median_ms(calls, repeats, 1, torch.get_num_threads())
    finally:
        for policy, _ in policies.values():
            policy.model.eval()
    return {name: timed[name]["median"] for name in policies}


def heads_table(evaluations: dict[str, dict], reference: str, repeats: int = 20) -> dict:
    """The table of ``evaluations`` (row name -> ``evaluate`` summary), paired against ``reference``."""
    if reference not in evaluations:
        raise ValueError(f"the reference row {reference!r} is not among the rows {sorted(evaluations)}")
    base = evaluations[reference]
    for name, evaluation in evaluations.items():
        for key in ("seed", "episodes_per_task"):
            if evaluation[key] != base[key]:
                raise ValueError(f"row {name!r} was evaluated with {key} {evaluation[key]}, the reference with "
                                 f"{base[key]}: not the same layouts")
        if set(evaluation["tasks"]) != set(base["tasks"]):
            raise ValueError(f"row {name!r} covers other tasks than the reference: not the same layouts")
    loaded = {name: load_row(evaluation) for name, evaluation in evaluations.items()}
    for key in ("data", "steps"):
        values = {name: facts[key] for name, (_, facts) in loaded.items()}
        if len(set(values.values())) > 1:
            raise ValueError(f"the rows were trained with different {key}: {values}")
    latency = latencies_ms({name: policy for name, (policy, _) in loaded.items()}, repeats)
    # the training step of each distinct checkpoint (two rows may decode one checkpoint two ways)
    by_checkpoint = {evaluation["checkpoint"]: name for name, evaluation in evaluations.items()}
    step_ms = train_steps_ms({name: (loaded[name][0], TrainConfig.from_dict(loaded[name][1].pop("recipe")))
                              for name in by_checkpoint.values()}, max(3, repeats // 4))
    for name, (_, facts) in loaded.items():
        facts.pop("recipe", None)
        facts["train_step_ms"] = step_ms[by_checkpoint[evaluations[name]["checkpoint"]]]
    heads = {name: {"average_success": evaluation["average_success"], "suites": evaluation["suites"],
                    "intervals": evaluation["intervals"], "episodes": evaluation["episodes"],
                    "latency_ms": latency[name], "decoding": evaluation["decoding"],
                    "checkpoint": evaluation["checkpoint"],
                    "evaluation_command": evaluation.get("command"), **loaded[name][1]}
             for name, evaluation in evaluations.items()}
    paired = {}
    for name, evaluation in evaluations.items():
        if name != reference:
            paired[f"{name}-{reference}"] = {
                **paired_comparison(evaluation, base),
                "average_success": evaluation["average_success"] - base["average_success"],
                "suites": {s: evaluation["suites"][s] - base["suites"][s] for s in base["suites"]}}
    facts = loaded[reference][1]
    return {"data": facts["data"], "steps": facts["steps"], "reference": reference, "heads": heads, "paired": paired}


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.experiments.heads_table", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--row", action="append", required=True, metavar="NAME=PATH",
                        help="a row: its name and an evaluate --json file (repeat for each row)")
    parser.add_argument("--reference", required=True, help="the row every other row is paired with")
    parser.add_argument("--repeats", type=int, default=20, help="interleaved timing rounds")
    parser.add_argument("--json", type=Path, required=True)
    args = parser.parse_args(argv)
    require_writable(parser, [args.json], [])
    evaluations = {}
    for row in args.row:
        name, sep, path = row.partition("=")
        if not sep or not name or not path:
            parser.error(f"--row takes NAME=PATH, got {row!r}")
        if name in evaluations:
            parser.error(f"row {name!r} is given twice")
        try:
            evaluations[name] = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            parser.error(f"row {name!r}: cannot read the evaluation {path}: {exc}")
    try:
        table = heads_table(evaluations, args.reference, args.repeats)
    except (ValueError, KeyError, FileNotFoundError) as exc:
        parser.error(str(exc))
    table["command"] = "python -m tsmask_lite.experiments.heads_table " + " ".join(sys.argv[1:] if argv is None else argv)
    write_json_atomic(args.json, table)
    for name, head in table["heads"].items():
        print(f"{name:>16}: {100 * head['average_success']:5.1f}% over {head['episodes']} episodes, "
              f"{head['latency_ms']:.1f} ms per chunk, {head['params'] / 1e6:.2f}M parameters")


if __name__ == "__main__":
    main()
