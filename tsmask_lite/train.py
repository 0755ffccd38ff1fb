r"""``python -m tsmask_lite.train``: train the TS-Mask policy on a demonstration dataset.

The loss is the paper's (Sec. "Training and Inference"):
:math:`\mathcal{L} = (\mathcal{L}_{mask} + \lambda \mathcal{L}_{unroll}) / (1 + \lambda)`, with 2D
temporal-spatial masks (or 1D, for the Table III ablation), ``lam`` for Table IV and
``layer_aligned`` for the bridge ablation, all fields of ``TrainConfig``. Every field can be set on
the command line (``--steps 2000 --mask-scheme 1d --layer-aligned false``) or from ``--config FILE``.

The run folder holds ``config.json``, ``log.jsonl`` (one JSON object per logged step),
``state.safetensors`` (weights, AdamW moments, the random generator and the step, written
atomically every ``checkpoint_every`` steps) and, at the end, ``policy.safetensors``. Starting the
same command again resumes from ``state.safetensors``: the batches, masks and augmentations after
the resume are the ones an uninterrupted run would have drawn, so nothing is lost or repeated.

Course-scale additions, on by default because a backbone trained from scratch needs them (README,
"Why the early policies were blind"): GroupNorm in the image encoder (``conv_norm``), the Action
Queries' read-out of the vision tokens (``aq_readout``), the AQ summary added to every action token
(``aq_summary``) and the auxiliary L1 regression of the chunk (``aux_weight``). ``--head
autoregressive`` or ``--head regression`` trains a baseline head instead of the TS-Mask expert
(with ``--aux-weight 0 --aq-summary false``, which belong to the expert).
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from tqdm.auto import tqdm

from tsmask_lite.atomic import atomic_path, write_json_atomic
from tsmask_lite.baselines import HEADS, BaselineModel, HeadConfig
from tsmask_lite.checkpoint import load_checkpoint, save_checkpoint
from tsmask_lite.data import DemonstrationDataset
from tsmask_lite.expert import ExpertConfig
from tsmask_lite.policy import CAMERAS, TSMaskPolicy, build_model
from tsmask_lite.runtime import code_version
from tsmask_lite.vlm import LiteVLM, VLMConfig


@dataclass
class TrainConfig:
    """Everything that defines a training run (JSON-serialisable; saved with the policy)."""

    data: str = "data/cache/demos"
    out: str = "runs/policy"
    steps: int = 6000
    batch_size: int = 64
    lr: float = 1e-3
    warmup_steps: int = 300
    min_lr_ratio: float = 0.05        # cosine decays to lr * min_lr_ratio
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    mask_scheme: str = "2d"           # "2d", "1d" (same r) or "1d_matched" (same masked fraction)
    lam: float = 0.5                  # weight of the step-unroll loss
    layer_aligned: bool = True        # False: every expert block reads the last VLM layer only
    bin_sigma: float = 1.5            # > 0: Gaussian neighbour-bin targets (not in the paper; 0 = plain CE)
    label_smoothing: float = 0.0
    augment_shift: int = 4            # random shift of up to this many pixels (pad and crop)
    width: int = 64
    num_layers: int = 3
    num_heads: int = 4
    channels: int = 16
    image_grid: int = 2
    num_action_queries: int = 4
    film: bool = True
    keypoints: bool = False           # spatial-softmax keypoints in the image encoder (see vlm.py)
    pooling: str = "cells"            # image tokens keep their cell's feature map ("cells") or average it
    aq_readout: bool = True           # Action Queries start from a read-out of all vision tokens (see vlm.py)
    conv_norm: bool = True            # GroupNorm after every convolution of the image encoder (see vlm.py)
    aq_summary: bool = True           # every action token gets a read-out of the AQ stream (see expert.py)
    aux_weight: float = 1.0           # > 0: auxiliary L1 regression of the chunk from the AQ stream (see model.py)
    head: str = "tsmask"              # "tsmask", or a baseline head: "autoregressive" or "regression" (baselines.py)
    T: int = 8
    num_iters: int = 8                # ReMask iterations at validation and in the saved policy
    execute: int = 4                  # actions executed per predicted chunk
    tasks: str = ""                   # comma-separated task names to train on (empty: every task)
    task_weights: str = ""            # "task=w,...": sample that task's windows w times as often (others 1)
    val_episodes_per_task: int = 2    # the first N episodes of each task are held out
    val_windows: int = 512
    log_every: int = 50
    eval_every: int = 1000
    checkpoint_every: int = 500
    seed: int = 0
    threads: int = 0                  # torch threads; 0 keeps torch's default

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.mask_scheme not in ("2d", "1d", "1d_matched"):
            raise ValueError(f"mask_scheme must be 2d, 1d or 1d_matched, got {self.mask_scheme!r}")
        for name in ("steps", "batch_size", "checkpoint_every", "log_every", "eval_every", "num_iters"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.lam < 0 or self.lr <= 0 or self.bin_sigma < 0 or not 1 <= self.execute <= self.T:
            raise ValueError("need lam >= 0, lr > 0, bin_sigma >= 0 and 1 <= execute <= T")
        if self.head not in ("tsmask", *HEADS):
            raise ValueError(f"head must be tsmask, {' or '.join(HEADS)}, got {self.head!r}")
        parse_task_weights(self.task_weights)
        if self.head != "tsmask" and (self.aux_weight > 0 or self.aq_summary):
            raise ValueError(f"aux_weight and aq_summary belong to the TS-Mask expert, not the {self.head} head")


def parse_task_weights(text: str) -> dict[str, float]:
    """``"goal/blue_on_red=2,long/x=1.5"`` as ``{task: weight}``; a malformed entry is an error naming it."""
    weights = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        try:
            weight = float(value)
        except ValueError:
            weight = float("nan")
        if not sep or not name or not math.isfinite(weight) or weight <= 0:
            raise ValueError(f"task_weights entry {item!r} is not task=positive-number")
        weights[name] = weight
    return weights


class WindowSampler:
    """Draws the training windows of each step: uniformly, or in proportion to
    ``DemonstrationDataset.window_weights`` when ``task_weights`` names some tasks (a course-scale
    addition: the paper samples its data as it comes). Uniform sampling draws exactly what it did
    before the option existed, so older runs resume and reproduce."""

    def __init__(self, dataset: DemonstrationDataset, task_weights: str) -> None:
        weights = parse_task_weights(task_weights)
        self.size = len(dataset)
        self.cumulative = torch.from_numpy(np.cumsum(dataset.window_weights(weights))) if weights else None

    def __call__(self, n: int, generator: torch.Generator) -> torch.Tensor:
        if self.cumulative is None:
            return torch.randint(self.size, (n,), generator=generator)
        u = torch.rand(n, generator=generator, dtype=torch.float64) * self.cumulative[-1]
        return torch.searchsorted(self.cumulative, u, right=True).clamp_(max=self.size - 1)


def learning_rate(config: TrainConfig, step: int) -> float:
    """Linear warm-up over ``warmup_steps``, then cosine decay to ``lr * min_lr_ratio`` at ``steps``."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    floor = config.lr * config.min_lr_ratio
    return floor + (config.lr - floor) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def random_shift(images: torch.Tensor, max_shift: int, generator: torch.Generator) -> torch.Tensor:
    """DrQ-style augmentation for small images: pad by ``max_shift`` (edge pixels) and crop back at
    a random offset per image. Colours are left alone: they name the objects."""
    if max_shift == 0:
        return images
    b, _, h, w = images.shape
    padded = torch.nn.functional.pad(images.float(), (max_shift,) * 4, mode="replicate")
    offsets = torch.randint(0, 2 * max_shift + 1, (b, 2), generator=generator).tolist()
    return torch.stack([padded[i, :, dy:dy + h, dx:dx + w] for i, (dy, dx) in enumerate(offsets)]).to(images.dtype)


