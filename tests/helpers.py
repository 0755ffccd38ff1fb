"""Small models and batches shared by the model tests."""

import torch

from tsmask_lite.action_expert import ActionExpert, ExpertConfig
from tsmask_lite.instruction import WordTokenizer
from tsmask_lite.model import TSMaskModel
from tsmask_lite.vlm import LiteVLM, VLMConfig

INSTRUCTIONS = ["pick up the red cube", "put the blue cube in the bin", "stack red on green"]


def tiny_model(T=4, D=3, layers=2, proprio_dim=5, film=True, layer_aligned=True, seed=0,
               separate_encoders=False) -> tuple[TSMaskModel, WordTokenizer]:
    torch.manual_seed(seed)
    words = WordTokenizer.from_texts(INSTRUCTIONS)
    vlm = LiteVLM(VLMConfig(vocab_size=words.size, max_words=words.max_len, image_size=32, channels=8, width=32,
                            num_layers=layers, num_heads=4, num_action_queries=2, proprio_dim=proprio_dim, film=film,
                            separate_encoders=separate_encoders))
    expert = ActionExpert(ExpertConfig(T=T, D=D, width=32, num_heads=4, num_layers=layers, cond_width=32,
                                       layer_aligned=layer_aligned))
    return TSMaskModel(vlm, expert), words


def tiny_batch(words: WordTokenizer, batch=3, proprio_dim=5, seed=0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    ids, pad = words.encode([INSTRUCTIONS[i % len(INSTRUCTIONS)] for i in range(batch)])
    out = {"front": torch.rand(batch, 3, 32, 32, generator=g),
           "wrist": torch.randint(0, 256, (batch, 3, 32, 32), generator=g, dtype=torch.uint8),
           "instruction_ids": ids, "instruction_padding": pad}
    if proprio_dim:
        out["proprio"] = torch.randn(batch, proprio_dim, generator=g)
    return out
