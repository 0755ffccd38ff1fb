"""ReMask decoding through ONNX Runtime: the same tokens as the eager path, in fewer milliseconds.

At batch 1 on a CPU a chunk is mostly per-operation overhead (``utils/cost_model.py``, notebook 09):
hundreds of small aten operations and Python module calls per pass. ONNX Runtime runs an exported
graph with fused attention and normalisation kernels and no Python per operation. ``OnnxReMask``
exports two graphs of a ``TSMaskModel`` on the lite VLM:

* the condition: observation batch -> every expert block's AQ/task keys, values and attention mask
  (and the AQ summary), run once per chunk, as the eager path runs the VLM once;
* one expert pass: token grid + the condition -> logits (B, T, D, V), run once per new grid.

The ReMask iterations themselves (``decoding.remask_decode``: sampling, confidences, re-masking) stay
in torch, with the same random stream, so greedy and sampled decoding give the same tokens as the
eager path whenever float rounding does not split a tie (the graphs' logits differ from eager ones
by about 1e-6). Optional: needs ``pip install -e '.[onnx]'`` (``onnxruntime``, ``onnx``). The graphs
are exported with torch's TorchScript-based exporter, which traces one example; the example has a
padded instruction, so the traced graph keeps the padding mask for every input.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import replace

import torch
from torch import nn

from tsmask_lite.bridge import ConditionKV
from tsmask_lite.decoding import remask_decode
from tsmask_lite.model import TSMaskModel
from tsmask_lite.utils.runtime import layers_op_by_op
from tsmask_lite.vlm import LiteVLM


class _ConditionGraph(nn.Module):
    """Observation tensors in a fixed order -> the flat per-block condition tensors."""

    def __init__(self, model: TSMaskModel, keys: list[str]) -> None:
        super().__init__()
        self.model, self.keys = model, keys

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        conditions = self.model.expert.condition(self.model.backbone(dict(zip(self.keys, inputs))))
        flat = tuple(t for c in conditions for t in (c.keys, c.values, c.attn_mask))
        return flat + ((conditions[0].aq_summary,) if conditions[0].aq_summary is not None else ())


class _ExpertGraph(nn.Module):
    """A token grid and the flat condition tensors -> one expert pass's logits."""

    def __init__(self, model: TSMaskModel) -> None:
        super().__init__()
        self.expert = model.expert

    def forward(self, tokens: torch.Tensor, *flat: torch.Tensor) -> torch.Tensor:
        n = self.expert.config.num_layers
        conditions = [ConditionKV(flat[3 * i], flat[3 * i + 1], None, attn_mask=flat[3 * i + 2]) for i in range(n)]
        if len(flat) > 3 * n:
            conditions[0] = replace(conditions[0], aq_summary=flat[3 * n])
        return self.expert(tokens, conditions)


def _example(model: TSMaskModel, batch: int) -> dict[str, torch.Tensor]:
    """An observation batch of the model's input shape whose instructions end in padding."""
    cfg = model.backbone.config
    example = {cam: torch.zeros(batch, 3, cfg.image_size, cfg.image_size, dtype=torch.uint8) for cam in cfg.cameras}
    example["proprio"] = torch.zeros(batch, cfg.proprio_dim)
    example["instruction_ids"] = torch.ones(batch, cfg.max_words, dtype=torch.long)
    example["instruction_padding"] = torch.zeros(batch, cfg.max_words, dtype=torch.bool)
    example["instruction_padding"][:, -1] = True
    return example


def _export(module: nn.Module, args: tuple[torch.Tensor, ...], names: list[str], outputs: list[str]) -> bytes:
    buffer = io.BytesIO()
    with layers_op_by_op(), warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")                      # the exporter's deprecation and tracer notices
        torch.onnx.export(module, args, buffer, input_names=names, output_names=outputs, opset_version=17,
                          dynamo=False)
    return buffer.getvalue()


class OnnxReMask:
    """ReMask decoding of ``model`` through ONNX Runtime sessions (the module docstring). The graphs
    have static shapes, about 1.7x faster than with a dynamic batch axis here, so each batch size
    gets its own pair, exported on first use (about a second)."""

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
        self.sessions: dict[int, tuple] = {}

    def _sessions(self, batch: int) -> tuple:
        """(condition session, expert session, condition output names) for ``batch`` observations."""
        if batch not in self.sessions:
            import onnxruntime

            example = _example(self.model, batch)
            condition = _ConditionGraph(self.model, self.keys)
            with torch.no_grad():
                flat = condition(*example.values())
            names = [f"condition_{i}" for i in range(len(flat))]
            cfg = self.model.expert.config
            tokens = torch.full((batch, cfg.T, cfg.D), self.model.mask_id, dtype=torch.long)
            graphs = (_export(condition, tuple(example.values()), self.keys, names),
                      _export(_ExpertGraph(self.model), (tokens, *flat), ["tokens", *names], ["logits"]))
            self.sessions[batch] = (*(onnxruntime.InferenceSession(g, self.options, providers=["CPUExecutionProvider"])
                                      for g in graphs), names)
        return self.sessions[batch]

    def decode(self, batch: dict[str, torch.Tensor], num_iters: int = 8, temperature: float = 1.0,
               greedy: bool = False, rule: str = "remask", generator: torch.Generator | None = None) -> torch.Tensor:
        """Token grids (B, T, D), as ``TSMaskModel.decode(..., cached=True)`` gives them."""
        missing = [key for key in self.keys if key not in batch]
        if missing:
            raise KeyError(f"observation batch lacks {missing} (has {sorted(batch)})")
        for cam in self.model.backbone.config.cameras:
            if batch[cam].dtype != torch.uint8:
                raise ValueError(f"ONNX decoding reads uint8 camera images, {cam!r} is {batch[cam].dtype}")
        size = batch["instruction_ids"].shape[0]
        condition_session, expert_session, names = self._sessions(size)
        condition = dict(zip(names, condition_session.run(None, {key: batch[key].numpy() for key in self.keys})))

        def predict(tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
            return torch.from_numpy(expert_session.run(None, {"tokens": tokens.numpy(), **condition})[0])

        cfg = self.model.expert.config
        return remask_decode(predict, size, cfg.T, cfg.D, num_iters, mask_id=self.model.mask_id,
                             temperature=temperature, greedy=greedy, rule=rule, generator=generator)
