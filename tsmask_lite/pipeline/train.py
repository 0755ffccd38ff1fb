r"""``python -m tsmask_lite.train``: train the TS-Mask policy on a demonstration dataset.

The loss is the paper's (Sec. "Training and Inference"):
:math:`\mathcal{L} = (\mathcal{L}_{mask} + \lambda \mathcal{L}_{unroll}) / (1 + \lambda)`, with 2D
temporal-spatial masks (or 1D, for the Table III ablation), ``lam`` for Table IV and
``layer_aligned`` for the bridge ablation, all fields of ``TrainConfig`` (``config.py``). A recipe
comes from ``--config FILE`` (the shipped policy's: ``--config configs/policy.json``) and every leaf
field can be overridden on the command line (``--steps 2000 --mask-scheme 1d --layer-aligned false``).
The checkpoint's decoding header (I, actions executed per chunk, temperature) is the config's
``decoding`` group, so the command writes the shipped file as it ships.

The run folder holds ``config.json``, ``log.jsonl`` (one JSON object per logged step),
``state.safetensors`` (weights, AdamW moments, the random generator and the step, written
atomically every ``checkpoint_every`` steps) and, at the end, ``policy.safetensors``. Starting the
same command again resumes from ``state.safetensors``: the batches, masks and augmentations after
the resume are the ones an uninterrupted run would have drawn, so nothing is lost or repeated.

Course-scale additions, on by default because a backbone trained from scratch needs them
(docs/design.md, "Deviations from the paper"): GroupNorm in the image encoder (``conv_norm``), the Action
Queries' read-out of the vision tokens (``aq_readout``), the AQ summary added to every action token
(``aq_summary``) and the auxiliary L1 regression of the chunk (``aux_weight``). ``--head
autoregressive`` or ``--head regression`` trains a baseline head instead of the TS-Mask expert
(with ``--aux-weight 0 --aq-summary false``, which belong to the expert).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm.auto import tqdm

from tsmask_lite.action_expert import ActionExpert, ExpertConfig
from tsmask_lite.baselines import BaselineModel, HeadConfig
from tsmask_lite.hf_backbone import HFCausalLMBackbone, encoder_options
from tsmask_lite.instruction import InstructionTable
from tsmask_lite.model import TSMaskModel
from tsmask_lite.pipeline.config import (
    GROUPS,
    TrainConfig,
    leaf_owners,
    parse_dims,
    parse_task_weights,
    train_config_from_file,
)
from tsmask_lite.pipeline.data import DemonstrationDataset
from tsmask_lite.pipeline.policy import TSMaskPolicy, build_model
from tsmask_lite.pipeline.weight_average import WeightAverage
from tsmask_lite.utils.atomic import atomic_path, require_writable, write_json_atomic
from tsmask_lite.utils.checkpoint import load_checkpoint, save_checkpoint
from tsmask_lite.utils.runtime import code_version
from tsmask_lite.vlm import LiteVLM, VLMConfig


class WindowSampler:
    """Draws the training windows of each step: uniformly, or in proportion to
    ``DemonstrationDataset.window_weights`` when ``task_weights`` names some tasks or
    ``second_stage_weight`` is not 1 (course-scale additions: the paper samples its data as it
    comes). Uniform sampling draws exactly what it did before the options existed, so older runs
    resume and reproduce."""

    def __init__(self, dataset: DemonstrationDataset, task_weights: str, second_stage_weight: float = 1.0) -> None:
        weights = parse_task_weights(task_weights)
        self.size = len(dataset)
        self.cumulative = (torch.from_numpy(np.cumsum(dataset.window_weights(weights, second_stage_weight)))
                           if weights or second_stage_weight != 1 else None)

    def __call__(self, n: int, generator: torch.Generator) -> torch.Tensor:
        if self.cumulative is None:
            return torch.randint(self.size, (n,), generator=generator)
        u = torch.rand(n, generator=generator, dtype=torch.float64) * self.cumulative[-1]
        return torch.searchsorted(self.cumulative, u, right=True).clamp_(max=self.size - 1)


def learning_rate(config: TrainConfig, step: int) -> float:
    """Linear warm-up over ``warmup_steps``, then cosine decay to ``lr * min_lr_ratio`` at ``steps``."""
    o = config.optim
    if step < o.warmup_steps:
        return o.lr * (step + 1) / o.warmup_steps
    progress = (step - o.warmup_steps) / max(1, o.steps - o.warmup_steps)
    floor = o.lr * o.min_lr_ratio
    return floor + (o.lr - floor) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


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

    d = config.data
    held = d.val_episodes_per_task
    tasks = {t for t in d.tasks.split(",") if t}

    def wanted(entry: dict) -> bool:
        return not tasks or entry["task"] in tasks

    T, counts = config.model.T, config.model.release_count
    train = DemonstrationDataset(d.path, T=T, select=lambda e: wanted(e) and episode_number(e) >= held,
                                 release_count=counts)
    val = (DemonstrationDataset(d.path, T=T, select=lambda e: wanted(e) and episode_number(e) < held,
                                release_count=counts) if held else None)
    return train, val


def make_policy(config: TrainConfig, dataset: DemonstrationDataset) -> TSMaskPolicy:
    """A freshly initialised policy sized by ``config.model`` for ``dataset``'s vocabulary and
    actions, with ``config.decoding``'s settings."""
    torch.manual_seed(config.seed)
    m = config.model
    proprio_dim = dataset.frames["proprio"].shape[1]
    proprio_mean, proprio_std = dataset.proprio_statistics()
    vlm = VLMConfig(vocab_size=dataset.words.size, max_words=dataset.words.max_len, cameras=dataset.cameras,
                    image_size=dataset.frames[dataset.cameras[0]].shape[1], image_grid=m.image_grid,
                    channels=m.channels, proprio_dim=proprio_dim, width=m.width,
                    num_layers=m.num_layers, num_heads=m.num_heads,
                    num_action_queries=m.num_action_queries, film=m.film,
                    keypoints=m.keypoints, pooling=m.pooling, aq_readout=m.aq_readout,
                    conv_norm=m.conv_norm, separate_encoders=m.separate_encoders,
                    proprio_mean=tuple(proprio_mean), proprio_std=tuple(proprio_std))
    D = dataset.actions.shape[1]
    if m.backbone.startswith("hf:"):
        return _hf_policy(config, dataset, vlm)
    if m.head == "tsmask":
        expert = ExpertConfig(T=m.T, D=D, width=m.width, num_heads=m.num_heads, num_layers=m.num_layers,
                              cond_width=m.width, layer_aligned=m.layer_aligned, aq_summary=m.aq_summary,
                              aux_regression=config.loss.aux_weight > 0,
                              num_aq=m.num_action_queries + (1 if proprio_dim else 0))
        model = build_model(vlm, expert)
    else:
        model = BaselineModel(LiteVLM(vlm), HeadConfig(m.head, m.T, D, m.width, m.num_layers, m.num_heads,
                                                       binary_dims=parse_dims(m.binary_dims)))
    return TSMaskPolicy(model, dataset.normalizer, dataset.words, release_count=dataset.release_count,
                        **dataclasses.asdict(config.decoding))


