"""A pretrained causal language model as the VLM backbone (the paper uses Qwen2.5-0.5B).

``HFCausalLMBackbone`` wraps any Hugging Face ``*ForCausalLM`` so the action expert can read its
layers exactly as it reads the lite VLM's (the ``Backbone`` interface): camera patches from the
twin image encoder are projected into the LM's embedding space and placed before the instruction's
token embeddings, then the proprioception token and the learnable Action Queries; the LM runs with
``output_hidden_states=True`` and every layer's states are returned (the embedding output dropped).
The LM is causal, so the Action Queries, placed last, attend to everything before them, as in the
paper. Only the LM's decoder stack runs: its vocabulary head is not needed. ``instruction_ids``
must be the LM's own token ids (its tokenizer), padded on the right.

Optional: needs ``pip install -e '.[hf]'`` (``transformers``). Nothing is downloaded unless you call
``from_pretrained``; the tests build a tiny randomly initialised Qwen2 config.
"""

from __future__ import annotations

import torch
from torch import nn

from tsmask_lite.vlm import BackboneOutput, ProprioEncoder, TwinImageEncoder, VLMConfig, _as_float_image


def encoder_options(vlm: VLMConfig) -> dict:
    """The constructor arguments of ``HFCausalLMBackbone`` that ``vlm`` sets: everything but the
    sizes the LM itself decides (vocabulary, width, layers, heads)."""
    return {k: getattr(vlm, k) for k in ("cameras", "image_size", "image_grid", "channels", "proprio_dim",
                                         "num_action_queries", "max_words", "film", "keypoints", "pooling",
                                         "conv_norm", "proprio_mean", "proprio_std", "dropout")}


class HFCausalLMBackbone(nn.Module):
    """A Hugging Face causal LM with camera patches, proprioception and Action Queries as inputs."""

    def __init__(self, lm: nn.Module, cameras: tuple[str, ...] = ("front", "wrist"), image_size: int = 64,
                 image_grid: int = 2, channels: int = 32, proprio_dim: int = 0, num_action_queries: int = 4,
                 max_words: int = 16, **image_options) -> None:
        """``image_options``: other ``VLMConfig`` fields of the image and proprioception encoders
        (``film``, ``pooling``, ``conv_norm``, ``proprio_mean``, ...)."""
        super().__init__()
        self.lm = lm
        width = lm.config.hidden_size
        self.width, self.num_layers = width, lm.config.num_hidden_layers
        self.config = VLMConfig(vocab_size=lm.config.vocab_size, max_words=max_words, cameras=tuple(cameras),
                                image_size=image_size, image_grid=image_grid, channels=channels,
                                proprio_dim=proprio_dim, width=width, num_layers=self.num_layers,
                                num_action_queries=num_action_queries, **image_options)
        self.image_encoder = TwinImageEncoder(self.config) if cameras else None
        self.proprio_proj = ProprioEncoder(self.config) if proprio_dim else None
        self.action_queries = nn.Parameter(torch.randn(num_action_queries, width) * 0.02)
        n_image = len(cameras) * image_grid ** 2
        n_task = n_image + max_words
        n_total = n_task + (1 if proprio_dim else 0) + num_action_queries
        self.register_buffer("task_index", torch.arange(n_task), persistent=False)
        self.register_buffer("aq_index", torch.arange(n_task, n_total), persistent=False)

    @classmethod
    def from_pretrained(cls, name: str, **kwargs) -> HFCausalLMBackbone:
        """Load ``name`` (for example ``"Qwen/Qwen2.5-0.5B"``) with ``transformers`` and wrap it; only
        safetensors weights are read, never pickled ``.bin`` files."""
        from transformers import AutoModelForCausalLM

        return cls(AutoModelForCausalLM.from_pretrained(name, torch_dtype=torch.float32, use_safetensors=True),
                   **kwargs)

    def header(self) -> dict:
        """What a checkpoint needs to rebuild this backbone without the pretrained files: the LM's
        architecture (its config; the weights are in the checkpoint's tensors)."""
        return {"backbone": "hf", "lm_config": self.lm.config.to_dict()}

    @classmethod
    def from_header(cls, header: dict) -> HFCausalLMBackbone:
        """The backbone a checkpoint header describes, randomly initialised (load the state dict next)."""
        from transformers import AutoConfig, AutoModelForCausalLM

        lm_config = dict(header["lm_config"])
        config = AutoConfig.for_model(lm_config.pop("model_type"), **lm_config)
        return cls(AutoModelForCausalLM.from_config(config, torch_dtype=torch.float32),
                   **encoder_options(VLMConfig.from_dict(header["vlm"])))

    def freeze_lm(self, trainable_layers: int = 0) -> None:
        """Freeze the LM's weights except its last ``trainable_layers`` decoder layers (and, with
        any, its final norm); the image encoder, projections and Action Queries stay trainable."""
        for param in self.lm.parameters():
            param.requires_grad_(False)
        if trainable_layers:
            decoder = self.lm.get_decoder()
            for module in (*decoder.layers[-trainable_layers:], decoder.norm):
                for param in module.parameters():
                    param.requires_grad_(True)

    def forward(self, batch: dict[str, torch.Tensor]) -> BackboneOutput:
        """Same batch keys as ``LiteVLM``; returns every LM layer's states."""
        cfg = self.config
        ids, word_pad = batch["instruction_ids"], batch["instruction_padding"]
        if ids.dim() != 2 or ids.shape[1] != cfg.max_words or word_pad.shape != ids.shape:
            raise ValueError(f"instruction_ids and instruction_padding must be (batch, {cfg.max_words}), got "
                             f"{tuple(ids.shape)} and {tuple(word_pad.shape)}")
        b = ids.shape[0]
        words = self.lm.get_input_embeddings()(ids)
        keep = (~word_pad).unsqueeze(-1).float()
        sentence = (words * keep).sum(1) / keep.sum(1).clamp(min=1)
        parts, padding = [], []
        for name in cfg.cameras:
            parts.append(self.image_encoder(_as_float_image(batch[name], name, cfg.image_size), sentence))
            padding.append(torch.zeros(b, cfg.image_grid ** 2, dtype=torch.bool, device=ids.device))
        parts.append(words)
        padding.append(word_pad)
        if self.proprio_proj is not None:
            parts.append(self.proprio_proj(batch["proprio"]).to(words.dtype))
            padding.append(torch.zeros(b, 1, dtype=torch.bool, device=ids.device))
        parts.append(self.action_queries.expand(b, -1, -1).to(words.dtype))
        padding.append(torch.zeros(b, cfg.num_action_queries, dtype=torch.bool, device=ids.device))
        pad = torch.cat(padding, dim=1)
        # the decoder stack only: the LM head's vocabulary logits are never used (151,936 of them per token
        # for Qwen2.5, more arithmetic than a decoder layer)
        out = self.lm.get_decoder()(inputs_embeds=torch.cat(parts, dim=1), attention_mask=(~pad).long(),
                                    output_hidden_states=True)
        return BackboneOutput(list(out.hidden_states[1:]), self.task_index, self.aq_index, pad)
