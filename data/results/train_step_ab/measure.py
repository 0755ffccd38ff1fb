"""Same-run A/B of the shipped recipe's training step: before (per-token Gaussian soft targets, for-loop AdamW, as in
commit e0e1627) and after (cached table, foreach AdamW). One-off measurement kept with its results: run from the
repository root, `.venv/bin/python data/results/train_step_ab/measure.py ROUNDS STEPS_PER_ROUND`."""
import json, statistics, sys, time
import torch
import tsmask_lite.losses as L
from tsmask_lite.checkpoint import load_checkpoint
from tsmask_lite.train import TrainConfig, split_datasets, make_policy, WindowSampler, random_shift, _LossModule
from tsmask_lite.policy import CAMERAS

def gaussian_per_token(targets, num_bins, sigma):
    bins = torch.arange(num_bins, device=targets.device, dtype=torch.float32)
    weight = torch.exp(-0.5 * ((bins - targets.unsqueeze(-1).float()) / sigma) ** 2)
    return weight / weight.sum(dim=-1, keepdim=True)

table = L.neighbour_targets
_, meta = load_checkpoint("data/checkpoints/policy/tsmask_policy.safetensors")
config = TrainConfig(**dict(meta["training"]["config"], data="data/cache/demos160"))
torch.set_num_threads(2)
train_set, _ = split_datasets(config)
policy = make_policy(config, train_set)
sampler, model = WindowSampler(train_set, config.task_weights), policy.model
runner = _LossModule(model, config)
groups = lambda: [{"params": [p for n, p in model.named_parameters() if p.dim() >= 2 and "embedding" not in n], "weight_decay": 0.01},
                  {"params": [p for n, p in model.named_parameters() if not (p.dim() >= 2 and "embedding" not in n)], "weight_decay": 0.0}]
variants = {"before": (gaussian_per_token, torch.optim.AdamW(groups(), lr=1e-4, betas=(0.9, 0.99), foreach=False)),
            "after": (table, torch.optim.AdamW(groups(), lr=1e-4, betas=(0.9, 0.99), foreach=True))}
g = torch.Generator().manual_seed(0)
def step(name):
    L.neighbour_targets, opt = variants[name]
    batch = train_set.batch(sampler(config.batch_size, g).numpy())
    for cam in CAMERAS:
        batch[cam] = random_shift(batch[cam], config.augment_shift, g)
    losses = runner(batch, g)
    opt.zero_grad(set_to_none=True); losses["loss"].backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip); opt.step()
times = {k: [] for k in variants}
rounds, per = int(sys.argv[1]), int(sys.argv[2])
for name in variants:
    for _ in range(3): step(name)
for r in range(rounds):
    for name in (list(variants) if r % 2 == 0 else list(variants)[::-1]):
        t = time.perf_counter()
        for _ in range(per): step(name)
        times[name].append((time.perf_counter() - t) / per * 1000)
out = {k: {"median_ms_per_step": statistics.median(v), "rounds_ms": [round(x, 1) for x in v]} for k, v in times.items()}
out["after_over_before"] = out["after"]["median_ms_per_step"] / out["before"]["median_ms_per_step"]
out["command"] = "python data/results/train_step_ab/measure.py " + " ".join(sys.argv[1:])
print(json.dumps(out, indent=1))
