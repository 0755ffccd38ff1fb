"""ReMask through ONNX Runtime gives the eager path's tokens (greedy and sampled), and the policy runs on it."""

from dataclasses import replace

import pytest
import torch

from helpers import tiny_batch, tiny_model
from tsmask_lite.experiments.bench import SHIPPED
from tsmask_lite.pipeline.policy import TSMaskPolicy

pytest.importorskip("onnxruntime")
from tsmask_lite.pipeline.onnx_decoding import OnnxReMask  # noqa: E402


def uint8_batch(words, batch):
    obs = tiny_batch(words, batch)
    obs["front"] = (obs["front"] * 255).to(torch.uint8)
    return obs


def open_gates(model) -> None:
    """Every Bridge gate at 0.7, so the task keys count (the gates start at tanh(0) = 0)."""
    with torch.no_grad():
        for block in model.expert.blocks:
            block.attn.gate.fill_(0.7)


@pytest.mark.parametrize("batch", [1, 3])
def test_onnx_decoding_gives_the_eager_tokens(batch):
    model, words = tiny_model()
    model.eval()
    open_gates(model)
    obs = uint8_batch(words, batch)
    assert obs["instruction_padding"].any()                       # padded instructions: the mask matters
    onnx = OnnxReMask(model, threads=1)
    with torch.inference_mode():
        for greedy, temperature in ((True, 1.0), (False, 1.0), (False, 2.0)):
            eager = model.decode(obs, num_iters=4, greedy=greedy, temperature=temperature,
                                 generator=torch.Generator().manual_seed(7))
            fast = onnx.decode(obs, 4, temperature, greedy, generator=torch.Generator().manual_seed(7))
            assert torch.equal(eager, fast), (greedy, temperature)
    assert {key[0] for key in onnx.sessions} == {1 if batch == 1 else 4}   # batches padded to a power of two


def test_onnx_decoding_breaks_confidence_ties_as_the_eager_path():
    """Every logit equal: every confidence ties, so which tokens are re-masked rests on the tie rule alone
    (the eager path's stable rank, the graph's TopK)."""
    model, words = tiny_model()
    model.eval()
    with torch.no_grad():
        model.expert.head[-1].weight.zero_()
        model.expert.head[-1].bias.zero_()
    obs = uint8_batch(words, 2)
    onnx = OnnxReMask(model, threads=1)
    with torch.inference_mode():               # sampled: greedy would choose token 0 everywhere, whatever is re-masked
        eager, history = model.decode(obs, num_iters=4, return_history=True, generator=torch.Generator().manual_seed(3))
        fast = onnx.decode(obs, 4, 1.0, False, generator=torch.Generator().manual_seed(3))
    assert torch.equal(eager, fast)
    masked = history[1].mask.flatten(1)           # the eager rule: 9 of 12 re-masked at I = 4, the earliest entries
    assert masked[:, :9].all() and not masked[:, 9:].any()


def test_the_shipped_policy_predicts_the_same_actions_on_onnx_runtime():
    eager, _ = TSMaskPolicy.load(SHIPPED)
    fast, _ = TSMaskPolicy.load(SHIPPED, runtime="onnx")
    cfg = eager.model.backbone.config
    g = torch.Generator().manual_seed(0)
    obs = {cam: torch.randint(0, 256, (2, 3, cfg.image_size, cfg.image_size), generator=g, dtype=torch.uint8)
           for cam in cfg.cameras}
    obs["proprio"] = torch.rand(2, cfg.proprio_dim, generator=g)
    obs["instruction_ids"], obs["instruction_padding"] = eager.words.encode(
        ["put the red cube in the bin", "stack the blue cube on the red cube"])
    a = eager.predict_tokens(obs, torch.Generator().manual_seed(1))
    b = fast.predict_tokens(obs, torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    assert fast.predict_tokens(obs, return_history=True)[1]        # the history still comes from the eager path


def test_onnx_decoding_refuses_what_it_cannot_run():
    model, words = tiny_model()
    onnx = OnnxReMask(model)
    obs = tiny_batch(words, 2)
    with pytest.raises(ValueError, match="uint8 camera images, 'front'"):
        onnx.decode(obs)
    del obs["proprio"]
    with pytest.raises(KeyError, match="proprio"):
        onnx.decode(obs)
    with pytest.raises(ValueError, match="temperature must be a positive number"):
        onnx.decode(uint8_batch(words, 1), temperature=0.0)
    with pytest.raises(ValueError, match="runtime must be one of"):
        TSMaskPolicy.load(SHIPPED, runtime="tensorrt")


def test_onnx_decoding_reports_non_finite_logits():
    model, words = tiny_model()
    with torch.no_grad():
        model.expert.head[-1].bias.fill_(float("nan"))
    with pytest.raises(ValueError, match="NaN or inf logits"):
        OnnxReMask(model).decode(uint8_batch(words, 1), 2, greedy=True)


@pytest.mark.parametrize("aq_summary", [False, True])
def test_the_exported_expert_pass_is_the_experts_function(aq_summary):
    from tsmask_lite.action_expert import ActionExpert
    from tsmask_lite.pipeline.onnx_decoding import _ExportedExpert, attention_bias

    model, words = tiny_model()
    if aq_summary:                                 # the shipped recipes' AQ summary (2 queries + proprio)
        model.expert = ActionExpert(replace(model.expert.config, aq_summary=True, num_aq=3))
    model.eval()
    cfg = model.expert.config
    open_gates(model)
    with torch.no_grad():
        condition = model.expert.condition(model.backbone(tiny_batch(words, 3)))
        assert condition[0].key_padding is not None and (condition[0].aq_summary is not None) == aq_summary
        tokens = torch.randint(0, cfg.num_bins + 1, (3, cfg.T, cfg.D), generator=torch.Generator().manual_seed(0))
        exported = _ExportedExpert(model.expert)
        logits = exported(tokens, condition, [attention_bias(c, cfg.T * cfg.D) for c in condition],
                          exported.offsets(condition))
        assert torch.allclose(logits, model.expert(tokens, condition), atol=1e-5, rtol=0)


def test_the_exported_graph_rotates_without_einsum_and_torch_keeps_its_form():
    onnx = pytest.importorskip("onnx")
    from tsmask_lite.bridge import RotaryEmbedding
    from tsmask_lite.pipeline.onnx_decoding import _DecodeGraph, _example, _export

    model, _ = tiny_model()
    model.eval()
    example = _example(model, 1)
    graph = _export(_DecodeGraph(model, list(example), 2, 1.0, True, "remask"), tuple(example.values()), list(example))
    ops = {node.op_type for node in onnx.load_from_string(graph).graph.node}
    assert "Einsum" not in ops and "MatMul" in ops
    assert {"MultiHeadAttention", "TopK"} <= ops                  # the expert's attention, the re-masking's ranking
    assert not any(m.swap_form for m in model.modules() if isinstance(m, RotaryEmbedding))   # eager unchanged
