"""ReMask decoding through ONNX Runtime: the same tokens as the eager path, in fewer milliseconds.

At batch 1 on a CPU a chunk is mostly per-operation overhead (``utils/cost_model.py``, notebook 09):
hundreds of small aten operations and Python module calls per pass. ONNX Runtime runs an exported
graph with fused kernels and no Python per operation. ``OnnxReMask`` exports the whole of
``TSMaskModel.decode(..., cached=True)`` as one graph: the VLM and every block's AQ/task keys and
values once, then the ReMask iterations (``decoding.remask_decode``: the expert passes, sampling,
confidences, re-masking), unrolled, since their counts are fixed by I. One ``run`` call per chunk.

Sampling draws its uniform numbers in torch, before the graph runs, with the same calls in the same
order as the eager path (``decoding.draw_uniform``), turns them into Gumbel noise there with the eager
path's operations (``decoding.gumbel_noise``, one call for all iterations instead of four graph nodes
each), and passes the noise in; so greedy and sampled
decoding give the eager path's tokens whenever float rounding does not split a tie (the graph's
logits differ from eager ones by about 1e-6). The graph also returns whether every pass's logits
were finite, the check the eager path makes between passes. Optional: needs ``pip install -e
'.[onnx]'`` (``onnxruntime``, ``onnx``). The graph is exported with torch's TorchScript-based
exporter, which traces one example; the example has a padded instruction, so the traced graph keeps
the padding mask for every input.
"""

from __future__ import annotations

import contextlib
import io
import math
import warnings
from collections.abc import Iterator

import torch
from torch import nn
from torch.nn import functional as F

from tsmask_lite.bridge import RotaryEmbedding
from tsmask_lite.decoding import draw_uniform, gumbel_noise, remask_counts, remask_decode
from tsmask_lite.model import TSMaskModel
from tsmask_lite.utils.runtime import layers_op_by_op
from tsmask_lite.vlm import LiteVLM


