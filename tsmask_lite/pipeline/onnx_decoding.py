"""ReMask decoding through ONNX Runtime: the same tokens as the eager path, in fewer milliseconds.

At batch 1 on a CPU a chunk is mostly per-operation overhead (``utils/cost_model.py``, notebook 09):
hundreds of small aten operations and Python module calls per pass. ONNX Runtime runs an exported
graph with fused kernels and no Python per operation. ``OnnxReMask`` exports the whole of
``TSMaskModel.decode(..., cached=True)`` as one graph: the VLM and every block's AQ/task keys and
values once, then the ReMask iterations (``decoding.remask_decode``: the expert passes, sampling,
confidences, re-masking), unrolled, since their counts are fixed by I. One ``run`` call per chunk.
ONNX Runtime's time then goes per graph node (a few microseconds each here), so the expert passes are
exported in a form with fewer nodes (``_ExportedExpert``: one projection for q, k, v and q, k with
RoPE's feature pairs swapped, one ``MultiHeadAttention`` node per block, the tokens as rows, the
position embeddings added once per chunk) and the re-masking ranks with ``TopK``
(``_lowest_k_by_topk``): 890 nodes after ONNX Runtime's fusions on the shipped policy, where
exporting the eager modules as they are gives 1,529.

Sampling draws its uniform numbers in torch, before the graph runs, with the same calls in the same
order as the eager path (``decoding.draw_uniform``), turns them into Gumbel noise there with the eager
path's operations (``decoding.gumbel_noise``, one call for all iterations instead of four graph nodes
each), and passes the noise in; so greedy and sampled
decoding give the eager path's tokens whenever float rounding does not split a tie (the graph's
logits differ from eager ones by about 1e-6). The graph also returns whether every pass's logits
were finite (their sums are), the check the eager path makes between passes. Optional: needs ``pip install -e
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

import tsmask_lite.decoding as decoding
from tsmask_lite.action_expert import ActionExpert
from tsmask_lite.bridge import BridgeBlock, ConditionKV, RotaryEmbedding
from tsmask_lite.decoding import draw_uniform, gumbel_noise, remask_counts, remask_decode
from tsmask_lite.model import TSMaskModel
from tsmask_lite.utils.runtime import layers_op_by_op
from tsmask_lite.vlm import LiteVLM


class _ExportedAttention(torch.autograd.Function):
    """softmax(q K^T scale + bias) V over the keys [chunk's AQ/task keys, the action tokens' own], in
    the export as one ONNX Runtime ``MultiHeadAttention`` node (com.microsoft domain), the chunk's
    keys and values as its ``past_key`` / ``past_value``. q, k, v (B, N, W); ``past_keys``,
    ``past_values`` (B, H, N_c, hd); ``bias`` (B, 1, N, N_c + N), additive. Returns (B, N, W)."""

    @staticmethod
    def forward(ctx, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, bias: torch.Tensor,  # noqa: ARG004
                past_keys: torch.Tensor, past_values: torch.Tensor, num_heads: int, scale: float) -> torch.Tensor:
        b, n, w = q.shape

        def heads(x: torch.Tensor) -> torch.Tensor:
            return x.view(b, n, num_heads, w // num_heads).transpose(1, 2)

        keys, values = torch.cat([past_keys, heads(k)], dim=2), torch.cat([past_values, heads(v)], dim=2)
        return _attention_products(heads(q), keys, values, attn_mask=bias, scale=scale).transpose(1, 2).reshape(b, n, w)

    @staticmethod
    def symbolic(g, q, k, v, bias, past_keys, past_values, num_heads: int, scale: float):
        # inputs 3 and 4 (projection bias, key padding mask) are empty: ``_with_attention_gaps`` adds them
        # with ``past_key`` given, ONNX Runtime attends to it only where the node also has the outputs
        # present_key and present_value (past and new keys together), so they are declared, unused
        out, _, _ = g.op("com.microsoft::MultiHeadAttention", q, k, v, bias, past_keys, past_values,
                         num_heads_i=num_heads, scale_f=scale, outputs=3)
        out.setType(q.type())                       # the output has the query's shape and type
        return out


def _with_attention_gaps(graph: bytes) -> bytes:
    """The exported graph with ``MultiHeadAttention``'s unused inputs 3 and 4 left empty, as its
    schema orders them (query, key, value, bias, key_padding_mask, attention_bias, past_key, past_value)."""
    import onnx

    model = onnx.load_from_string(graph)
    for node in model.graph.node:
        if node.op_type == "MultiHeadAttention":
            q, k, v, bias, past_keys, past_values = node.input
            del node.input[:]
            node.input.extend([q, k, v, "", "", bias, past_keys, past_values])
    return model.SerializeToString()


class _ExportedBlock(nn.Module):
    """``BridgeBlock.forward`` on the action tokens as (B * N, W) rows, in fewer graph nodes, the same
    function float rounding apart: q_proj and kv_self as one product that also yields (q, k) @ swap,
    so RoPE (``RotaryEmbedding.swap_form``, the positions fixed at 0..N-1) is one multiply-add, and the
    attention one ``_ExportedAttention``."""

    def __init__(self, block: BridgeBlock, num_tokens: int) -> None:
        super().__init__()
        attn = block.attn
        self.block, self.num_tokens = block, num_tokens
        self.num_heads, self.scale = attn.num_heads, 1 / math.sqrt(attn.head_dim)
        cos, sin, swap = attn.rope.tables(num_tokens, torch.float32, torch.device("cpu"))
        swap = torch.block_diag(*[swap] * attn.num_heads)          # per head, over the full width: exact
        w_q, b_q = attn.q_proj.weight.T, attn.q_proj.bias
        w_k, w_v = attn.kv_self.weight.T.chunk(2, dim=1)
        b_k, b_v = attn.kv_self.bias.chunk(2)
        with torch.no_grad():
            self.register_buffer("qkv_weight", torch.cat([w_q, w_k, w_q @ swap, w_k @ swap, w_v], 1).T.contiguous())
            self.register_buffer("qkv_bias", torch.cat([b_q, b_k, b_q @ swap, b_k @ swap, b_v]))
        self.register_buffer("cos", cos.repeat(1, 2 * attn.num_heads))     # (N, 2W): for q and k side by side
        self.register_buffer("sin", sin.repeat(1, 2 * attn.num_heads))

    def forward(self, x: torch.Tensor, condition: ConditionKV, bias: torch.Tensor) -> torch.Tensor:
        """x (B * N, W) -> (B * N, W); ``bias`` from ``attention_bias``."""
        w = self.block.attn.width
        qkv = F.linear(self.block.norm_attn(x), self.qkv_weight, self.qkv_bias).view(-1, self.num_tokens, 5 * w)
        qk, qk_swapped, v = qkv.split([2 * w, 2 * w, w], dim=-1)
        q, k = (qk * self.cos + qk_swapped * self.sin).chunk(2, dim=-1)
        z = _ExportedAttention.apply(q, k, v, bias, condition.keys, condition.values, self.num_heads, self.scale)
        x = x + self.block.attn.out_proj(z.reshape(x.shape))
        return x + self.block.ffn(self.block.norm_ffn(x))


def attention_bias(condition: ConditionKV, num_tokens: int) -> torch.Tensor:
    """(B, 1, N, N_c + N) for ``_ExportedAttention``: -inf at padded task keys, 0 elsewhere."""
    batch = condition.keys.shape[0]
    padded = (torch.zeros(batch, condition.keys.shape[2], dtype=torch.bool) if condition.key_padding is None
              else condition.key_padding)
    bias = torch.zeros((), dtype=condition.keys.dtype).masked_fill(F.pad(padded, (0, num_tokens)), float("-inf"))
    return bias[:, None, None, :].expand(-1, 1, num_tokens, -1)


class _ExportedExpert(nn.Module):
    """``ActionExpert.forward`` with each block an ``_ExportedBlock``: logits (B, T, D, V)."""

    def __init__(self, expert: ActionExpert) -> None:
        super().__init__()
        cfg = self.config = expert.config
        self.expert = expert
        self.blocks = nn.ModuleList([_ExportedBlock(block, cfg.T * cfg.D) for block in expert.blocks])

    def offsets(self, condition: list[ConditionKV]) -> torch.Tensor:
        """What ``forward`` adds to each token's embedding, (B * T * D, W), once per chunk: the time and
        dimension embeddings, and the AQ summary where the expert has one."""
        cfg, expert, batch = self.config, self.expert, condition[0].keys.shape[0]
        positions = (expert.time_embedding.weight[:, None, :] + expert.dim_embedding.weight[None, :, :])
        offsets = positions.reshape(1, cfg.T * cfg.D, -1).expand(batch, -1, -1)
        if condition[0].aq_summary is not None:
            offsets = offsets + condition[0].aq_summary[:, None, :]
        return offsets.reshape(batch * cfg.T * cfg.D, -1)

    def forward(self, tokens: torch.Tensor, condition: list[ConditionKV], biases: list[torch.Tensor],
                offsets: torch.Tensor) -> torch.Tensor:
        """Logits for token grids (B, T, D); ``biases`` from ``attention_bias``, ``offsets`` from ``offsets``."""
        cfg, b = self.config, tokens.shape[0]
        x = self.expert.token_embedding(tokens).view(b * cfg.T * cfg.D, -1) + offsets
        for block, cond, bias in zip(self.blocks, condition, biases):
            x = block(x, cond, bias)
        return self.expert.head(x).view(b, cfg.T, cfg.D, cfg.num_bins)


class _DecodeGraph(nn.Module):
    """Observation tensors in a fixed order (then, when sampling, the iterations' Gumbel noise)
    -> the token grids and whether every expert pass's logits were finite."""

    def __init__(self, model: TSMaskModel, keys: list[str], num_iters: int, temperature: float, greedy: bool,
                 rule: str) -> None:
        super().__init__()
        self.model, self.keys, self.expert = model, keys, _ExportedExpert(model.expert)
        self.num_iters, self.temperature, self.greedy, self.rule = num_iters, temperature, greedy, rule

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        batch = dict(zip(self.keys, inputs))
        gumbel = None if self.greedy else inputs[len(self.keys)]
        condition = self.model.expert.condition(self.model.backbone(batch))
        cfg = self.model.expert.config
        biases = [attention_bias(cond, cfg.T * cfg.D) for cond in condition]
        offsets = self.expert.offsets(condition)
        sums = []

        def predict(tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
            logits = self.expert(tokens, condition, biases, offsets)
            sums.append(logits.sum())       # finite exactly when every logit is (|logits| far below 1e34)
            return logits

        tokens = remask_decode(predict, batch["instruction_ids"].shape[0], cfg.T, cfg.D, self.num_iters,
                               mask_id=self.model.mask_id, temperature=self.temperature, greedy=self.greedy,
                               rule=self.rule, gumbel=gumbel)
        return tokens, torch.isfinite(torch.stack(sums)).all()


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
    """While exporting, the VLM's attention as its three products: the exporter's own translation of
    ``scaled_dot_product_attention`` adds guards for rows with every key masked (none here: a VLM token
    always sees the image tokens), nodes ONNX Runtime would run for nothing."""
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
    than these four operations (the AQ and task keys; ``_ExportedBlock`` folds the action tokens')."""
    ropes = {m: m.swap_form for m in module.modules() if isinstance(m, RotaryEmbedding)}
    for rope in ropes:
        rope.swap_form = True
    try:
        yield
    finally:
        for rope, form in ropes.items():
            rope.swap_form = form


def _lowest_k_by_topk(scores: torch.Tensor, k: int, stable: bool = True) -> torch.Tensor:
    """``masking.lowest_k`` (stable, ``k`` an int) as ONNX's ``TopK`` of the k smallest and a scatter:
    four graph nodes where the pairwise rank takes twelve. ONNX specifies that ``TopK`` breaks ties by
    the lower index, the stable rank's rule, so ONNX Runtime selects the same entries; torch's own
    ``topk``, which runs while tracing, does not promise that."""
    if not stable or not isinstance(k, int):
        raise ValueError("the exported ranking is the stable one, with a fixed count")
    mask = torch.zeros_like(scores, dtype=torch.bool)
    if k == 0:
        return mask
    chosen = scores.topk(k, dim=-1, largest=False).indices
    return mask.scatter(-1, chosen, torch.ones_like(chosen, dtype=torch.bool))


@contextlib.contextmanager
def _ranking_by_topk() -> Iterator[None]:
    """While exporting, ``decoding.remask_decode`` ranks its confidences with ``_lowest_k_by_topk``."""
    original = decoding.lowest_k
    decoding.lowest_k = _lowest_k_by_topk
    try:
        yield
    finally:
        decoding.lowest_k = original


def _export(module: nn.Module, args: tuple[torch.Tensor, ...], names: list[str]) -> bytes:
    buffer = io.BytesIO()
    with layers_op_by_op(), _attention_as_products(), _rope_swap_form(module), _ranking_by_topk(), \
            warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")                      # the exporter's deprecation and tracer notices
        torch.onnx.export(module, args, buffer, input_names=names, output_names=["tokens", "finite"],
                          opset_version=17, dynamo=False, custom_opsets={"com.microsoft": 1})
    return _with_attention_gaps(buffer.getvalue())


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