def split_datasets(config: TrainConfig) -> tuple[DemonstrationDataset, DemonstrationDataset | None]:
    """Training and held-out windows: the first ``val_episodes_per_task`` episodes of each task are
    held out (successful episodes only)."""
    def episode_number(entry: dict) -> int:
        return int(Path(entry["file"]).stem.rsplit("__", 1)[1])

    held = config.val_episodes_per_task
    tasks = {t for t in config.tasks.split(",") if t}

    def wanted(entry: dict) -> bool:
        return not tasks or entry["task"] in tasks

    train = DemonstrationDataset(config.data, T=config.T, select=lambda e: wanted(e) and episode_number(e) >= held)
    val = (DemonstrationDataset(config.data, T=config.T, select=lambda e: wanted(e) and episode_number(e) < held)
           if held else None)
    return train, val


def make_policy(config: TrainConfig, dataset: DemonstrationDataset) -> TSMaskPolicy:
    """A freshly initialised policy sized by ``config`` for ``dataset``'s vocabulary and actions."""
    torch.manual_seed(config.seed)
    proprio_dim = dataset.frames["proprio"].shape[1]
    proprio_mean, proprio_std = dataset.proprio_statistics()
    vlm = VLMConfig(vocab_size=dataset.words.size, max_words=dataset.words.max_len, cameras=CAMERAS,
                    image_size=dataset.frames["front"].shape[1], image_grid=config.image_grid,
                    channels=config.channels, proprio_dim=proprio_dim, width=config.width,
                    num_layers=config.num_layers, num_heads=config.num_heads,
                    num_action_queries=config.num_action_queries, film=config.film,
                    keypoints=config.keypoints, pooling=config.pooling, aq_readout=config.aq_readout,
                    conv_norm=config.conv_norm,
                    proprio_mean=tuple(proprio_mean), proprio_std=tuple(proprio_std))
    expert = ExpertConfig(T=config.T, D=dataset.actions.shape[1], width=config.width, num_heads=config.num_heads,
                          num_layers=config.num_layers, cond_width=config.width, layer_aligned=config.layer_aligned,
                          aq_summary=config.aq_summary, aux_regression=config.aux_weight > 0, num_aq=config.num_action_queries + (1 if proprio_dim else 0))
    if config.head == "tsmask":
        model = build_model(vlm, expert)
    else:
        model = BaselineModel(LiteVLM(vlm), HeadConfig(config.head, config.T, dataset.actions.shape[1], config.width,
                                                       config.num_layers, config.num_heads))
    return TSMaskPolicy(model, dataset.normalizer, dataset.words, num_iters=config.num_iters, execute=config.execute)