@torch.no_grad()
def _hf_policy(config: TrainConfig, dataset: DemonstrationDataset, vlm: VLMConfig) -> TSMaskPolicy:
    """The TS-Mask expert on a Hugging Face causal LM read from ``config.model.backbone`` ("hf:PATH",
    weights and tokenizer, safetensors only): the instructions become the LM tokenizer's ids
    (``InstructionTable``, also applied to ``dataset``), the LM is frozen but for its last
    ``lm_trainable_layers`` layers."""
    from transformers import AutoTokenizer

    m, path = config.model, config.model.backbone[3:]
    words = InstructionTable.from_tokenizer(AutoTokenizer.from_pretrained(path), dataset.manifest["instructions"])
    backbone = HFCausalLMBackbone.from_pretrained(path, **{**encoder_options(vlm), "max_words": words.max_len})
    backbone.freeze_lm(m.lm_trainable_layers)
    expert = ExpertConfig(T=m.T, D=dataset.actions.shape[1], width=m.width, num_heads=m.num_heads,
                          num_layers=backbone.num_layers, cond_width=backbone.width, layer_aligned=m.layer_aligned,
                          aq_summary=m.aq_summary, aux_regression=config.loss.aux_weight > 0,
                          num_aq=len(backbone.aq_index))
    dataset.use_instruction_tokenizer(words)
    return TSMaskPolicy(TSMaskModel(backbone, ActionExpert(expert)), dataset.normalizer, words,
                        release_count=dataset.release_count, **dataclasses.asdict(config.decoding))


