"""ReMask against autoregressive decoding from the course's size to the paper's (``bench --scales``).

Each scale is a TS-Mask model (backbone plus layer-aligned expert) with randomly initialised weights
(latency does not depend on them) and, at the same sizes, the two baseline heads:

* ``course``: the shipped policy's architecture (the lite VLM, width 64, 3 layers; expert width 64);
* ``qwen-6x256``, ``qwen-12x512``: Qwen2-shaped backbones (grouped-query attention, SwiGLU, the
  151,936-token vocabulary) of 6 layers at width 256 and 12 at width 512;
* ``qwen2.5-0.5b``: the paper's backbone shape (Qwen2.5-0.5B's config: 24 layers, width 896, 14
  heads, 2 key-value heads, FFN 4864) through ``HFCausalLMBackbone``.

The paper gives no size for its action expert. Layer alignment fixes its depth (one block per
backbone layer); its width here is half the backbone's (heads of 64 channels), so at the paper's
shape it holds about a fifth of the backbone's parameters. The autoregressive head has the expert's width and depth;
the regression head one hidden layer of the expert's width. All scales keep the course's inputs
(its cameras, 64-pixel images, 2 x 2 patches per camera, the instruction's 16 word slots) and its
8 x 4 action chunk, so only the model's size changes between rows.

Each row times, at each batch size and thread count, one chunk of ReMask (the backbone once, I
expert passes over all T x D tokens, greedy), autoregressive decoding (the backbone once, T x D
one-token passes with a key-value cache, greedy) and regression (the backbone once, one pass), and
profiles each once (``cost_model.profile``) so the cost model can predict it. The lite VLM's
encoder layers run without PyTorch's fused inference fast path here, so every operation that is
timed is one the profile counts (the fast path hides about 20 operations inside one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from tsmask_lite.action_expert import ActionExpert, ExpertConfig
from tsmask_lite.baselines import AutoregressiveHead, RegressionHead
from tsmask_lite.hf_backbone import HFCausalLMBackbone, encoder_options
from tsmask_lite.model import TSMaskModel
from tsmask_lite.utils.cost_model import (
    GPU_SPECS,
    gpu_constants,
    host_benchmarks,
    host_from_medians,
    last_level_cache_bytes,
    profile,
)
from tsmask_lite.utils.runtime import layers_op_by_op
from tsmask_lite.utils.timing import interleaved_median_ms
from tsmask_lite.vlm import VLMConfig

QWEN_VOCAB = 151_936


@dataclass(frozen=True)
class QwenShape:
    """A Qwen2-shaped backbone's sizes."""

    layers: int
    width: int
    heads: int
    kv_heads: int
    ffn: int


QWEN_SHAPES = {
    "qwen-6x256": QwenShape(6, 256, 4, 2, 1024),
    "qwen-12x512": QwenShape(12, 512, 8, 2, 2816),
    "qwen2.5-0.5b": QwenShape(24, 896, 14, 2, 4864),
}
SCALE_NAMES = ("course", *QWEN_SHAPES)


def random_observation(config: VLMConfig, batch: int = 1, seed: int = 0) -> dict[str, torch.Tensor]:
    """A random observation batch of a backbone's input shape (images, proprioception, a full instruction)."""
    g = torch.Generator().manual_seed(seed)
    obs = {cam: torch.randint(0, 256, (batch, 3, config.image_size, config.image_size), generator=g,
                              dtype=torch.uint8) for cam in config.cameras}
    obs["proprio"] = torch.rand(batch, config.proprio_dim, generator=g)
    obs["instruction_ids"] = torch.randint(2, config.vocab_size, (batch, config.max_words), generator=g)
    obs["instruction_padding"] = torch.zeros(batch, config.max_words, dtype=torch.bool)
    return obs


def scale_model(name: str, course: TSMaskModel) -> TSMaskModel:
    """The TS-Mask model of scale ``name``; ``course`` (the shipped architecture) gives the inputs
    and the chunk size every scale keeps. An unknown name is a ValueError listing the known ones."""
    if name == "course":
        return course
    if name not in QWEN_SHAPES:
        raise ValueError(f"unknown scale {name!r}; known: {', '.join(SCALE_NAMES)}")
    from transformers import Qwen2Config, Qwen2ForCausalLM

    shape = QWEN_SHAPES[name]
    torch.manual_seed(0)
    lm = Qwen2ForCausalLM(Qwen2Config(vocab_size=QWEN_VOCAB, hidden_size=shape.width, intermediate_size=shape.ffn,
                                      num_hidden_layers=shape.layers, num_attention_heads=shape.heads,
                                      num_key_value_heads=shape.kv_heads, tie_word_embeddings=True))
    backbone = HFCausalLMBackbone(lm, **encoder_options(course.backbone.config))
    c = course.expert.config
    width = shape.width // 2
    expert = ActionExpert(ExpertConfig(T=c.T, D=c.D, num_bins=c.num_bins, width=width, num_heads=width // 64,
                                       num_layers=shape.layers, cond_width=shape.width, aq_summary=c.aq_summary,
                                       num_aq=c.num_aq))
    return TSMaskModel(backbone, expert)


def _params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def _embedding_params(model: TSMaskModel) -> int:
    backbone = model.backbone
    if isinstance(backbone, HFCausalLMBackbone):
        return _params(backbone.lm.get_input_embeddings())
    return _params(backbone.word_embedding)