class _DecodeGraph(nn.Module):
    """Observation tensors in a fixed order (then, when sampling, the iterations' Gumbel noise)
    -> the token grids and whether every expert pass's logits were finite."""

    def __init__(self, model: TSMaskModel, keys: list[str], num_iters: int, temperature: float, greedy: bool,
                 rule: str) -> None:
        super().__init__()
        self.model, self.keys = model, keys
        self.num_iters, self.temperature, self.greedy, self.rule = num_iters, temperature, greedy, rule

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        batch = dict(zip(self.keys, inputs))
        gumbel = None if self.greedy else inputs[len(self.keys)]
        condition = self.model.expert.condition(self.model.backbone(batch))
        finite = []

        def predict(tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
            logits = self.model.expert(tokens, condition)
            finite.append(torch.isfinite(logits).all())
            return logits

        cfg = self.model.expert.config
        tokens = remask_decode(predict, batch["instruction_ids"].shape[0], cfg.T, cfg.D, self.num_iters,
                               mask_id=self.model.mask_id, temperature=self.temperature, greedy=self.greedy,
                               rule=self.rule, gumbel=gumbel)
        return tokens, torch.stack(finite).all()


def _example(model: TSMaskModel, batch: int) -> dict[str, torch.Tensor]:
    """An observation batch of the model's input shape whose instructions end in padding."""
    cfg = model.backbone.config
    example = {cam: torch.zeros(batch, 3, cfg.image_size, cfg.image_size, dtype=torch.uint8) for cam in cfg.cameras}
    example["proprio"] = torch.zeros(batch, cfg.proprio_dim)
    example["instruction_ids"] = torch.ones(batch, cfg.max_words, dtype=torch.long)
    example["instruction_padding"] = torch.zeros(batch, cfg.max_words, dtype=torch.bool)
    example["instruction_padding"][:, -1] = True
    return example


def _attention_products(query: torch.Tensor, key: torch.Tensor, value: torch.Tensor,
                        attn_mask: torch.Tensor | None = None, dropout_p: float = 0.0, is_causal: bool = False,
                        scale: float | None = None, enable_gqa: bool = False) -> torch.Tensor:
    """``F.scaled_dot_product_attention`` written out: softmax(q k^T scale + mask) v, the mask bool
    (True: may attend) or additive."""
    if dropout_p or is_causal or enable_gqa:
        raise ValueError("the exported attention has no dropout, causal mask or grouped heads")
    logits = query * (1 / math.sqrt(query.shape[-1]) if scale is None else scale) @ key.transpose(-1, -2)
    if attn_mask is not None:
        logits = logits + (torch.zeros((), dtype=logits.dtype).masked_fill(~attn_mask, float("-inf"))
                           if attn_mask.dtype == torch.bool else attn_mask)
    return logits.softmax(dim=-1) @ value


@contextlib.contextmanager
def _attention_as_products() -> Iterator[None]:
    """While exporting, attention as its three products: the exporter's own translation of
    ``scaled_dot_product_attention`` adds guards for rows with every key masked (none here: an action
    token always sees its grid, a VLM token the image tokens): about 180 more graph nodes per chunk and
    about 10% more time in ONNX Runtime."""
    original = F.scaled_dot_product_attention
    F.scaled_dot_product_attention = _attention_products
    try:
        yield
    finally:
        F.scaled_dot_product_attention = original


@contextlib.contextmanager
def _rope_swap_form(module: nn.Module) -> Iterator[None]:
    """While exporting, every RoPE of ``module`` rotates as ``x cos + (x @ swap) sin``
    (``RotaryEmbedding.swap_form``): ONNX Runtime ran the eager form's ``Einsum`` about 4x slower
    than these four operations, and a chunk has 48 rotations."""
    ropes = {m: m.swap_form for m in module.modules() if isinstance(m, RotaryEmbedding)}
    for rope in ropes:
        rope.swap_form = True
    try:
        yield
    finally:
        for rope, form in ropes.items():
            rope.swap_form = form


def _export(module: nn.Module, args: tuple[torch.Tensor, ...], names: list[str]) -> bytes:
    buffer = io.BytesIO()
    with layers_op_by_op(), _attention_as_products(), _rope_swap_form(module), warnings.catch_warnings(), \
            torch.no_grad():
        warnings.simplefilter("ignore")                      # the exporter's deprecation and tracer notices
        torch.onnx.export(module, args, buffer, input_names=names, output_names=["tokens", "finite"],
                          opset_version=17, dynamo=False)
    return buffer.getvalue()


def _padded(x: torch.Tensor, size: int, dim: int = 0) -> torch.Tensor:
    """``x`` with copies of its first entry along ``dim`` appended up to ``size`` (rows decode independently)."""
    extra = size - x.shape[dim]
    return x if extra == 0 else torch.cat([x, x.narrow(dim, 0, 1).expand(*[extra if d == dim else -1
                                                                           for d in range(x.dim())])], dim)


class OnnxReMask:
    """ReMask decoding of ``model`` through ONNX Runtime (the module docstring). The graph has static
    shapes, about 1.7x faster than with a dynamic batch axis here, so a batch is padded to the next
    power of two and each such size, with each decoding setting, gets its own graph, exported on
    first use (several seconds)."""

    def __init__(self, model: TSMaskModel, threads: int = 1) -> None:
        """``threads``: ONNX Runtime's intra-op threads. One by default: at the course's size a pass is
        too small to share, and on two cores a second thread made a chunk slower, not faster."""
        import onnxruntime

        if not isinstance(model, TSMaskModel) or not isinstance(model.backbone, LiteVLM):
            raise ValueError("ONNX decoding supports the TS-Mask expert on the lite VLM only")
        self.model = model.eval()
        self.options = onnxruntime.SessionOptions()
        self.options.intra_op_num_threads = threads
        self.options.inter_op_num_threads = 1
        self.options.add_session_config_entry("session.intra_op.allow_spinning", "0")   # no busy-waiting threads
        self.keys = list(_example(model, 1))
        self.sessions: dict[tuple, object] = {}

    def _session(self, batch: int, num_iters: int, temperature: float, greedy: bool, rule: str):
        """The ONNX Runtime session decoding ``batch`` observations with these settings."""
        key = (batch, num_iters, temperature, greedy, rule)
        if key not in self.sessions:
            import onnxruntime

            example = tuple(_example(self.model, batch).values())
            names = list(self.keys)
            if not greedy:
                cfg = self.model.expert.config
                example += (torch.rand(num_iters, batch, cfg.T, cfg.D, cfg.num_bins),)
                names.append("gumbel")
            graph = _export(_DecodeGraph(self.model, self.keys, num_iters, temperature, greedy, rule), example, names)
            self.sessions[key] = onnxruntime.InferenceSession(graph, self.options, providers=["CPUExecutionProvider"])
        return self.sessions[key]

    def decode(self, batch: dict[str, torch.Tensor], num_iters: int = 8, temperature: float = 1.0,
               greedy: bool = False, rule: str = "remask", generator: torch.Generator | None = None) -> torch.Tensor:
        """Token grids (B, T, D), as ``TSMaskModel.decode(..., cached=True)`` gives them."""
        missing = [key for key in self.keys if key not in batch]
        if missing:
            raise KeyError(f"observation batch lacks {missing} (has {sorted(batch)})")
        for cam in self.model.backbone.config.cameras:
            if batch[cam].dtype != torch.uint8:
                raise ValueError(f"ONNX decoding reads uint8 camera images, {cam!r} is {batch[cam].dtype}")
        if temperature <= 0 or not math.isfinite(temperature):
            raise ValueError(f"temperature must be a positive number, got {temperature}")
        cfg = self.model.expert.config
        remask_counts(cfg.T * cfg.D, num_iters, rule)                   # checks num_iters and rule
        size = batch["instruction_ids"].shape[0]
        padded = 1 << (size - 1).bit_length()
        feed = {key: _padded(batch[key], padded).numpy() for key in self.keys}
        if not greedy:            # what each iteration of the eager path draws, in its order
            uniform = torch.stack([draw_uniform((size, cfg.T, cfg.D, cfg.num_bins), generator)
                                   for _ in range(num_iters)])
            feed["gumbel"] = _padded(gumbel_noise(uniform), padded, dim=1).numpy()
        tokens, finite = self._session(padded, num_iters, float(temperature), greedy, rule).run(None, feed)
        if not finite:
            raise ValueError("the model returned NaN or inf logits (ONNX Runtime)")
        return torch.from_numpy(tokens[:size])
