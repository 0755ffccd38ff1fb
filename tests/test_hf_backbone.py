"""The Hugging Face causal-LM backbone, on a tiny randomly initialised Qwen2 (nothing downloaded)."""

import math
from pathlib import Path

import pytest
import torch

from helpers import INSTRUCTIONS
from tsmask_lite.action_expert import ActionExpert, ExpertConfig
from tsmask_lite.hf_backbone import HFCausalLMBackbone
from tsmask_lite.instruction import WordTokenizer
from tsmask_lite.model import TSMaskModel


def tiny_qwen2(vocab_size=64):
    from transformers import Qwen2Config, Qwen2ForCausalLM

    torch.manual_seed(0)
    config = Qwen2Config(vocab_size=vocab_size, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                         num_attention_heads=4, num_key_value_heads=2, max_position_embeddings=64)
    return Qwen2ForCausalLM(config)


def batch(words, n=3):
    g = torch.Generator().manual_seed(0)
    ids, pad = words.encode([INSTRUCTIONS[i % len(INSTRUCTIONS)] for i in range(n)])
    return {"front": torch.randint(0, 256, (n, 3, 32, 32), generator=g, dtype=torch.uint8),
            "wrist": torch.randint(0, 256, (n, 3, 32, 32), generator=g, dtype=torch.uint8),
            "proprio": torch.randn(n, 4, generator=g), "instruction_ids": ids, "instruction_padding": pad}


def test_qwen2_serves_as_the_backbone_of_the_ts_mask_model():
    words = WordTokenizer.from_texts(INSTRUCTIONS)          # ids stand in for Qwen2 token ids here
    backbone = HFCausalLMBackbone(tiny_qwen2(), image_size=32, channels=8, proprio_dim=4, num_action_queries=2,
                                  max_words=words.max_len)
    obs = batch(words)
    out = backbone(obs)
    assert out.num_layers == 2 and out.hidden_states[0].shape == (3, len(backbone.aq_index) + len(backbone.task_index), 32)
    model = TSMaskModel(backbone, ActionExpert(ExpertConfig(T=4, D=3, width=32, num_heads=4, num_layers=2, cond_width=32)))
    targets = torch.randint(0, 256, (3, 4, 3))
    model.loss(obs, targets, generator=torch.Generator().manual_seed(0))["loss"].backward()
    lm_grads = [p.grad for p in backbone.lm.parameters() if p.grad is not None]
    assert lm_grads and any(g.abs().sum() > 0 for g in lm_grads), "gradients reach the language model"
    tokens = model.decode(obs, num_iters=4, greedy=True)
    assert tokens.shape == (3, 4, 3) and (tokens < 256).all()


def test_action_queries_see_the_instruction_through_the_causal_lm():
    words = WordTokenizer.from_texts(INSTRUCTIONS)
    backbone = HFCausalLMBackbone(tiny_qwen2(), image_size=32, channels=8, proprio_dim=4, num_action_queries=2,
                                  max_words=words.max_len).eval()
    obs = batch(words, n=2)
    other = dict(obs)
    other["instruction_ids"], other["instruction_padding"] = words.encode([INSTRUCTIONS[2], INSTRUCTIONS[2]])
    with torch.no_grad():
        a, b = backbone(obs).hidden_states[-1], backbone(other).hidden_states[-1]
    aq = backbone.aq_index
    assert not torch.allclose(a[0, aq], b[0, aq]), "the last tokens (AQ) change with the instruction"


def test_from_pretrained_reads_safetensors_and_never_pickled_weights(tmp_path):
    tiny_qwen2().save_pretrained(tmp_path / "safe", safe_serialization=True)
    backbone = HFCausalLMBackbone.from_pretrained(str(tmp_path / "safe"))
    assert isinstance(backbone, HFCausalLMBackbone)
    model = tiny_qwen2()
    model.config.save_pretrained(tmp_path / "pickled")
    torch.save(model.state_dict(), tmp_path / "pickled" / "pytorch_model.bin")     # pickled weights only
    with pytest.raises(OSError):
        HFCausalLMBackbone.from_pretrained(str(tmp_path / "pickled"))


def tiny_qwen2_folder(folder):
    """A tiny random Qwen2 and a Qwen2 tokenizer (byte-level BPE trained on the sample data's
    instructions), saved the way a Hugging Face model folder is, safetensors weights included."""
    import json

    from tokenizers import ByteLevelBPETokenizer
    from transformers import Qwen2Tokenizer

    texts = json.loads((Path("data/sample") / "manifest.json").read_text())["instructions"]
    bpe = ByteLevelBPETokenizer()
    bpe.train_from_iterator(texts, vocab_size=300, min_frequency=1, special_tokens=["<|endoftext|>"])
    folder.mkdir(parents=True)
    bpe.save_model(str(folder))
    Qwen2Tokenizer(vocab=str(folder / "vocab.json"), merges=str(folder / "merges.txt")).save_pretrained(folder)
    tiny_qwen2(vocab_size=320).save_pretrained(folder, safe_serialization=True)
    return folder


def test_training_on_a_hugging_face_backbone_saves_loads_and_evaluates(tmp_path):
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from tsmask_lite.instruction import InstructionTable
    from tsmask_lite.pipeline.config import TrainConfig
    from tsmask_lite.pipeline.evaluate import evaluate
    from tsmask_lite.pipeline.policy import TSMaskPolicy
    from tsmask_lite.pipeline.train import read_log, train

    folder = tiny_qwen2_folder(tmp_path / "qwen2")
    config = TrainConfig().override(data="data/sample", out=str(tmp_path / "run"), steps=3, batch_size=4,
                                    warmup_steps=1, width=32, num_heads=4, channels=8, num_action_queries=2,
                                    val_episodes_per_task=0, log_every=1, checkpoint_every=3, num_iters=2,
                                    threads=1, backbone=f"hf:{folder}", lm_trainable_layers=1, execute=4,
                                    aq_readout=False)
    policy = train(config, progress=False)
    lm = policy.model.backbone.lm
    frozen = [n for n, p in lm.named_parameters() if not p.requires_grad]
    assert frozen and any(p.requires_grad for p in lm.model.layers[-1].parameters())
    assert not any(p.requires_grad for p in lm.model.layers[0].parameters()), "all but the last layer frozen"
    assert all(math.isfinite(r["loss"]) for r in read_log(tmp_path / "run" / "log.jsonl"))
    loaded, meta = TSMaskPolicy.load(tmp_path / "run" / "policy.safetensors")     # no tokenizer or LM files needed
    assert meta["backbone"] == "hf" and isinstance(loaded.words, InstructionTable)
    for name, value in loaded.model.state_dict().items():
        torch.testing.assert_close(value, policy.model.state_dict()[name], rtol=0, atol=0)
    summary = evaluate(tmp_path / "run" / "policy.safetensors", ["object/red_cube_in_bin"], 1, progress=False)
    assert summary["episodes"] == 1 and 0 <= summary["average_success"] <= 1
    with pytest.raises(ValueError, match="not in this policy's table"):
        loaded.words.encode(["stack the purple cube"])
    with pytest.raises(ValueError, match="aq_readout belongs to the lite VLM"):
        config.override(aq_readout=True).validate()
    with pytest.raises(ValueError, match="separate_encoders belongs to the lite VLM"):
        config.override(separate_encoders=True).validate()
    with pytest.raises(ValueError, match="backbone must be 'lite' or 'hf:PATH'"):
        config.override(backbone="qwen").validate()
