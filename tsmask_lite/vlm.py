r"""The lite VLM: a small backbone with the paper's shape, trained from scratch (Sec. "Multimodal VLM encoding").

At each step the paper's VLM reads :math:`(I^v_t, I^g_t, \mathcal{L}_t, AQ_t)`: a third-view image, a
gripper (wrist) image, the instruction and learnable Action Query tokens, and returns the hidden
states of all L layers, :math:`\mathbf{H} = \{H^{(l)}\}_{l=1}^{L}`. The paper fuses DINOv2 and SigLIP
features per image with an MLP projector into a Qwen2.5-0.5B. Here, at small scale:

* each camera image goes through two small CNN branches (a 3x3 conv stack and an 8x8 patchifier,
  standing in for the paper's two vision encoders), concatenated per patch and projected by an MLP;
  the cameras share these weights, or each has its own (``separate_encoders=True``; the paper
  encodes its two views with the same encoders);
* **deviation from the paper:** the CNN branches are FiLM-conditioned on the instruction and the
  pooled instruction embedding is added to every token (``film=True``). A 0.5B language model fuses
  language and vision by attention; a tiny model trained from scratch learned to ignore the
  instruction without this (docs/design.md, section 4.2). ``film=False`` turns it off for comparison;
* the instruction is embedded word by word (``instruction.WordTokenizer``), proprioception is one
  token (standardised with the training data's statistics, ``ProprioEncoder``), the Action Queries
  are appended, and L bidirectional transformer layers follow;
* ``aq_readout=True`` (on in the training defaults, off in a bare ``VLMConfig``; a course-scale addition): the Action Queries start from a
  linear read-out of all vision tokens, so the AQ stream knows *which* token saw what. Measured on
  one task (``object/red_cube_in_bin``, 900 steps, L1 regression of the next action from the AQ
  states, ``python -m tsmask_lite.experiments.probe``): the training x error stays at 0.32 (the median
  predictor's 0.36) when the queries must learn to find the cube by attention, and falls to 0.18
  with the read-out.

Any backbone that returns a ``BackboneOutput`` (per-layer states plus which positions are task
tokens and which are AQ tokens) can condition the action expert, so a pretrained model can be
plugged in later without touching the expert.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Protocol, runtime_checkable

import torch
from torch import nn


@dataclass
class BackboneOutput:
    """What the action expert needs from a backbone.

    ``hidden_states``: one (B, N, width) tensor per transformer layer (layer 1 first; not the
    embeddings). ``task_index``: positions of the task tokens (vision and instruction).
    ``aq_index``: positions of the AQ stream (Action Queries, plus the proprioception token).
    ``padding``: (B, N) bool, True at padded positions, which get no attention.
    """

    hidden_states: list[torch.Tensor]
    task_index: torch.Tensor
    aq_index: torch.Tensor
    padding: torch.Tensor

    @property
    def num_layers(self) -> int:
        """L, the number of layers whose states are returned."""
        return len(self.hidden_states)


@runtime_checkable
class Backbone(Protocol):
    """The interface the action expert relies on: a width, a layer count, and per-layer states."""

    width: int
    num_layers: int

    def __call__(self, batch: dict[str, torch.Tensor]) -> BackboneOutput: ...


@dataclass
class VLMConfig:
    """Sizes of the lite VLM; JSON-serialisable with ``dataclasses.asdict``."""

    vocab_size: int
    max_words: int = 16
    cameras: tuple[str, ...] = ("front", "wrist")
    image_size: int = 64
    image_grid: int = 2            # patch tokens per camera: image_grid ** 2
    channels: int = 16
    proprio_dim: int = 0           # 0: no proprioception token
    width: int = 64
    num_layers: int = 3
    num_heads: int = 4
    num_action_queries: int = 4
    film: bool = True
    keypoints: bool = False        # add spatial-softmax keypoints (expected x, y per channel) to every patch
    pooling: str = "cells"         # "cells": each token keeps its cell's feature map; "average": mean-pool it
    aq_readout: bool = False       # Action Queries start from a linear read-out of all vision tokens
    conv_norm: bool = True         # GroupNorm after every convolution (keeps the image features from collapsing)
    separate_encoders: bool = False   # one image encoder per camera instead of one shared by all
    proprio_mean: tuple[float, ...] = ()   # proprioception statistics of the training data (empty: 0 and 1)
    proprio_std: tuple[float, ...] = ()
    dropout: float = 0.0

    def to_dict(self) -> dict:
        """Plain dict (cameras as a list)."""
        data = asdict(self)
        data["cameras"] = list(self.cameras)
        data["proprio_mean"], data["proprio_std"] = list(self.proprio_mean), list(self.proprio_std)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> VLMConfig:
        """Inverse of ``to_dict``. Configs saved before ``pooling`` existed used average pooling, and
        those saved before ``conv_norm`` had no normalisation in the image encoder."""
        tuples = {k: tuple(data[k]) for k in ("cameras", "proprio_mean", "proprio_std") if k in data}
        return cls(**{"pooling": "average", "conv_norm": False, **data, **tuples})


class FiLM(nn.Module):
    """Feature-wise linear modulation: x * (1 + gamma(c)) + beta(c), starting at the identity."""

    def __init__(self, cond_width: int, channels: int) -> None:
        super().__init__()
        self.proj = nn.Linear(cond_width, 2 * channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Modulate feature maps x (B, C, H, W) by the condition vector cond (B, cond_width)."""
        gamma, beta = self.proj(cond)[:, :, None, None].chunk(2, dim=1)
        return x * (1 + gamma) + beta