@torch.no_grad()
def validation_metrics(policy: TSMaskPolicy, dataset: DemonstrationDataset, windows: int, seed: int = 0) -> dict:
    """Greedy ReMask decoding on held-out windows: action MAE in normalised units, exact tokens and
    tokens within 2 bins, over valid (unpadded) steps."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(dataset), size=min(windows, len(dataset)), replace=False)
    batch = dataset.batch(np.sort(idx))
    policy.model.eval()
    tokens = policy.predict_tokens(batch, greedy=True)
    valid = batch["valid"][..., None].expand_as(tokens)
    decoded = policy.tokenizer.decode(tokens)
    error = (decoded - batch["actions"]).abs()
    per_dim = [error[..., d][valid[..., d]].mean().item() for d in range(error.shape[-1])]
    return {"val_mae": error[valid].mean().item(), "val_mae_per_dim": per_dim,
            "val_token_acc": (tokens == batch["tokens"])[valid].float().mean().item(),
            "val_within_2": ((tokens - batch["tokens"]).abs() <= 2)[valid].float().mean().item()}


def _all_params(optimizer: torch.optim.Optimizer) -> list[torch.nn.Parameter]:
    return [p for group in optimizer.param_groups for p in group["params"]]


def _state_tensors(policy: TSMaskPolicy, optimizer: torch.optim.Optimizer, generator: torch.Generator) -> dict:
    tensors = {f"model.{k}": v for k, v in policy.model.state_dict().items()}
    for i, param in enumerate(_all_params(optimizer)):
        for key, value in optimizer.state.get(param, {}).items():
            tensors[f"optim.{i}.{key}"] = value if torch.is_tensor(value) else torch.tensor(value)
    tensors["rng.torch"] = generator.get_state()
    return tensors


def _restore(path: Path, policy: TSMaskPolicy, optimizer: torch.optim.Optimizer, generator: torch.Generator,
             config: TrainConfig) -> dict:
    tensors, meta = load_checkpoint(path)
    if meta.get("kind") != "train_state":
        raise ValueError(f"{path} is not a training state (kind {meta.get('kind')!r})")
    defaults = asdict(TrainConfig())            # a field added after the run was saved counts as its default
    saved = {**defaults, **{k: v for k, v in meta["config"].items() if k != "out"}}
    now = {k: v for k, v in asdict(config).items() if k != "out"}
    differ = {k for k in now if saved.get(k) != now[k]}
    if differ:
        raise ValueError(f"{path} was written by a run with a different config ({sorted(differ)}); "
                         f"use another --out or delete it to start afresh")
    policy.model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    params = _all_params(optimizer)
    for name, value in tensors.items():
        if name.startswith("optim."):
            _, i, key = name.split(".", 2)
            optimizer.state[params[int(i)]][key] = value
    generator.set_state(tensors["rng.torch"])
    return meta


def _write_log(path: Path, rows: list[dict]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))


def read_log(path: str | Path) -> list[dict]:
    """The rows of a run's ``log.jsonl``."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def train(config: TrainConfig, progress: bool = True, stop_after: int | None = None,
          command: str | None = None) -> TSMaskPolicy:
    """Train (or resume) the run in ``config.out``; returns the policy.

    ``stop_after`` ends this call after that many steps in total, as a kill would (used to test
    resuming); ``policy.safetensors`` is written only when ``config.steps`` are done. A second process
    training the same folder waits for the first (a file lock), then resumes from what it left.
    """
    config.validate()
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    if int(os.environ.get("RANK", "0")) != 0:        # under torchrun only rank 0 holds the lock
        return _train_locked(config, out, progress, stop_after, command)
    with open(out / "run.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _train_locked(config, out, progress, stop_after, command)


class _LossModule(torch.nn.Module):
    """The TS-Mask loss as a module's forward, so DistributedDataParallel can wrap it."""

    def __init__(self, model: torch.nn.Module, config: TrainConfig) -> None:
        super().__init__()
        self.model, self.config = model, config

    def forward(self, batch: dict[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        c = self.config
        if c.head != "tsmask":
            return self.model.loss(batch, batch["tokens"], batch["actions"], batch["valid"], c.label_smoothing,
                                   c.bin_sigma)
        return self.model.loss(batch, batch["tokens"], mask_scheme=c.mask_scheme, lam=c.lam, num_iters=c.num_iters,
                               valid=batch["valid"], generator=generator, label_smoothing=c.label_smoothing,
                               actions=batch["actions"], aux_weight=c.aux_weight,
                               bin_sigma=c.bin_sigma)


def _init_distributed() -> tuple[int, int, torch.device]:
    """(rank, world size, device) from torchrun's environment; one process without it."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return (dist.get_rank() if world > 1 else 0), world, device


def parameter_checksums(model: torch.nn.Module, world: int) -> list[float]:
    """The sum of every parameter, from each process (equal when the processes are in sync)."""
    total = torch.stack([p.detach().double().sum() for p in model.parameters()]).sum().reshape(1)
    if world == 1:
        return [total.item()]
    gathered = [torch.zeros_like(total) for _ in range(world)]
    dist.all_gather(gathered, total)
    return [g.item() for g in gathered]


def _train_locked(config: TrainConfig, out: Path, progress: bool, stop_after: int | None,
                  command: str | None) -> TSMaskPolicy:
    if config.threads:
        torch.set_num_threads(config.threads)
    version = code_version()                  # the code that starts the run (later commits may land before it ends)
    rank, world, device = _init_distributed()
    train_set, val_set = split_datasets(config)
    policy = make_policy(config, train_set)
    sampler = WindowSampler(train_set, config.task_weights)
    model = policy.model.to(device)
    runner = _LossModule(model, config)
    if world > 1:
        runner = torch.nn.parallel.DistributedDataParallel(runner, device_ids=[device.index] if device.type == "cuda" else None)
    decay = [p for n, p in model.named_parameters() if p.dim() >= 2 and "embedding" not in n]
    no_decay = [p for n, p in model.named_parameters() if not (p.dim() >= 2 and "embedding" not in n)]
    # weight decay on matrices only, not on norms, biases and embeddings
    optimizer = torch.optim.AdamW([{"params": decay, "weight_decay": config.weight_decay},
                                   {"params": no_decay, "weight_decay": 0.0}], lr=config.lr, betas=(0.9, 0.99), foreach=True)
    generator = torch.Generator().manual_seed(config.seed)
    # one process: one generator for everything (so a resume is exact); several: the shared generator picks
    # the global batch (each process takes its slice), a per-process one draws augmentation and masks
    local = generator if world == 1 else torch.Generator().manual_seed(config.seed * 1000 + rank + 1)
    state_path, log_path = out / "state.safetensors", out / "log.jsonl"
    step, elapsed, log = 0, 0.0, []
    if state_path.exists():
        meta = _restore(state_path, policy, optimizer, generator, config)
        step, elapsed = meta["step"], meta["elapsed_s"]
        log = [r for r in read_log(log_path) if r["step"] <= step] if log_path.exists() else []
    elif rank == 0:
        write_json_atomic(out / "config.json", asdict(config))
    end = config.steps if stop_after is None else min(config.steps, stop_after)
    bar = tqdm(total=config.steps, initial=step, desc="train", disable=not progress or rank != 0)
    window: dict[str, list[float]] = {}
    tick = time.perf_counter()
    model.train()
    while step < end:
        lr = learning_rate(config, step)
        for group in optimizer.param_groups:
            group["lr"] = lr
        idx = sampler(config.batch_size * world, generator)
        batch = train_set.batch(idx[rank * config.batch_size:(rank + 1) * config.batch_size].numpy())
        for cam in CAMERAS:
            batch[cam] = random_shift(batch[cam], config.augment_shift, local)
        losses = runner({k: v.to(device) for k, v in batch.items()}, local)
        optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        step += 1
        bar.update()
        for key, value in losses.items():
            if key.endswith("loss"):
                window.setdefault(key, []).append(value.item())
        if step % config.log_every == 0 or step == end:
            now = time.perf_counter()
            row = {"step": step, "lr": lr, **{k: float(np.mean(v)) for k, v in window.items()},
                   "elapsed_s": round(elapsed + now - tick, 2)}
            if rank == 0 and val_set is not None and (step % config.eval_every == 0 or step == config.steps):
                row.update(validation_metrics(policy, val_set, config.val_windows, config.seed))
                model.train()
            log.append(row)
            bar.set_postfix(loss=f"{row['loss']:.3f}")
            window = {k: [] for k in window}
        if rank == 0 and (step % config.checkpoint_every == 0 or step == end):
            now = time.perf_counter()
            elapsed, tick = elapsed + now - tick, now
            meta = {"kind": "train_state", "step": step, "elapsed_s": elapsed, "config": asdict(config)}
            save_checkpoint(state_path, _state_tensors(policy, optimizer, generator), meta)
            _write_log(log_path, log)
    bar.close()
    model.eval()
    if world > 1:
        checksums = parameter_checksums(model, world)
        if rank == 0:
            write_json_atomic(out / "sync.json", {"world_size": world, "step": step, "checksums": checksums})
        if len(set(checksums)) != 1:
            raise RuntimeError(f"processes out of sync after {step} steps: parameter sums {checksums}")
    if step >= config.steps and rank == 0:
        info = {"config": asdict(config), "steps": step, "wall_s": round(elapsed, 1),
                "torch_threads": torch.get_num_threads(), "processes": world, "train_windows": len(train_set),
                "train_episodes": len(train_set.episodes), "final": log[-1] if log else {},
                "command": command or "python -m tsmask_lite.train", "code_version": version}
        policy.save(out / "policy.safetensors", training=info)
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return policy


def _parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes"):
        return True
    if text.lower() in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def parse_config(argv: list[str] | None = None) -> TrainConfig:
    """``TrainConfig`` from ``--config FILE`` (optional) overridden by one flag per field."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, default=None, help="JSON file of TrainConfig fields")
    for field in dataclasses.fields(TrainConfig):
        kind = {bool: _parse_bool, "bool": _parse_bool, int: int, "int": int, float: float, "float": float}.get(
            field.type, str)
        parser.add_argument("--" + field.name.replace("_", "-"), dest=field.name, type=kind, default=None,
                            help=f"default {field.default}")
    args = parser.parse_args(argv)
    values: dict[str, Any] = json.loads(args.config.read_text()) if args.config else {}
    unknown = set(values) - {f.name for f in dataclasses.fields(TrainConfig)}
    if unknown:
        parser.error(f"{args.config}: unknown config field(s) {sorted(unknown)}")
    values.update({k: v for k, v in vars(args).items() if k != "config" and v is not None})
    config = TrainConfig(**values)
    try:
        config.validate()
    except ValueError as exc:
        parser.error(str(exc))
    return config


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    config = parse_config(argv)
    command = "python -m tsmask_lite.train " + " ".join(sys.argv[1:] if argv is None else argv)
    policy = train(config, command=command)
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"policy written to {Path(config.out) / 'policy.safetensors'} "
              f"({policy.model.parameter_counts()['total']:,} parameters)")


if __name__ == "__main__":
    main()
