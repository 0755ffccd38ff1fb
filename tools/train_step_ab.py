"""Same-run A/B of the shipped recipe's training step: before (per-token Gaussian soft targets, for-loop AdamW, as in
commit e0e1627) and after (cached table, foreach AdamW). One-off measurement; its results are
data/results/train_step_ab/run_1-3.json. Run from the repository root:
`.venv/bin/python tools/train_step_ab.py ROUNDS STEPS_PER_ROUND` (prints the JSON). run_1-3.json (`6 10`, whose
"command" fields name this script's earlier path, data/results/train_step_ab/measure.py) came from an earlier
form of this script with its own alternation loop (3 warm-up steps per variant, per-round times kept); it now calls
`tsmask_lite.utils.timing.interleaved_median_ms` for the same alternation."""
import json
import sys

import torch

import tsmask_lite.losses as L
from tsmask_lite.utils.timing import interleaved_median_ms
from tsmask_lite.pipeline.policy import CAMERAS
from tsmask_lite.pipeline.train import (
    TrainConfig,
    WindowSampler,
    _LossModule,
    make_policy,
    random_shift,
    split_datasets,
)
from tsmask_lite.utils.checkpoint import load_checkpoint


def gaussian_per_token(targets, num_bins, sigma):
    bins = torch.arange(num_bins, device=targets.device, dtype=torch.float32)
    weight = torch.exp(-0.5 * ((bins - targets.unsqueeze(-1).float()) / sigma) ** 2)
    return weight / weight.sum(dim=-1, keepdim=True)

table = L.neighbour_targets
_, meta = load_checkpoint("data/checkpoints/policy/tsmask_policy.safetensors")
config = TrainConfig.from_dict(dict(meta["training"]["config"], data="data/cache/demos160"))
flat = config.flat()
torch.set_num_threads(2)
train_set, _ = split_datasets(config)
policy = make_policy(config, train_set)
sampler, model = WindowSampler(train_set, flat["task_weights"]), policy.model
runner = _LossModule(model, config)
groups = lambda: [{"params": [p for n, p in model.named_parameters() if p.dim() >= 2 and "embedding" not in n], "weight_decay": flat["weight_decay"]},
                  {"params": [p for n, p in model.named_parameters() if not (p.dim() >= 2 and "embedding" not in n)], "weight_decay": 0.0}]
variants = {"before": (gaussian_per_token, torch.optim.AdamW(groups(), lr=1e-4, betas=(0.9, 0.99), foreach=False)),
            "after": (table, torch.optim.AdamW(groups(), lr=1e-4, betas=(0.9, 0.99), foreach=True))}
g = torch.Generator().manual_seed(0)
def step(name):
    L.neighbour_targets, opt = variants[name]
    batch = train_set.batch(sampler(flat["batch_size"], g).numpy())
    for cam in CAMERAS:
        batch[cam] = random_shift(batch[cam], flat["augment_shift"], g)
    losses = runner(batch, g)
    opt.zero_grad(set_to_none=True); losses["loss"].backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), flat["grad_clip"]); opt.step()
rounds, per = int(sys.argv[1]), int(sys.argv[2])
# each round times `per` steps of both variants in turn (the order rotating), after 3 warm-up rounds
timed = interleaved_median_ms({name: lambda name=name: [step(name) for _ in range(per)] for name in variants}, rounds, 3, 2)
out = {k: {"median_ms_per_step": v["median"] / per} for k, v in timed.items()}
out["after_over_before"] = out["after"]["median_ms_per_step"] / out["before"]["median_ms_per_step"]
out["command"] = "python tools/train_step_ab.py " + " ".join(sys.argv[1:])
print(json.dumps(out, indent=1))
