"""A toy conditional task for notebook 04: trajectories chosen by an instruction, coupled in time and dimension.

Each sample starts at a random point p = (r cos phi, r sin phi), given as proprioception. The
instruction picks what the next T steps do: trace a circle (either way round), trace a circle
clockwise, spiral inward (either way round), or move to the centre. The action at step t has D = 3
dimensions (x, y, and a third that follows the radius), so dimensions are coupled (x and y lie on
one curve, the third is set by their radius) and steps are coupled (one smooth path).

Two instructions leave the direction open: the data hold both, so the right answer is *either*
mode, consistently over the whole grid. Predicting every token independently in one pass mixes
modes (x from one, y from the other); ReMask's iterations let early tokens commit to a mode. So
the task is scored against the *nearest* mode. Actions lie in [-1, 1]. There are no images: the
lite VLM runs with no cameras, which the backbone interface allows.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from tqdm.auto import tqdm

from tsmask_lite.action_expert import ActionExpert, ExpertConfig
from tsmask_lite.instruction import WordTokenizer
from tsmask_lite.model import TSMaskModel
from tsmask_lite.tokenizer import UniformActionTokenizer
from tsmask_lite.utils.checkpoint import load_checkpoint, save_checkpoint
from tsmask_lite.utils.recipe import parse_with_recipe
from tsmask_lite.vlm import LiteVLM, VLMConfig

TOY_INSTRUCTIONS = ("trace a circle", "trace a circle clockwise", "spiral inward", "move to the centre")
_EITHER_WAY = (0, 2)          # families whose direction the instruction leaves open


@dataclass
class ToyBatch:
    """Model inputs, the actions (B, T, 3) in [-1, 1] and their tokens, instruction indices, and
    ``modes`` (B, 2, T, 3): both valid chunks (equal where the instruction fixes the direction)."""

    inputs: dict[str, torch.Tensor]
    actions: torch.Tensor
    tokens: torch.Tensor
    family: torch.Tensor
    modes: torch.Tensor

    def subset(self, select: torch.Tensor) -> ToyBatch:
        """The samples picked by a bool (B,) tensor or an index tensor."""
        return ToyBatch({k: v[select] for k, v in self.inputs.items()}, self.actions[select], self.tokens[select],
                        self.family[select], self.modes[select])


class ToyTrajectoryTask:
    """Samples (instruction, start point) -> T x 3 action chunks; ``sample(n, generator)``."""

    D = 3

    def __init__(self, T: int = 8, noise: float = 0.0) -> None:
        if T < 2:
            raise ValueError(f"T must be at least 2, got {T}")
        self.T, self.noise = T, noise
        self.words = WordTokenizer.from_texts(TOY_INSTRUCTIONS)
        self.tokenizer = UniformActionTokenizer(256)

    def trajectories(self, family: torch.Tensor, start: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
        """Noiseless chunks (B, T, 3) for instruction indices (B,), start points (B, 2) and
        directions (B,) of +1 (counter-clockwise) or -1; "clockwise" forces -1."""
        r = start.norm(dim=1, keepdim=True)
        phi = torch.atan2(start[:, 1], start[:, 0])[:, None]
        t = torch.arange(1, self.T + 1, dtype=start.dtype)[None, :] / self.T        # (1, T)
        sweep = 0.75 * math.pi * t
        direction = torch.where(family == 1, -1.0, direction.to(start.dtype))[:, None]
        radius = torch.where(family[:, None] == 2, r * (1 - 0.6 * t), r.expand(-1, self.T))
        radius = torch.where(family[:, None] == 3, r * (1 - t), radius)
        angle = torch.where(family[:, None] <= 2, phi + direction * sweep, phi.expand(-1, self.T))
        xy = torch.stack([radius * angle.cos(), radius * angle.sin()], dim=-1)
        return torch.cat([xy, (2 * radius - 1).unsqueeze(-1)], dim=-1)

    def sample(self, n: int, generator: torch.Generator | None = None) -> ToyBatch:
        """n random samples: uniform instruction, start radius in [0.4, 0.9], uniform angle, and a
        random direction where the instruction leaves it open."""
        family = torch.randint(0, len(TOY_INSTRUCTIONS), (n,), generator=generator)
        r = 0.4 + 0.5 * torch.rand(n, generator=generator)
        phi = 2 * math.pi * torch.rand(n, generator=generator)
        direction = torch.where(torch.rand(n, generator=generator) < 0.5, -1.0, 1.0)
        start = torch.stack([r * phi.cos(), r * phi.sin()], dim=1)
        actions = self.trajectories(family, start, direction)
        modes = torch.stack([self.trajectories(family, start, torch.full((n,), d)) for d in (-1.0, 1.0)], dim=1)
        if self.noise:
            actions = actions + self.noise * torch.randn(actions.shape, generator=generator)
        actions = actions.clamp(-1, 1)
        ids, pad = self.words.encode([TOY_INSTRUCTIONS[i] for i in family.tolist()])
        inputs = {"instruction_ids": ids, "instruction_padding": pad, "proprio": start}
        return ToyBatch(inputs, actions, self.tokenizer.encode(actions), family, modes.clamp(-1, 1))


def make_toy_model(task: ToyTrajectoryTask, width: int = 64, num_layers: int = 2, num_heads: int = 4,
                   seed: int = 0) -> TSMaskModel:
    """A small TS-Mask model for the toy: a camera-less lite VLM (words + proprioception) and the expert."""
    torch.manual_seed(seed)
    vlm = LiteVLM(VLMConfig(vocab_size=task.words.size, max_words=task.words.max_len, cameras=(), proprio_dim=2,
                            width=width, num_layers=num_layers, num_heads=num_heads, num_action_queries=2))
    expert = ActionExpert(ExpertConfig(T=task.T, D=task.D, width=width, num_heads=num_heads, num_layers=num_layers,
                                       cond_width=width))
    return TSMaskModel(vlm, expert)


def train_toy_model(model: TSMaskModel, task: ToyTrajectoryTask, steps: int, batch_size: int = 64,
                    lr: float = 2e-3, mask_scheme: str = "2d", lam: float = 0.5, seed: int = 0,
                    progress: bool = False) -> list[float]:
    """AdamW, warm-up then cosine decay, ``steps`` steps on fresh samples; returns the loss per step."""
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=lr, total_steps=steps, pct_start=0.1)
    model.train()
    losses = []
    for _ in tqdm(range(steps), desc=f"toy {mask_scheme} lambda={lam}", disable=not progress):
        data = task.sample(batch_size, generator)
        loss = model.loss(data.inputs, data.tokens, mask_scheme=mask_scheme, lam=lam, generator=generator)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
    model.eval()
    return losses


@torch.no_grad()
def evaluate_toy_model(model: TSMaskModel, task: ToyTrajectoryTask, data: ToyBatch, num_iters: int = 8,
                       greedy: bool = False, seed: int = 0) -> dict[str, float]:
    """ReMask-decode every sample and score it against the nearest valid mode.

    ``token_accuracy``: exact tokens of the nearest mode; ``within_2_bins``: tokens within two bins;
    ``mae``: mean absolute error of the decoded actions (normalised units); ``coherent``: share of
    chunks whose every value lies within 0.05 of one mode (no mixing of modes, no stray token).
    """
    model.eval()
    tokens = model.decode(data.inputs, num_iters=num_iters, greedy=greedy,
                          generator=torch.Generator().manual_seed(seed))
    decoded = task.tokenizer.decode(tokens)
    error = (decoded[:, None] - data.modes).abs()                     # (B, 2, T, D)
    nearest = error.mean(dim=(2, 3)).argmin(dim=1)
    rows = torch.arange(len(tokens))
    target = task.tokenizer.encode(data.modes[rows, nearest])
    err = error[rows, nearest]
    return {
        "token_accuracy": (tokens == target).float().mean().item(),
        "within_2_bins": ((tokens - target).abs() <= 2).float().mean().item(),
        "mae": err.mean().item(),
        "coherent": (err.flatten(1).max(dim=1).values < 0.05).float().mean().item(),
    }


# Training variants compared in notebook 04: (mask scheme, lambda of the step-unroll loss).
TOY_VARIANTS = {"2d": ("2d", 0.5), "2d_no_unroll": ("2d", 0.0), "1d": ("1d", 0.5), "1d_matched": ("1d_matched", 0.5)}


def save_toy_model(path: str | Path, model: TSMaskModel, task: ToyTrajectoryTask, info: dict) -> Path:
    """Save a toy model (safetensors + JSON metadata: configs, task, training info)."""
    metadata = {"vlm": model.backbone.config.to_dict(), "expert": model.expert.config.to_dict(),
                "task": {"T": task.T, "noise": task.noise}, "training": info}
    return save_checkpoint(path, model.state_dict(), metadata)


def load_toy_model(path: str | Path) -> tuple[TSMaskModel, ToyTrajectoryTask, dict]:
    """Rebuild a toy model saved by ``save_toy_model``; returns (model, task, training info)."""
    state, meta = load_checkpoint(path)
    try:
        vlm_cfg = VLMConfig.from_dict(meta["vlm"])
        model = TSMaskModel(LiteVLM(vlm_cfg), ActionExpert(ExpertConfig(**meta["expert"])))
        model.load_state_dict(state)
    except (KeyError, TypeError, RuntimeError) as exc:
        raise ValueError(f"checkpoint {path} does not describe a toy TS-Mask model: {exc}") from exc
    return model.eval(), ToyTrajectoryTask(**meta["task"]), meta["training"]


def main(argv: list[str] | None = None) -> None:
    """Train one toy variant and save it: ``python -m tsmask_lite.course.toy_task --config configs/toy_2d.json``
    (or ``--variant 2d --out PATH``)."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--variant", choices=sorted(TOY_VARIANTS), default="2d")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--config", type=Path, default=None,
                        help="recipe JSON (configs/toy_VARIANT.json): its 'toy' section sets the defaults")
    args = parse_with_recipe(parser, argv, "toy")
    if args.out is None:
        parser.error("give --out PATH or a --config whose toy section names out")
    if args.threads:
        torch.set_num_threads(args.threads)
    task = ToyTrajectoryTask()
    model = make_toy_model(task, seed=args.seed)
    scheme, lam = TOY_VARIANTS[args.variant]
    start = time.perf_counter()
    losses = train_toy_model(model, task, args.steps, args.batch_size, args.lr, scheme, lam, args.seed,
                             progress=True)
    info = {"variant": args.variant, "mask_scheme": scheme, "lam": lam, "steps": args.steps,
            "batch_size": args.batch_size, "lr": args.lr, "seed": args.seed,
            "seconds": round(time.perf_counter() - start, 1), "torch_threads": torch.get_num_threads(),
            "loss_first_50": sum(losses[:50]) / len(losses[:50]), "loss_last_50": sum(losses[-50:]) / len(losses[-50:]),
            "command": "python -m tsmask_lite.course.toy_task " + " ".join(sys.argv[1:] if argv is None else argv)}
    save_toy_model(args.out, model, task, info)
    print(json.dumps(info, indent=1))