def decoders(model: TSMaskModel, num_iters: int) -> tuple[dict[str, Callable[[torch.Tensor], object]], list[nn.Module]]:
    """The three decoders of one scale as functions of an observation batch (greedy, as the module
    docstring says), and the modules whose parameters count as weights."""
    cfg = model.expert.config
    torch.manual_seed(0)
    ar = AutoregressiveHead(cfg.T, cfg.D, cfg.width, cfg.num_layers, cfg.num_heads, cfg.num_bins,
                            memory_width=model.backbone.width).eval()
    regression = RegressionHead(cfg.T, cfg.D, model.backbone.width, hidden=cfg.width).eval()
    model.eval()

    def remask(obs):
        return model.decode(obs, num_iters=num_iters, greedy=True)

    def autoregressive(obs):
        return ar.decode(model.backbone(obs))

    def regress(obs):
        return regression(model.backbone(obs))

    return {"remask_ms": remask, "ar_ms": autoregressive, "regression_ms": regress}, [model, ar, regression]


def bench_scale(name: str, course: TSMaskModel, num_iters: int, batches: tuple[int, ...], threads: tuple[int, ...],
                repeats: int, benchmarks: dict[str, Callable[[], None]]) -> dict:
    """One row of ``scales``: parameters, and per (batch, threads) the three medians in ms beside the
    cost model's prediction, from constants measured by ``benchmarks`` (``cost_model.host_benchmarks``)
    in the same interleaved rounds as the passes; per batch the prediction for each GPU of
    ``GPU_SPECS`` (driven by the first thread count's host); the flat keys are the first batch and
    thread count's."""
    model = scale_model(name, course)
    fns, modules = decoders(model, num_iters)
    cache_bytes = last_level_cache_bytes()
    total = _params(model)
    row: dict = {"name": name, "params": total, "params_non_embedding": total - _embedding_params(model),
                 "backbone_params": _params(model.backbone), "expert_params": _params(model.expert),
                 "num_iters": num_iters, "T": model.T, "D": model.D, "points": [], "gpu_predicted": {}}
    for batch in batches:
        obs = random_observation(model.backbone.config, batch)
        profiles = {key: profile(lambda fn=fn, obs=obs: fn(obs), modules) for key, fn in fns.items()}
        for n in threads:
            calls = {key: lambda fn=fn, obs=obs: fn(obs) for key, fn in fns.items()}
            with torch.inference_mode():
                timed = interleaved_median_ms({**calls, **{f"host:{k}": fn for k, fn in benchmarks.items()}},
                                              repeats, 1, n)
            host = host_from_medians({k: timed[f"host:{k}"]["median"] for k in benchmarks}, n, cache_bytes=cache_bytes)
            point = {"batch": batch, "threads": n, **{key: timed[key]["median"] for key in fns},
                     "profile": {key: p.summary() for key, p in profiles.items()}, "host": host.to_dict(),
                     "predicted_ms": {key: 1e3 * p.predict_s(host) for key, p in profiles.items()}}
            point["ar_vs_remask"] = point["ar_ms"] / point["remask_ms"]
            point["prediction_error"] = {key: point["predicted_ms"][key] / point[key] - 1 for key in fns}
            row["points"].append(point)
            if n != threads[0]:
                continue
            for gpu in GPU_SPECS:
                predicted = {key: 1e3 * p.predict_s(gpu_constants(gpu, host)) for key, p in profiles.items()}
                row["gpu_predicted"].setdefault(gpu, []).append(
                    {"batch": batch, **predicted, "ar_vs_remask": predicted["ar_ms"] / predicted["remask_ms"]})
    row.update({key: row["points"][0][key] for key in fns})       # the flat keys: first batch, first thread count
    return row


def crossover(rows: list[dict], factor: float = 3.0) -> dict:
    """Where the autoregressive time first reaches ``factor`` times ReMask's at batch 1 (the smallest
    such scale, or None), with the largest ratio seen and its scale: measured on one thread, and as
    the cost model predicts for each GPU setting of ``GPU_SPECS``."""
    def summary(pairs: list[tuple[str, float]]) -> dict:
        best = max(pairs, key=lambda pair: pair[1])
        return {"first_scale": next((name for name, ratio in pairs if ratio >= factor), None),
                "max_ratio": best[1], "max_ratio_scale": best[0]}

    measured = summary([(r["name"], p["ar_vs_remask"]) for r in rows for p in r["points"]
                        if p["batch"] == 1 and p["threads"] == 1])
    gpus = {gpu: summary([(r["name"], p["ar_vs_remask"]) for r in rows for p in r["gpu_predicted"][gpu]
                          if p["batch"] == 1]) for gpu in GPU_SPECS}
    return {"factor": factor, "cpu_measured": measured, "gpu_predicted": gpus}


def run_scales(course: TSMaskModel, names: list[str], num_iters: int, batches: tuple[int, ...] = (1, 10),
               threads: tuple[int, ...] = (1,), repeats: int = 5) -> dict:
    """Every scale of ``names``, timed and predicted; ``hosts``: the constants measured beside the
    first scale's first batch, per thread count."""
    unknown = [n for n in names if n not in SCALE_NAMES]
    if unknown:
        raise ValueError(f"unknown scale(s) {', '.join(unknown)}; known: {', '.join(SCALE_NAMES)}")
    benchmarks = host_benchmarks()
    with layers_op_by_op():                               # so the counter sees each operation it times
        rows = [bench_scale(name, course, num_iters, batches, threads, repeats, benchmarks) for name in names]
    hosts = {str(p["threads"]): p["host"] for p in rows[0]["points"] if p["batch"] == batches[0]}
    return {"scales": rows, "hosts": hosts,
            "gpu_specs": GPU_SPECS, "crossover": crossover(rows)}