class ProprioEncoder(nn.Linear):
    """The proprioception token: standardise with the training data's statistics, then project.

    Raw proprioception mixes units (metres, around 0.1, and a 0/1 gripper flag); fed through a
    Linear as it is, the end-effector position barely moves the token, and the policy cannot tell
    where its hand is. The statistics come from the config (so the checkpoint's JSON carries them);
    empty statistics mean no scaling.
    """

    def __init__(self, config: VLMConfig) -> None:
        super().__init__(config.proprio_dim, config.width)
        dim = config.proprio_dim
        for name, values, default in (("mean", config.proprio_mean, 0.0), ("std", config.proprio_std, 1.0)):
            if values and len(values) != dim:
                raise ValueError(f"proprio_{name} has {len(values)} values, proprio_dim is {dim}")
            self.register_buffer(name, torch.tensor(values or [default] * dim, dtype=torch.float32), persistent=False)
        if (self.std <= 0).any():
            raise ValueError(f"proprio_std must be positive, got {list(config.proprio_std)}")

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        """(B, proprio_dim) raw proprioception to (B, 1, width)."""
        if proprio.dim() != 2 or proprio.shape[1] != self.in_features:
            raise ValueError(f"proprio must be (batch, {self.in_features}), got {tuple(proprio.shape)}")
        if not torch.isfinite(proprio).all():
            raise ValueError("proprio contains NaN or inf")
        return super().forward((proprio.float() - self.mean) / self.std).unsqueeze(1)


