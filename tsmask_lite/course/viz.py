"""Plotting helpers the notebooks share: token grids, rows of grids, curves, diagrams.

Colours are the Okabe-Ito palette, which stays distinguishable under the common colour-vision
deficiencies. Grids put time (the T frames of a chunk) on the x-axis and the D action dimensions
on the y-axis, as in the paper's Fig. "Temporal-Spatial 2D Token Masking".

The architecture figure of the README and ``docs/design.md`` is ``draw_architecture`` saved by

    python -m tsmask_lite.course.viz --architecture docs/architecture.png

(same pixels on every run with the same matplotlib: no timestamp or version in the file).
"""

from __future__ import annotations

import argparse
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch, Patch

OKABE_ITO = {
    "black": "#000000", "orange": "#E69F00", "sky": "#56B4E9", "green": "#009E73",
    "yellow": "#F0E442", "blue": "#0072B2", "vermillion": "#D55E00", "purple": "#CC79A7",
    "grey": "#DDDDDD",
}
CYCLE = [OKABE_ITO[k] for k in ("blue", "orange", "green", "vermillion", "purple", "sky", "yellow", "black")]

# Cell categories of a token grid and their colours.
_KEPT, _MASKED, _TEMPORAL = 0, 1, 2
_GRID_CMAP = ListedColormap([OKABE_ITO["grey"], OKABE_ITO["orange"], OKABE_ITO["blue"]])


