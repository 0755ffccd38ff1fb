"""The action heads behind one interface: the TS-Mask model and the two baselines.

A policy holds a backbone plus an action head and needs only this from it: ``T``, ``D`` and
``num_bins``; ``decode(batch, ...)`` to a (B, T, D) token grid; ``loss(...)``;
``parameter_counts()``; ``header()``, the JSON its checkpoint stores; and
``from_header(backbone, header)``, its inverse. ``TSMaskModel`` (the paper's Discrete Diffusion
Action Expert, ``model.py``) and ``BaselineModel`` (autoregressive or regression, ``baselines.py``)
implement it. A checkpoint's header names its head by key, ``"expert"`` or ``"head"``.
"""

from __future__ import annotations

from typing import Any

from torch import nn

from tsmask_lite.baselines import BaselineModel
from tsmask_lite.model import TSMaskModel
from tsmask_lite.vlm import Backbone

HEAD_CLASSES: dict[str, type] = {"expert": TSMaskModel, "head": BaselineModel}


def action_model_from_header(backbone: Backbone, header: dict[str, Any]) -> nn.Module:
    """The action model a checkpoint header describes, on ``backbone``; a header naming no known
    head is a ValueError."""
    for key, cls in HEAD_CLASSES.items():
        if key in header:
            return cls.from_header(backbone, header)
    raise ValueError(f"the header names no action head (expected one of {sorted(HEAD_CLASSES)})")
