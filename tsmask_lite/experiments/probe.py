"""Can a lite VLM of this design carry the observation? An L1 probe of the next action, trained end to end.

It loads no checkpoint. It builds a freshly initialised policy from ``TrainConfig``'s defaults
(``make_policy``) and uses only its lite VLM: one linear layer on a set of the VLM's last-layer states
predicts the first action of each window (normalised), and the VLM and that layer are trained together
with an L1 loss (AdamW at the config's learning rate, no schedule; the config's random image shift) on the
demonstrations of ``--tasks`` (default: one task, ``object/red_cube_in_bin``). So each stream can be
checked on its own, before an action expert depends on it:

* ``--readout aq``: the AQ stream only (the Action Queries and the proprioception token, what Bridge
  Attention's AQ branch reads);
* ``--readout all``: every last-layer token, flattened (a position-specific read-out of all of them).

``--aq-readout`` turns on the lite VLM's ``aq_readout`` switch; here it is off unless given, although the
training recipe has it on. Every ``--eval-every`` steps (and at the last step) it prints one JSON row, the
mean absolute error per action dimension on the training windows and on the held-out ones (the training
windows when the data hold none out); ``--json PATH`` writes that curve, the config and the held-out error
of always predicting the training windows' median action, the reference. ``data/results/probes/`` holds two
runs (``--readout aq`` without and with ``--aq-readout``), made on an earlier encoder without GroupNorm
(RESULTS.md, "Probes and single-task runs").

``python -m tsmask_lite.experiments.probe --readout aq --json PATH``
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
    """Mean absolute error per action dimension of the first action, on every window or, for more than
    999, an evenly strided subset of 500 to 750 of them."""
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
        for cam in train_set.cameras:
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
