"""ReMask through ONNX Runtime gives the eager path's tokens (greedy and sampled), and the policy runs on it."""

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


@pytest.mark.parametrize("batch", [1, 3])
def test_onnx_decoding_gives_the_eager_tokens(batch):
    model, words = tiny_model()
    model.eval()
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
    assert not any(m.swap_form for m in model.modules() if isinstance(m, RotaryEmbedding))   # eager unchanged