def _to_numpy(x: np.ndarray | torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def plot_token_grid(mask: np.ndarray | torch.Tensor, ax: Axes | None = None,
                    tokens: np.ndarray | torch.Tensor | None = None,
                    temporal: np.ndarray | torch.Tensor | None = None,
                    title: str | None = None, legend: bool = True) -> Axes:
    """Draw one (T, D) action-token grid: kept cells grey, masked cells orange.

    ``temporal`` (T, D) marks cells masked by the temporal stage, drawn blue, so the two stages of
    the paper's 2D mask are told apart; ``tokens`` (T, D) writes each kept cell's token id.
    """
    m = _to_numpy(mask).astype(bool)
    if m.ndim != 2:
        raise ValueError(f"mask must have shape (T, D), got {m.shape}")
    T, D = m.shape
    cats = np.where(m, _MASKED, _KEPT)
    if temporal is not None:
        tm = _to_numpy(temporal).astype(bool)
        if tm.shape != m.shape:
            raise ValueError(f"temporal must have the mask's shape {m.shape}, got {tm.shape}")
        cats = np.where(tm, _TEMPORAL, cats)
    ax = ax if ax is not None else plt.subplots(figsize=(0.45 * T + 1.2, 0.45 * D + 0.9))[1]
    ax.imshow(cats.T, cmap=_GRID_CMAP, vmin=0, vmax=2, origin="lower", aspect="equal")
    ax.set_xticks(np.arange(T))
    ax.set_yticks(np.arange(D))
    ax.set_xticks(np.arange(-0.5, T), minor=True)
    ax.set_yticks(np.arange(-0.5, D), minor=True)
    ax.grid(which="minor", color="white", linewidth=1.5)
    ax.tick_params(which="minor", length=0)
    ax.set_xlabel("time step t")
    ax.set_ylabel("action dimension d")
    if tokens is not None:
        tk = _to_numpy(tokens)
        if tk.shape != m.shape:
            raise ValueError(f"tokens must have the mask's shape {m.shape}, got {tk.shape}")
        for t in range(T):
            for d in range(D):
                if not m[t, d]:
                    ax.text(t, d, str(int(tk[t, d])), ha="center", va="center", fontsize=6)
    if title:
        ax.set_title(title, fontsize=10)
    if legend:
        handles = [Patch(color=OKABE_ITO["grey"], label="kept"),
                   Patch(color=OKABE_ITO["orange"], label="masked" if temporal is None else "masked (spatial)")]
        if temporal is not None:
            handles.append(Patch(color=OKABE_ITO["blue"], label="masked (temporal)"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    return ax


def plot_mask_row(masks: Sequence[np.ndarray | torch.Tensor], titles: Sequence[str],
                  temporal: Sequence[np.ndarray | torch.Tensor | None] | None = None,
                  suptitle: str | None = None, axes: Sequence[Axes] | None = None,
                  row_label: str | None = None) -> tuple[Figure, np.ndarray]:
    """A row of (T, D) grids, one per mask (for example one per diffusion time t).

    Pass ``axes`` (one per mask) to draw into an existing figure, e.g. one row per masking scheme;
    ``row_label`` then names the row on its first grid.
    """
    if len(masks) != len(titles) or len(masks) == 0:
        raise ValueError("give one title per mask, and at least one mask")
    temporal = [None] * len(masks) if temporal is None else list(temporal)
    T, D = _to_numpy(masks[0]).shape
    if axes is None:
        fig, grid = plt.subplots(1, len(masks), figsize=(len(masks) * (0.32 * T + 0.8) + 1.6, 0.32 * D + 1.3),
                                 squeeze=False)
        axes = grid[0]
    elif len(axes) != len(masks):
        raise ValueError(f"give one axes per mask: {len(axes)} axes for {len(masks)} masks")
    fig = axes[0].figure
    for i, (ax, m, title, tm) in enumerate(zip(axes, masks, titles, temporal)):
        plot_token_grid(m, ax=ax, temporal=tm, title=title, legend=(i == len(masks) - 1))
        if i:
            ax.set_ylabel("")
        elif row_label:
            ax.set_ylabel(f"{row_label}\naction dimension d")
    if suptitle:
        fig.suptitle(suptitle, fontsize=11)
    fig.tight_layout()
    return fig, np.asarray(axes)


def plot_curves(x: np.ndarray | torch.Tensor, curves: Mapping[str, np.ndarray | torch.Tensor],
                ax: Axes | None = None, xlabel: str = "", ylabel: str = "", title: str = "",
                styles: Mapping[str, str] | None = None) -> Axes:
    """Several labelled curves over a shared x, in the colour-blind-safe cycle."""
    ax = ax if ax is not None else plt.subplots(figsize=(5.5, 3.5))[1]
    xs = _to_numpy(x)
    for i, (label, y) in enumerate(curves.items()):
        ax.plot(xs, _to_numpy(y), (styles or {}).get(label, "-"), color=CYCLE[i % len(CYCLE)], label=label, lw=2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, frameon=False)
    return ax


def _box(ax: Axes, xy: tuple[float, float], w: float, h: float, text: str, colour: str, fontsize: float = 8) -> None:
    ax.add_patch(FancyBboxPatch(xy, w, h, boxstyle="round,pad=0.02,rounding_size=0.05",
                                fc=colour, ec="black", lw=0.8, alpha=0.9))
    ax.text(xy[0] + w / 2, xy[1] + h / 2, text, ha="center", va="center", fontsize=fontsize, wrap=True)


def _arrow(ax: Axes, start: tuple[float, float], end: tuple[float, float], colour: str = "black") -> None:
    ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=10, color=colour, lw=1))


def draw_architecture(ax: Axes | None = None, num_layers: int = 3) -> Axes:
    """The paper's Fig. "Overview": VLM layers feeding layer-aligned Bridge Attention expert blocks.

    Inputs (front and wrist images, instruction, robot state, Action Query) enter an L-layer VLM; hidden states
    H^(l) of every layer condition expert block l; the expert turns a masked T x D token grid into
    predicted tokens, detokenised into a continuous action chunk.
    """
    ax = ax if ax is not None else plt.subplots(figsize=(10, 4.6))[1]
    c = OKABE_ITO
    inputs = ["front image", "wrist image", "instruction", "robot state", "Action Query"]
    for i, name in enumerate(inputs):
        _box(ax, (0.0, 3.45 - i * 0.8), 1.5, 0.6, name, c["sky"])
        _arrow(ax, (1.5, 3.75 - i * 0.8), (2.2, 3.75 - i * 0.8))
    _box(ax, (2.2, 0.25), 1.4, 3.8, "encoders +\nprojector\n+ word\ntokenizer", c["grey"])
    ys = [0.5 + k * (3.4 / num_layers) for k in range(num_layers)]
    h = 3.4 / num_layers - 0.25
    for k, y in enumerate(ys):
        _box(ax, (4.2, y), 1.6, h, f"VLM layer {k + 1}", c["green"])
        _box(ax, (7.0, y), 1.9, h, f"expert block {k + 1}\nBridge Attn + FFN", c["orange"])
        _arrow(ax, (5.8, y + h / 2), (7.0, y + h / 2), c["vermillion"])
        ax.text(6.4, y + h / 2 + 0.08, f"H$^{{({k + 1})}}$", ha="center", fontsize=8, color=c["vermillion"])
        if k:
            _arrow(ax, (5.0, ys[k - 1] + h), (5.0, y))
            _arrow(ax, (7.95, ys[k - 1] + h), (7.95, y))
    _arrow(ax, (3.6, 2.2), (4.2, ys[0] + h / 2))
    _box(ax, (7.0, -0.75), 1.9, 0.75, "masked T x D\naction tokens", c["yellow"])
    _arrow(ax, (7.95, 0.0), (7.95, ys[0]))
    _box(ax, (9.6, ys[-1]), 1.7, h, "token logits\n(V = 256 each)", c["purple"])
    _arrow(ax, (8.9, ys[-1] + h / 2), (9.6, ys[-1] + h / 2))
    _box(ax, (9.6, 1.2), 1.7, 0.9, "ReMask loop,\ndetokenise:\naction chunk", c["purple"])
    _arrow(ax, (10.45, ys[-1]), (10.45, 2.1))
    ax.set_xlim(-0.2, 11.5)
    ax.set_ylim(-0.9, 4.2)
    ax.set_axis_off()
    ax.set_title("TS-Mask VLA: layer-aligned conditioning of a discrete diffusion action expert", fontsize=10)
    return ax


def draw_course_map(steps: Sequence[tuple[str, str]], ax: Axes | None = None, per_row: int = 4) -> Axes:
    """The course as a chain of boxes, ``per_row`` to a row: one (notebook, topic) pair per step."""
    if not steps:
        raise ValueError("give at least one (notebook, topic) step")
    rows = (len(steps) + per_row - 1) // per_row
    ax = ax if ax is not None else plt.subplots(figsize=(11, 1.6 * rows + 0.5))[1]
    w, h, gap = 2.2, 1.0, 0.45
    for i, (name, topic) in enumerate(steps):
        row, col = divmod(i, per_row)
        x, y = col * (w + gap), (rows - 1 - row) * (h + gap)
        number, _, title = name.partition("_")
        label = f"{number} · {title.replace('_', ' ')}\n\n" + "\n".join(textwrap.wrap(topic, 24))
        _box(ax, (x, y), w, h, label, CYCLE[i % 6], fontsize=8)
        if col:
            _arrow(ax, (x - gap, y + h / 2), (x, y + h / 2))
        elif row:
            _arrow(ax, ((per_row - 1) * (w + gap) + w / 2, y + h + gap), (w / 2, y + h))
    ax.set_xlim(-0.1, per_row * (w + gap))
    ax.set_ylim(-0.15, rows * (h + gap))
    ax.set_axis_off()
    ax.set_title("Course map: each notebook builds on the one before", fontsize=10)
    return ax


def plot_attention(alpha: np.ndarray | torch.Tensor, block_sizes: Mapping[str, int], ax: Axes | None = None,
                   title: str = "", query_label: str = "action token (query)") -> Axes:
    """Heat map of attention weights (queries, keys), keys split into labelled blocks (self, AQ, task)."""
    a = _to_numpy(alpha)
    if a.ndim != 2 or a.shape[1] != sum(block_sizes.values()):
        raise ValueError(f"alpha must be (queries, {sum(block_sizes.values())}) for blocks {dict(block_sizes)}, got {a.shape}")
    ax = ax if ax is not None else plt.subplots(figsize=(8, 4))[1]
    image = ax.imshow(a, aspect="auto", cmap="viridis", interpolation="nearest")
    plt.colorbar(image, ax=ax, fraction=0.03, label="attention weight")
    start = 0
    for name, size in block_sizes.items():
        if start:
            ax.axvline(start - 0.5, color="white", lw=2)
        ax.text(start + size / 2 - 0.5, -1.2, f"{name} ({size})", ha="center", va="bottom", fontsize=8)
        start += size
    ax.set_xlabel("key")
    ax.set_ylabel(query_label)
    ax.set_title(title, fontsize=10, pad=16)
    return ax


def draw_layer_alignment(num_layers: int, aligned: bool, ax: Axes | None = None) -> Axes:
    """Which VLM layer conditions which expert block: layer-aligned (block l reads layer l) or
    last-layer-only (every block reads layer L), the ablation the paper's bridge argues against."""
    ax = ax if ax is not None else plt.subplots(figsize=(4, 3.5))[1]
    c = OKABE_ITO
    for k in range(num_layers):
        _box(ax, (0.0, k), 1.4, 0.7, f"VLM layer {k + 1}", c["green"])
        _box(ax, (2.6, k), 1.6, 0.7, f"expert block {k + 1}", c["orange"])
        source = k if aligned else num_layers - 1
        _arrow(ax, (1.4, source + 0.35), (2.6, k + 0.35), c["vermillion"])
    ax.set_xlim(-0.1, 4.3)
    ax.set_ylim(-0.2, num_layers)
    ax.set_axis_off()
    ax.set_title("layer-aligned (the paper)" if aligned else "last layer only (ablation)", fontsize=10)
    return ax


_DECODE_CMAP = ListedColormap([OKABE_ITO["grey"], OKABE_ITO["green"], OKABE_ITO["orange"]])


def plot_decode_history(history: Sequence, index: int = 0, title: str = "") -> tuple[Figure, np.ndarray]:
    """ReMask iteration by iteration for one sample: which tokens were fixed before, fixed now or
    re-masked (top row), and the confidence of each token filled at that iteration (bottom row).

    ``history`` is the list of ``DecodeStep`` from ``remask_decode(..., return_history=True)``.
    """
    if not history:
        raise ValueError("history is empty")
    n = len(history)
    T, D = history[0].mask.shape[1:]
    fig, axes = plt.subplots(2, n, figsize=(1.5 + n * (0.18 * T + 0.35), 2 * (0.2 * D + 0.9)), squeeze=False)
    top = max(max(float(step.confidence[index].max()) for step in history), 0.05)
    for i, step in enumerate(history):
        filled, masked = _to_numpy(step.filled[index]), _to_numpy(step.mask[index])
        cats = np.where(~filled, 0, np.where(masked, 2, 1))
        axes[0, i].imshow(cats.T, cmap=_DECODE_CMAP, vmin=0, vmax=2, origin="lower")
        axes[0, i].set_title(f"i={i + 1}: {int(masked.sum())}\nre-masked", fontsize=8)
        conf = np.where(filled, _to_numpy(step.confidence[index]), np.nan)
        im = axes[1, i].imshow(conf.T, cmap="viridis", vmin=0, vmax=top, origin="lower")
        for ax in axes[:, i]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_ylabel("dimension d")
    axes[1, 0].set_ylabel("confidence")
    for ax in axes[1]:
        ax.set_xlabel("time t", fontsize=8)
    handles = [Patch(color=OKABE_ITO["grey"], label="fixed earlier"), Patch(color=OKABE_ITO["green"], label="fixed now"),
               Patch(color=OKABE_ITO["orange"], label="re-masked")]
    fig.legend(handles=handles, loc="upper right", fontsize=8, frameon=False, ncol=3)
    fig.colorbar(im, ax=axes[1].tolist(), fraction=0.02, label="p(chosen token)")
    fig.suptitle(title, fontsize=10, x=0.4)
    return fig, axes


def save_architecture(path: str | Path, num_layers: int = 3, dpi: int = 120) -> Path:
    """Write ``draw_architecture`` as a PNG at ``path`` (folders created) and return the path.

    Drawn on a bare ``Figure`` (no pyplot state, no display needed); the PNG carries no software or
    time metadata, so the same matplotlib writes the same bytes every time.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"the architecture figure is written as PNG; give a .png path, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(10, 4.6))
    draw_architecture(fig.add_subplot(), num_layers=num_layers)
    fig.savefig(path, dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    return path


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m tsmask_lite.course.viz --architecture PATH.png [--layers L] [--dpi N]``: write the figure."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.course.viz", description=(
        "Write the course's figures as files. --architecture PATH.png draws the paper's overview "
        "(the figure in README.md and docs/design.md)."))
    parser.add_argument("--architecture", metavar="PATH.png", required=True,
                        help="where to write the architecture figure, e.g. docs/architecture.png")
    parser.add_argument("--layers", type=int, default=3, help="VLM layers / expert blocks drawn (default 3)")
    parser.add_argument("--dpi", type=int, default=120, help="resolution in dots per inch (default 120)")
    args = parser.parse_args(argv)
    if args.layers < 1 or args.dpi < 10:
        parser.error("need --layers >= 1 and --dpi >= 10")
    try:
        path = save_architecture(args.architecture, num_layers=args.layers, dpi=args.dpi)
    except ValueError as error:
        parser.error(str(error))
    print(f"wrote {path} ({path.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