if __name__ == "__main__":
    main()


def mode_agreement(decoded: torch.Tensor, modes: torch.Tensor) -> torch.Tensor:
    """Per chunk, the share of its values (where the two modes differ by > 0.1) that lie closer to
    the chunk's majority mode: 1 = one mode throughout, about 0.5 = the modes mixed at random."""
    closer_first = (decoded - modes[:, 0]).abs() < (decoded - modes[:, 1]).abs()
    differ = (modes[:, 0] - modes[:, 1]).abs() > 0.1
    share = (closer_first & differ).flatten(1).sum(1) / differ.flatten(1).sum(1).clamp(min=1)
    return torch.maximum(share, 1 - share)


@torch.no_grad()
def follows_revealed_mode(model: TSMaskModel, task: ToyTrajectoryTask, data: ToyBatch, reveal_frames: int) -> float:
    """Show the model the first ``reveal_frames`` frames of mode 0 and predict the rest in one greedy
    pass: the share of chunks whose prediction lies closer to mode 0 than to mode 1. About 0.5 means
    the revealed tokens are ignored; 1 means the model continues the mode it was shown."""
    if not 0 <= reveal_frames < task.T:
        raise ValueError(f"reveal_frames must lie in [0, {task.T}), got {reveal_frames}")
    first_mode = task.tokenizer.encode(data.modes[:, 0])
    tokens = torch.full_like(first_mode, model.mask_id)
    tokens[:, :reveal_frames] = first_mode[:, :reveal_frames]
    predicted = task.tokenizer.decode(model.logits(data.inputs, tokens).argmax(-1))[:, reveal_frames:]
    error = [(predicted - data.modes[:, m, reveal_frames:]).abs().mean(dim=(1, 2)) for m in (0, 1)]
    return (error[0] < error[1]).float().mean().item()
