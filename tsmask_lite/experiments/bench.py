"""``python -m tsmask_lite.bench --json PATH``: how fast a chunk is produced, four ways.

For one observation of the checkpoint's interface (its cameras, image size and action size), the latency of producing one T x D action chunk:
``remask_ms`` (ReMask, VLM run once, its per-layer task/AQ keys and values cached across the I
iterations), ``naive_remask_ms`` (the same, recomputing VLM and keys every iteration), ``ar_ms``
(the same T x D tokens one at a time with a key-value cache: T * D passes) and ``regression_ms``
(an L1-regression head in one pass). Medians over ``--repeats`` rounds after warm-up (each round
times the four in turn, so load changes on a shared machine hit all four alike), on one thread
and on all threads; also ReMask time against I, training steps per second of the TS-Mask loss,
the process's peak memory, and ``realtime_factor``: compute time per second of robot time when
``execute`` of the T actions run per chunk at the control rate of the suite the checkpoint was
trained on (``envs.interface``: 20 Hz on LIBERO-mini, 25 Hz on the ``dmc`` tasks; rendering not counted).
With ``onnxruntime`` installed (the ``onnx`` extra), ``remask_onnx_ms`` times the same ReMask decoding
through ONNX Runtime in the same rounds (``pipeline/onnx_decoding.py``: the same tokens), with
``onnx_vs_eager_speedup`` and ``realtime_factor_onnx``.
``host_reference_ms`` times a fixed workload that does not depend on this code
(``timing.host_reference_work``) in the same rounds: machine speed varies, so two runs compare only
where it is about the same; within one run, compare the ratios.
Latency does not depend on the weights: the TS-Mask model is the shipped policy when it exists,
the two baseline heads are freshly initialised at the same width and depth. ReMask decodes as the
policy does (its header: sampled tokens for the shipped one); the autoregressive head decodes greedily,
the cheaper setting, so the speed-up is not flattered (README's heads table times each head as evaluated).
The JSON's ``checkpoint`` is the path the weights were read from and ``checkpoint_sha256`` the file's
digest, so a file later replaced at that path is not mistaken for what was timed.

``--scales course qwen-6x256 qwen-12x512 qwen2.5-0.5b`` adds ``scales``: the same decoders at larger
model sizes up to the paper's backbone, at each ``--scale-batches`` size on one thread and all threads,
each point beside the cost model's prediction (``experiments/scales.py``, ``utils/cost_model.py``),
with ``hosts`` (the model's measured constants), ``gpu_specs`` and ``crossover``. The scales run
first: once ONNX Runtime has run in a process, torch's small operations there cost about half as much
again (RESULTS.md, "Decoding at scale").
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import sys
from pathlib import Path

import torch

from tsmask_lite.baselines import AutoregressiveHead, RegressionHead
from tsmask_lite.envs import LIBERO_MINI, interface
from tsmask_lite.experiments.scales import SCALE_NAMES, random_observation, run_scales
from tsmask_lite.pipeline.evaluate import trained_tasks
from tsmask_lite.pipeline.onnx_decoding import OnnxReMask
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.utils.atomic import require_writable, write_json_atomic
from tsmask_lite.utils.timing import host_reference_work, interleaved_median_ms, median_ms

SHIPPED = Path(__file__).resolve().parents[2] / "data" / "checkpoints" / "policy" / "tsmask_policy.safetensors"


def _onnx_decoders(model, threads: tuple[int, ...]) -> dict:
    """ONNX Runtime decoders per thread count, or {} where onnxruntime is not installed or the model is
    not the TS-Mask expert on the lite VLM."""
    try:
        return {n: OnnxReMask(model, threads=n) for n in threads}
    except (ImportError, ValueError):
        return {}


def run_bench(policy: TSMaskPolicy, repeats: int = 50, iters: tuple[int, ...] = (1, 2, 4, 8, 16),
              train_batch: int = 32, control_timestep: float = LIBERO_MINI.control_timestep) -> dict:
    """All measurements as a dict (see the module docstring); ``control_timestep``: seconds per action."""
    model = policy.model.eval()
    cfg = model.expert.config
    torch.manual_seed(0)
    ar = AutoregressiveHead(cfg.T, cfg.D, cfg.width, cfg.num_layers, cfg.num_heads, cfg.num_bins).eval()
    regression = RegressionHead(cfg.T, cfg.D, model.backbone.width).eval()
    obs = random_observation(model.backbone.config)
    I = policy.num_iters

    noise = torch.Generator().manual_seed(0)

    @torch.inference_mode()
    def remask(cached: bool = True, num_iters: int = I) -> torch.Tensor:     # as the policy decodes (its header)
        return model.decode(obs, num_iters=num_iters, cached=cached, greedy=policy.greedy,
                            temperature=policy.temperature, generator=noise)

    @torch.inference_mode()
    def autoregressive() -> torch.Tensor:
        return ar.decode(model.backbone(obs))

    @torch.inference_mode()
    def regress() -> torch.Tensor:
        return regression(model.backbone(obs))

    all_threads = torch.get_num_threads()
    result: dict = {"T": cfg.T, "D": cfg.D, "num_iters": I, "execute": policy.execute, "repeats": repeats,
                    "threads_all": all_threads}
    onnx = _onnx_decoders(model, (1, all_threads))
    for label, threads in (("1_thread", 1), ("all_threads", all_threads)):
        fns = {"remask_ms": remask, "naive_remask_ms": lambda: remask(cached=False), "ar_ms": autoregressive,
               "regression_ms": regress, "host_reference_ms": host_reference_work}
        if onnx:
            fns["remask_onnx_ms"] = lambda d=onnx[threads]: d.decode(obs, I, policy.temperature, policy.greedy,
                                                                       generator=noise)
        timed = interleaved_median_ms(fns, repeats, 5, threads)
        result[label] = {name: stats["median"] for name, stats in timed.items()}
    one = result["1_thread"]
    result.update(one)                       # the headline keys: one thread, default I
    result["remask_vs_ar_speedup"] = one["ar_ms"] / one["remask_ms"]
    result["cached_vs_naive_speedup"] = one["naive_remask_ms"] / one["remask_ms"]
    robot_seconds = policy.execute * control_timestep
    result["realtime_factor"] = one["remask_ms"] / 1000 / robot_seconds
    if onnx:
        result["onnx_vs_eager_speedup"] = one["remask_ms"] / one["remask_onnx_ms"]
        result["realtime_factor_onnx"] = one["remask_onnx_ms"] / 1000 / robot_seconds
    by_iters = interleaved_median_ms({str(i): lambda i=i: remask(num_iters=i) for i in iters}, max(10, repeats // 5), 2, 1)
    result["remask_ms_by_iters"] = {i: stats["median"] for i, stats in by_iters.items()}
    g = torch.Generator().manual_seed(0)
    batch = random_observation(model.backbone.config, train_batch)
    targets = torch.randint(0, cfg.num_bins, (train_batch, cfg.T, cfg.D), generator=g)
    actions = policy.tokenizer.decode(targets)            # the normalised chunk, for the auxiliary loss
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def train_step() -> None:
        loss = model.loss(batch, targets, generator=g, actions=actions)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    model.train()
    step_ms = median_ms(train_step, max(5, repeats // 10), 2, all_threads)["median"]
    model.eval()
    result["train_steps_per_s"] = {"batch": train_batch, "threads": all_threads, "value": 1000 / step_ms}
    result["peak_memory_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return result


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--scales", nargs="+", choices=SCALE_NAMES, default=[],
                        help="also time ReMask, autoregressive and regression decoding at these model sizes "
                             "(experiments/scales.py) and fit the cost model (utils/cost_model.py)")
    parser.add_argument("--scale-batches", nargs="+", type=int, default=[1, 10])
    parser.add_argument("--scale-repeats", type=int, default=5)
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.scale_repeats < 1 or min(args.scale_batches) < 1:
        parser.error("--repeats, --scale-repeats and --scale-batches must be positive")
    require_writable(parser, [args.json])
    policy, _ = TSMaskPolicy.load(args.checkpoint)
    control_timestep = interface(trained_tasks(args.checkpoint)[0]).control_timestep
    scales = run_scales(policy.model, args.scales, policy.num_iters, tuple(args.scale_batches),
                        (1, torch.get_num_threads()), args.scale_repeats) if args.scales else {}
    result = run_bench(policy, args.repeats, control_timestep=control_timestep)
    result["control_timestep_s"] = control_timestep
    result.update(scales)
    result["checkpoint"] = os.path.relpath(args.checkpoint)        # no machine-specific prefix in the JSON
    result["checkpoint_sha256"] = hashlib.sha256(args.checkpoint.read_bytes()).hexdigest()
    result["command"] = "python -m tsmask_lite.bench " + " ".join(sys.argv[1:] if argv is None else argv)
    print(json.dumps({k: v for k, v in result.items() if not isinstance(v, dict)}, indent=1))
    if args.json:
        write_json_atomic(args.json, result)


if __name__ == "__main__":
    main()