class TwinImageEncoder(nn.Module):
    """Two small CNN branches per image, fused per patch by an MLP projector into the model width.

    Both branches end in an (H/8) x (W/8) feature map, cut into ``image_grid`` x ``image_grid``
    cells, one token each. With ``pooling="cells"`` a token reads its whole cell (channels times
    positions), so where a cube lies inside the cell survives; ``"average"`` mean-pools the cell,
    which keeps only which quarter of the image it is in (checkpoints saved before the option
    existed load with it). With an MLP read-out on one task, cells reached a training x error of
    0.09 against 0.15 (docs/design.md, section 4.1).
    """

    def __init__(self, config: VLMConfig) -> None:
        super().__init__()
        c, w = config.channels, config.width
        side = config.image_size // 8
        if config.image_size % 8 or side % config.image_grid:
            raise ValueError(f"image_size / 8 = {config.image_size / 8} must be a multiple of image_grid "
                             f"{config.image_grid}")
        if config.pooling not in ("cells", "average"):
            raise ValueError(f"pooling must be 'cells' or 'average', got {config.pooling!r}")
        self.film, self.grid, self.pooling = config.film, config.image_grid, config.pooling
        self.conv_stack = nn.ModuleList([nn.Conv2d(3, c, 3, 2, 1), nn.Conv2d(c, c, 3, 2, 1), nn.Conv2d(c, c, 3, 2, 1)])
        self.patchify = nn.ModuleList([nn.Conv2d(3, c, 8, 8), nn.Conv2d(c, c, 1)])
        self.films = nn.ModuleList([FiLM(w, c) for _ in range(len(self.conv_stack) + len(self.patchify))])
        n_conv = len(self.conv_stack) + len(self.patchify)
        self.norms = nn.ModuleList([nn.GroupNorm(max(1, c // 4), c) if config.conv_norm else nn.Identity()
                                    for _ in range(n_conv)])
        self.keypoints = config.keypoints
        per_cell = (side // self.grid) ** 2 if self.pooling == "cells" else 1
        self.projector = nn.Sequential(nn.Linear(2 * c * per_cell + (2 * c if self.keypoints else 0), w), nn.GELU(),
                                       nn.Linear(w, w))

    def _cells(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, S, S) feature map to (B, grid^2, features) tokens, one per cell, row-major."""
        b, c, s, _ = x.shape
        g, k = self.grid, s // self.grid
        if self.pooling == "average":
            return x.view(b, c, g, k, g, k).mean(dim=(3, 5)).flatten(2).transpose(1, 2)
        return x.view(b, c, g, k, g, k).permute(0, 2, 4, 1, 3, 5).reshape(b, g * g, c * k * k)

    def _branch(self, layers: nn.ModuleList, norms, films, x: torch.Tensor, cond: torch.Tensor,
                collect: list | None = None) -> torch.Tensor:
        for conv, norm, film in zip(layers, norms, films):
            x = norm(conv(x))
            x = nn.functional.gelu(film(x, cond) if self.film else x)
            if collect is not None:
                collect.append(x)
        return x

    def conv_activations(self, image: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        """The strided branch's activations after each convolution (B, C, H', W'): where a collapsed
        encoder shows it (``python -m tsmask_lite.experiments.layout_check``)."""
        maps: list[torch.Tensor] = []
        self._branch(self.conv_stack, self.norms[:len(self.conv_stack)], self.films, image, cond, maps)
        return maps

    @staticmethod
    def spatial_softmax(x: torch.Tensor) -> torch.Tensor:
        """Expected image coordinates in [-1, 1] of each channel's softmax over positions: (B, C, H, W) to
        (B, 2C) (Levine et al., 2016): where things are, which average pooling loses."""
        b, c, h, w = x.shape
        weights = x.flatten(2).softmax(dim=-1).view(b, c, h, w)
        ys = torch.linspace(-1, 1, h, device=x.device)
        xs = torch.linspace(-1, 1, w, device=x.device)
        return torch.cat([(weights.sum(2) * xs).sum(-1), (weights.sum(3) * ys).sum(-1)], dim=1)

    def forward(self, image: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Images (B, 3, H, W) in [0, 1] and instruction vectors (B, width) to tokens (B, grid^2, width)."""
        n = len(self.conv_stack)
        a = self._branch(self.conv_stack, self.norms[:n], self.films[:n], image, cond)
        b = self._branch(self.patchify, self.norms[n:], self.films[n:], image, cond)
        features = torch.cat([self._cells(a), self._cells(b)], dim=-1)                   # (B, grid^2, features)
        if self.keypoints:
            points = self.spatial_softmax(a)[:, None].expand(-1, features.shape[1], -1)
            features = torch.cat([features, points], dim=-1)
        return self.projector(features)


def _as_float_image(image: torch.Tensor, name: str, size: int) -> torch.Tensor:
    if image.dim() != 4 or image.shape[1] != 3 or image.shape[2:] != (size, size):
        raise ValueError(f"camera {name!r}: expected images (batch, 3, {size}, {size}), got {tuple(image.shape)}")
    if image.dtype == torch.uint8:
        return image.float() / 255.0
    if not image.is_floating_point():
        raise TypeError(f"camera {name!r}: images must be uint8 or float in [0, 1], got {image.dtype}")
    return image


class LiteVLM(nn.Module):
    """The course's small VLM backbone; ``forward(batch)`` returns every layer's states.

    ``batch`` holds one (B, 3, H, W) image per camera name (uint8, or float in [0, 1]),
    ``instruction_ids`` (B, max_words), ``instruction_padding`` (B, max_words) and, when
    ``proprio_dim > 0``, ``proprio`` (B, proprio_dim). Token order: camera patches, words,
    proprioception, Action Queries.
    """

    def __init__(self, config: VLMConfig) -> None:
        super().__init__()
        self.config = config
        self.width, self.num_layers = config.width, config.num_layers
        w = config.width
        self.word_embedding = nn.Embedding(config.vocab_size, w)
        self.image_encoder = TwinImageEncoder(config) if config.cameras and not config.separate_encoders else None
        self.camera_encoders = (nn.ModuleList(TwinImageEncoder(config) for _ in config.cameras)
                                if config.separate_encoders else None)
        self.camera_embedding = nn.Parameter(torch.zeros(len(config.cameras), 1, w))
        self.proprio_proj = ProprioEncoder(config) if config.proprio_dim else None
        self.action_queries = nn.Parameter(torch.randn(config.num_action_queries, w) * 0.02)
        n_image = len(config.cameras) * config.image_grid ** 2
        self.aq_readout = nn.Linear(n_image * w, config.num_action_queries * w) if config.aq_readout and n_image else None
        n_proprio = 1 if config.proprio_dim else 0
        self.num_tokens = n_image + config.max_words + n_proprio + config.num_action_queries
        self.position_embedding = nn.Parameter(torch.randn(self.num_tokens, w) * 0.02)
        self.layers = nn.ModuleList([
            nn.TransformerEncoderLayer(w, config.num_heads, 4 * w, config.dropout, activation="gelu",
                                       batch_first=True, norm_first=True)
            for _ in range(config.num_layers)
        ])
        n_task = n_image + config.max_words
        self.register_buffer("task_index", torch.arange(n_task), persistent=False)
        self.register_buffer("aq_index", torch.arange(n_task, self.num_tokens), persistent=False)

    def instruction_vector(self, ids: torch.Tensor, padding: torch.Tensor,
                           words: torch.Tensor | None = None) -> torch.Tensor:
        """The pooled instruction (B, width): the mean word embedding, what FiLM conditions on."""
        words = self.word_embedding(ids) if words is None else words
        keep = (~padding).unsqueeze(-1).float()
        return (words * keep).sum(1) / keep.sum(1).clamp(min=1)

    def forward(self, batch: dict[str, torch.Tensor]) -> BackboneOutput:
        """Encode one observation batch; see the class docstring for the keys."""
        cfg = self.config
        for key in ("instruction_ids", "instruction_padding", *cfg.cameras, *(("proprio",) if cfg.proprio_dim else ())):
            if key not in batch:
                raise KeyError(f"observation batch lacks {key!r} (has {sorted(batch)})")
        ids, word_pad = batch["instruction_ids"], batch["instruction_padding"]
        if ids.dim() != 2 or ids.shape[1] != cfg.max_words or word_pad.shape != ids.shape:
            raise ValueError(f"instruction_ids and instruction_padding must be (batch, {cfg.max_words}), got "
                             f"{tuple(ids.shape)} and {tuple(word_pad.shape)}")
        if ids.numel() and (ids.min() < 0 or ids.max() >= cfg.vocab_size):
            raise ValueError(f"instruction ids must lie in [0, {cfg.vocab_size})")
        b = ids.shape[0]
        words = self.word_embedding(ids)                                        # (B, W, w)
        sentence = self.instruction_vector(ids, word_pad, words)
        parts, padding = [], []
        if cfg.cameras:
            images = []
            for name in cfg.cameras:
                images.append(_as_float_image(batch[name], name, cfg.image_size))
                if images[-1].shape[0] != b:
                    raise ValueError(f"camera {name!r} has batch {images[-1].shape[0]}, the instruction {b}")
            if self.camera_encoders is None:
                # the encoder is shared by the cameras: one call on all of them (fewer, larger operations)
                per_camera = self.image_encoder(torch.cat(images), sentence.repeat(len(images), 1)).unflatten(
                    0, (len(images), -1))
            else:
                per_camera = [encoder(image, sentence) for encoder, image in zip(self.camera_encoders, images)]
            for k, camera_tokens in enumerate(per_camera):
                parts.append(camera_tokens + self.camera_embedding[k])
                padding.append(torch.zeros(b, cfg.image_grid ** 2, dtype=torch.bool, device=ids.device))
        parts.append(words)
        padding.append(word_pad)
        if cfg.proprio_dim:
            if batch["proprio"].shape[0] != b:
                raise ValueError(f"proprio has batch {batch['proprio'].shape[0]}, the instruction {b}")
            parts.append(self.proprio_proj(batch["proprio"]))
            padding.append(torch.zeros(b, 1, dtype=torch.bool, device=ids.device))
        queries = self.action_queries.expand(b, -1, -1)
        if self.aq_readout is not None:
            queries = queries + self.aq_readout(torch.cat(parts[:len(cfg.cameras)], dim=1).flatten(1)).view_as(queries)
        parts.append(queries)
        padding.append(torch.zeros(b, cfg.num_action_queries, dtype=torch.bool, device=ids.device))
        x = torch.cat(parts, dim=1) + self.position_embedding
        if cfg.film:
            x = x + sentence.unsqueeze(1)
        pad = torch.cat(padding, dim=1)
        hidden = []
        for layer in self.layers:
            x = layer(x, src_key_padding_mask=pad)
            hidden.append(x)
        return BackboneOutput(hidden, self.task_index, self.aq_index, pad)
