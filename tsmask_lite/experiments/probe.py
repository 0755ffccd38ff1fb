"""Where does the observation get lost? A linear probe on the lite VLM, trained end to end.

The shipped policy ignores where the instructed cube lies (notebook 07). This probe takes the
policy's backbone and fits an L1 regression of the next action (normalised) from one set of its
last-layer states, on one task, so each part of the path can be checked on its own:

* ``--readout aq``: the AQ stream only (what the paper's AQ branch carries to the expert);
* ``--readout all``: every token, flattened (a position-specific read-out of the vision tokens).

``python -m tsmask_lite.experiments.probe --readout aq --json PATH`` prints and writes the held-out and training
error per action dimension every ``--eval-every`` steps (the median predictor is the reference).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from torch import nn

from tsmask_lite.pipeline.config import DataConfig, TrainConfig
from tsmask_lite.pipeline.data import DemonstrationDataset
from tsmask_lite.pipeline.train import make_policy, random_shift, split_datasets
from tsmask_lite.utils.atomic import write_json_atomic

READOUTS = ("aq", "all")


def _error(vlm, head, readout: str, dataset: DemonstrationDataset) -> list[float]:
    """Mean absolute error per action dimension of the first action, on up to 500 windows."""
    with torch.no_grad():
        batch = dataset.batch(np.arange(0, len(dataset), max(1, len(dataset) // 500)))
        return (_predict(vlm, head, readout, batch) - batch["actions"][:, 0]).abs().mean(0).tolist()


def _predict(vlm, head, readout: str, batch: dict) -> torch.Tensor:
    states = vlm(batch).hidden_states[-1]
    return head((states[:, vlm.aq_index] if readout == "aq" else states).flatten(1))


def run_probe(config: TrainConfig, readout: str, steps: int, eval_every: int) -> dict:
    """Train backbone + linear head on ``config``'s data; returns the error curve."""
    if readout not in READOUTS:
        raise ValueError(f"unknown readout {readout!r}; expected one of {READOUTS}")
    train_set, val_set = split_datasets(config)
    val_set = val_set or train_set
    vlm = make_policy(config, train_set).model.backbone.train()
    n = len(vlm.aq_index) if readout == "aq" else vlm.num_tokens
    head = nn.Linear(n * vlm.width, train_set.actions.shape[1])
    params = [*vlm.parameters(), *head.parameters()]
    optimizer = torch.optim.AdamW(params, config.optim.lr)
    generator = torch.Generator().manual_seed(config.seed)
    median = np.abs(val_set.actions - np.median(train_set.actions, 0)).mean(0).tolist()
    curve = []
    for step in range(1, steps + 1):
        batch = train_set.batch(torch.randint(len(train_set), (config.optim.batch_size,), generator=generator).numpy())
        for cam in ("front", "wrist"):
            batch[cam] = random_shift(batch[cam], config.data.augment_shift, generator)
        loss = (_predict(vlm, head, readout, batch) - batch["actions"][:, 0]).abs().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, config.optim.grad_clip)
        optimizer.step()
        if step % eval_every == 0 or step == steps:
            row = {"step": step, "train_mae_per_dim": _error(vlm, head, readout, train_set),
                   "val_mae_per_dim": _error(vlm, head, readout, val_set)}
            curve.append(row)
            print(json.dumps(row), flush=True)
    return {"readout": readout, "config": config.to_dict(), "median_predictor_val_mae_per_dim": median,
            "curve": curve}


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.experiments.probe", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--readout", choices=READOUTS, default="aq")
    parser.add_argument("--data", default=DataConfig.path)
    parser.add_argument("--tasks", default="object/red_cube_in_bin")
    parser.add_argument("--steps", type=int, default=900)
    parser.add_argument("--eval-every", type=int, default=300)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--aq-readout", action="store_true", help="the lite VLM's aq_readout switch")
    parser.add_argument("--pooling", choices=("cells", "average"), default="cells")
    parser.add_argument("--val-episodes-per-task", type=int, default=DataConfig.val_episodes_per_task)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="write the curve here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    config = TrainConfig().override(data=args.data, tasks=args.tasks, batch_size=args.batch_size,
                                    aq_readout=args.aq_readout, pooling=args.pooling, seed=args.seed,
                                    val_episodes_per_task=args.val_episodes_per_task)
    result = run_probe(config, args.readout, args.steps, args.eval_every)
    if args.json:
        write_json_atomic(args.json, result)


if __name__ == "__main__":
    main()