def validation_metrics(policy: TSMaskPolicy, dataset: DemonstrationDataset, windows: int, seed: int = 0) -> dict:
    """Greedy ReMask decoding (temperature 1, whatever the policy's sampling settings) on held-out
    windows: action MAE in normalised units, exact tokens and tokens within 2 bins, over valid
    (unpadded) steps."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(dataset), size=min(windows, len(dataset)), replace=False)
    batch = dataset.batch(np.sort(idx))
    policy.model.eval()
    tokens = policy.model.decode(dict(batch), num_iters=policy.num_iters, cached=True, greedy=True)
    valid = batch["valid"][..., None].expand_as(tokens)
    decoded = policy.tokenizer.decode(tokens)
    error = (decoded - batch["actions"]).abs()
    per_dim = [error[..., d][valid[..., d]].mean().item() for d in range(error.shape[-1])]
    return {"val_mae": error[valid].mean().item(), "val_mae_per_dim": per_dim,
            "val_token_acc": (tokens == batch["tokens"])[valid].float().mean().item(),
            "val_within_2": ((tokens - batch["tokens"]).abs() <= 2)[valid].float().mean().item()}


def _all_params(optimizer: torch.optim.Optimizer) -> list[torch.nn.Parameter]:
    return [p for group in optimizer.param_groups for p in group["params"]]


def _state_tensors(policy: TSMaskPolicy, optimizer: torch.optim.Optimizer, generator: torch.Generator,
                   average: WeightAverage | None) -> dict:
    tensors = {f"model.{k}": v for k, v in policy.model.state_dict().items()}
    if average is not None:
        tensors.update({f"ema.{k}": v for k, v in average.shadow.items()})
    for i, param in enumerate(_all_params(optimizer)):
        for key, value in optimizer.state.get(param, {}).items():
            tensors[f"optim.{i}.{key}"] = value if torch.is_tensor(value) else torch.tensor(value)
    tensors["rng.torch"] = generator.get_state()
    return tensors


def _changed_fields(saved: dict, config: TrainConfig) -> set[str]:
    """The flags in which ``saved`` (a run's stored config) differs from ``config``, ``out`` aside;
    a field added after the run was saved counts as its default."""
    before, now = TrainConfig.from_dict(saved).flat(), config.flat()
    return {k for k in now if k != "out" and before[k] != now[k]}


def _restore(path: Path, policy: TSMaskPolicy, optimizer: torch.optim.Optimizer, generator: torch.Generator,
             config: TrainConfig, dataset_sha256: str, average: WeightAverage | None) -> dict:
    tensors, meta = load_checkpoint(path)
    if meta.get("kind") != "train_state":
        raise ValueError(f"{path} is not a training state (kind {meta.get('kind')!r})")
    differ = _changed_fields(meta["config"], config)
    if differ:
        raise ValueError(f"{path} was written by a run with a different config ({sorted(differ)}); "
                         f"use another --out or delete it to start afresh")
    if "dataset_sha256" in meta and meta["dataset_sha256"] != dataset_sha256:     # states before the field: unchecked
        raise ValueError(f"the demonstrations in {config.data.path} changed since this run started (manifest "
                         f"fingerprint {meta['dataset_sha256'][:12]} then, {dataset_sha256[:12]} now); resume "
                         "with the data it started on, or train into another --out")
    policy.model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    if average is not None:
        average.shadow = {k[4:]: v for k, v in tensors.items() if k.startswith("ema.")}
    params = _all_params(optimizer)
    for name, value in tensors.items():
        if name.startswith("optim."):
            _, i, key = name.split(".", 2)
            optimizer.state[params[int(i)]][key] = value
    generator.set_state(tensors["rng.torch"])
    return meta


def _refuse_to_overwrite(out: Path, config: TrainConfig) -> None:
    """Without a training state to resume, ``out`` may hold no finished run and no other run's config."""
    if (out / "policy.safetensors").exists():
        raise ValueError(f"{out} holds a finished run (policy.safetensors) and no state.safetensors to resume from; "
                         "it is not overwritten: use another --out, or delete the folder to train again")
    saved = out / "config.json"
    if saved.exists():
        try:
            differ = _changed_fields(json.loads(saved.read_text()), config)
        except (json.JSONDecodeError, TypeError, ValueError) as exc:
            raise ValueError(f"{saved} is not a readable training config ({exc}); use another --out") from exc
        if differ:
            raise ValueError(f"{out} holds a run with a different config ({sorted(differ)}); "
                             "use another --out or delete it to start afresh")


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
    resuming); ``policy.safetensors`` is written only when ``config.optim.steps`` are done. A second
    process training the same folder waits for the first (a file lock), then resumes from what it left.
    """
    config.validate()
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    if int(os.environ.get("RANK", "0")) != 0:        # under torchrun only rank 0 holds the lock
        return _train_locked(config, out, progress, stop_after, command)
    with open(out / "run.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _train_locked(config, out, progress, stop_after, command)


class TrainingLoss(torch.nn.Module):
    """The recipe's loss of any head as a module's forward (so DistributedDataParallel can wrap it):
    TS-Mask's masked-token and step-unroll loss (paper, Sec. "Training and Inference"; ``losses.py``),
    or the baseline head's own loss."""

    def __init__(self, model: torch.nn.Module, config: TrainConfig) -> None:
        super().__init__()
        self.model, self.config = model, config

    def forward(self, batch: dict[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        """The losses of one batch (``"loss"`` is the one to minimise); ``generator`` draws TS-Mask's masks."""
        c = self.config.loss
        if self.config.model.head != "tsmask":
            return self.model.loss(batch, batch["tokens"], batch["actions"], batch["valid"], c.label_smoothing,
                                   c.bin_sigma)
        return self.model.loss(batch, batch["tokens"], mask_scheme=c.mask_scheme, lam=c.lam,
                               num_iters=self.config.decoding.num_iters, valid=batch["valid"], generator=generator,
                               label_smoothing=c.label_smoothing, actions=batch["actions"], aux_weight=c.aux_weight,
                               bin_sigma=c.bin_sigma, fill_at_least_one=c.unroll_fill_at_least_one)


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


def make_optimizer(model: torch.nn.Module, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW with weight decay on matrices only, not on norms, biases and embeddings."""
    trained = [(n, p) for n, p in model.named_parameters() if p.requires_grad]      # a frozen LM's are not
    decay = [p for n, p in trained if p.dim() >= 2 and "embedding" not in n]
    no_decay = [p for n, p in trained if not (p.dim() >= 2 and "embedding" not in n)]
    return torch.optim.AdamW([{"params": decay, "weight_decay": config.optim.weight_decay},
                              {"params": no_decay, "weight_decay": 0.0}], lr=config.optim.lr, betas=(0.9, 0.99),
                             foreach=True)


@dataclass
class _Run:
    """What one training process holds: data, model, optimiser, random generators, progress."""

    config: TrainConfig
    rank: int
    world: int
    device: torch.device
    train_set: DemonstrationDataset
    val_set: DemonstrationDataset | None
    policy: TSMaskPolicy
    runner: torch.nn.Module
    sampler: WindowSampler
    optimizer: torch.optim.Optimizer
    generator: torch.Generator      # picks the (global) batch; the only generator with one process
    local: torch.Generator          # this process's augmentation and masks
    average: WeightAverage | None   # the EMA of the weights (validated and saved), with ema_decay > 0
    step: int = 0
    elapsed: float = 0.0            # training seconds before this process started (a resumed run)
    log: list[dict] = dataclasses.field(default_factory=list)


def _set_up(config: TrainConfig) -> _Run:
    """Distributed set-up, data, a fresh policy and optimiser, and the random generators."""
    rank, world, device = _init_distributed()
    train_set, val_set = split_datasets(config)
    policy = make_policy(config, train_set)
    model = policy.model.to(device)
    runner = TrainingLoss(model, config)
    if world > 1:
        runner = torch.nn.parallel.DistributedDataParallel(runner, device_ids=[device.index] if device.type == "cuda" else None)
    generator = torch.Generator().manual_seed(config.seed)
    # one process: one generator for everything (so a resume is exact); several: the shared generator picks
    # the global batch (each process takes its slice), a per-process one draws augmentation and masks
    local = generator if world == 1 else torch.Generator().manual_seed(config.seed * 1000 + rank + 1)
    average = WeightAverage(model, config.optim.ema_decay) if config.optim.ema_decay > 0 else None
    return _Run(config, rank, world, device, train_set, val_set, policy, runner,
                WindowSampler(train_set, config.data.task_weights, config.data.second_stage_weight), make_optimizer(model, config), generator, local,
                average)


def _training_step(run: _Run) -> dict[str, float]:
    """One optimiser step on a fresh batch: learning rate, batch, augmentation, loss, clipped update."""
    config, bs = run.config, run.config.optim.batch_size
    lr = learning_rate(config, run.step)
    for group in run.optimizer.param_groups:
        group["lr"] = lr
    idx = run.sampler(bs * run.world, run.generator)
    batch = run.train_set.batch(idx[run.rank * bs:(run.rank + 1) * bs].numpy())
    for cam in run.train_set.cameras:
        batch[cam] = random_shift(batch[cam], config.data.augment_shift, run.local)
    losses = run.runner({k: v.to(run.device) for k, v in batch.items()}, run.local)
    run.optimizer.zero_grad(set_to_none=True)
    losses["loss"].backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(run.policy.model.parameters(), config.optim.grad_clip)
    if not (torch.isfinite(losses["loss"]) and torch.isfinite(grad_norm)):
        raise FloatingPointError(
            f"training diverged at step {run.step + 1}: loss {losses['loss'].item():.4g}, gradient norm "
            f"{grad_norm.item():.4g} (lr {lr:.3g}); nothing was updated or written, the last saved state is kept. "
            "Start again with a lower --lr (or a smaller --grad-clip) and a new --out")
    run.optimizer.step()
    run.step += 1
    if run.average is not None:
        run.average.update(run.policy.model, run.step)
    return {"lr": lr, **{k: v.item() for k, v in losses.items() if k.endswith("loss")}}


def _log_row(run: _Run, window: dict[str, list[float]], lr: float, seconds: float) -> dict:
    """The log row of the steps in ``window``; with held-out metrics at evaluation steps (rank 0)."""
    c = run.config
    row = {"step": run.step, "lr": lr, **{k: float(np.mean(v)) for k, v in window.items()},
           "elapsed_s": round(seconds, 2)}
    if run.rank == 0 and run.val_set is not None and (run.step % c.eval_every == 0 or run.step == c.optim.steps):
        with run.average.applied(run.policy.model) if run.average is not None else contextlib.nullcontext():
            row.update(validation_metrics(run.policy, run.val_set, c.data.val_windows, c.seed))
        run.policy.model.train()
    return row


def _save_state(run: _Run, state_path: Path, log_path: Path) -> None:
    """Weights, AdamW moments, the generator and the step (atomically), and the log so far."""
    meta = {"kind": "train_state", "step": run.step, "elapsed_s": run.elapsed, "config": run.config.to_dict(),
            "dataset_sha256": run.train_set.fingerprint}
    save_checkpoint(state_path, _state_tensors(run.policy, run.optimizer, run.generator, run.average), meta)
    _write_log(log_path, run.log)


def _finish(run: _Run, out: Path, command: str | None, version: str) -> None:
    """Check the processes agree, then (rank 0, all steps done) write ``policy.safetensors``."""
    if run.world > 1:
        checksums = parameter_checksums(run.policy.model, run.world)
        if run.rank == 0:
            write_json_atomic(out / "sync.json", {"world_size": run.world, "step": run.step, "checksums": checksums})
        if len(set(checksums)) != 1:
            raise RuntimeError(f"processes out of sync after {run.step} steps: parameter sums {checksums}")
    if run.step >= run.config.optim.steps and run.rank == 0:
        info = {"config": run.config.to_dict(), "steps": run.step, "wall_s": round(run.elapsed, 1),
                "torch_threads": torch.get_num_threads(), "processes": run.world,
                "train_windows": len(run.train_set), "train_episodes": len(run.train_set.episodes),
                "dataset_sha256": run.train_set.fingerprint,
                "tasks": list(dict.fromkeys(e["task"] for e in run.train_set.entries)),
                "final": run.log[-1] if run.log else {},
                "command": command or "python -m tsmask_lite.train", "code_version": version}
        run.policy.save(out / "policy.safetensors", training=info)
    if run.world > 1:
        dist.barrier()
        dist.destroy_process_group()


def _train_locked(config: TrainConfig, out: Path, progress: bool, stop_after: int | None,
                  command: str | None) -> TSMaskPolicy:
    if config.threads:
        torch.set_num_threads(config.threads)
    version = code_version()                  # the code that starts the run (later commits may land before it ends)
    run = _set_up(config)
    state_path, log_path = out / "state.safetensors", out / "log.jsonl"
    if not state_path.exists():
        _refuse_to_overwrite(out, config)
    if state_path.exists():
        meta = _restore(state_path, run.policy, run.optimizer, run.generator, config, run.train_set.fingerprint,
                        run.average)
        run.step, run.elapsed = meta["step"], meta["elapsed_s"]
        run.log = [r for r in read_log(log_path) if r["step"] <= run.step] if log_path.exists() else []
    elif run.rank == 0:
        write_json_atomic(out / "config.json", config.to_dict())
    steps = config.optim.steps
    end = steps if stop_after is None else min(steps, stop_after)
    bar = tqdm(total=steps, initial=run.step, desc="train", disable=not progress or run.rank != 0)
    window: dict[str, list[float]] = {}
    tick = time.perf_counter()
    run.policy.model.train()
    while run.step < end:
        losses = _training_step(run)
        lr = losses.pop("lr")
        bar.update()
        for key, value in losses.items():
            window.setdefault(key, []).append(value)
        if run.step % config.log_every == 0 or run.step == end:
            run.log.append(_log_row(run, window, lr, run.elapsed + time.perf_counter() - tick))
            bar.set_postfix(loss=f"{run.log[-1]['loss']:.3f}")
            window = {k: [] for k in window}
        if run.rank == 0 and (run.step % config.checkpoint_every == 0 or run.step == end):
            now = time.perf_counter()
            run.elapsed, tick = run.elapsed + now - tick, now
            _save_state(run, state_path, log_path)
    bar.close()
    run.policy.model.eval()
    if run.average is not None and run.step >= steps:        # the finished policy is the average
        run.policy.model.load_state_dict(run.average.shadow)
    _finish(run, out, command, version)
    return run.policy


def _parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes"):
        return True
    if text.lower() in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _flag_fields() -> dict[str, dataclasses.Field]:
    """Flag name -> the dataclass field it sets."""
    return {flag: next(f for f in dataclasses.fields(TrainConfig if group is None else GROUPS[group]) if f.name == name)
            for flag, (group, name) in leaf_owners().items()}


def parse_config(argv: list[str] | None = None) -> TrainConfig:
    """``TrainConfig`` from ``--config FILE`` (optional; a recipe's ``"train"`` section) overridden by
    one flag per leaf field."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, default=None,
                        help="recipe JSON (e.g. configs/policy.json): its 'train' section, nested like TrainConfig")
    for flag, f in _flag_fields().items():
        kind = {bool: _parse_bool, "bool": _parse_bool, int: int, "int": int, float: float, "float": float}.get(
            f.type, str)
        parser.add_argument("--" + flag.replace("_", "-"), dest=flag, type=kind, default=None,
                            help=f"default {f.default}")
    args = parser.parse_args(argv)
    try:
        values = (train_config_from_file(args.config) if args.config else TrainConfig()).to_dict()
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    owners = leaf_owners()
    for flag, value in vars(args).items():
        if flag != "config" and value is not None:
            group, name = owners[flag]
            (values if group is None else values[group])[name] = value
    config = TrainConfig.from_dict(values)
    try:
        config.validate()
    except ValueError as exc:
        parser.error(str(exc))
    require_writable(parser, folders=[config.out])
    return config


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    config = parse_config(argv)
    command = "python -m tsmask_lite.train " + " ".join(sys.argv[1:] if argv is None else argv)
    try:
        policy = train(config, command=command)
    except (FloatingPointError, ValueError, FileNotFoundError) as exc:     # a diverged run, bad data or run folder
        sys.exit(f"error: {exc}")
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"policy written to {Path(config.out) / 'policy.safetensors'} "
              f"({policy.model.parameter_counts()['total']:,} parameters)")


if __name__ == "__main__":
    main()
