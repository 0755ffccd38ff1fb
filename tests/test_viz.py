"""The shared plotting helpers draw what they are given."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from tsmask_lite import COURSE_MAP, masking  # noqa: E402
from tsmask_lite.course import viz  # noqa: E402


def test_token_grid_shows_the_mask_and_stages():
    mask, temporal, _ = masking.temporal_spatial_mask(1, 8, 7, 0.4, torch.Generator().manual_seed(0), return_stages=True)
    ax = viz.plot_token_grid(mask[0], temporal=temporal[0], tokens=torch.randint(0, 256, (8, 7)))
    cats = ax.images[0].get_array()
    assert cats.shape == (7, 8)                               # dimensions on y, time on x
    assert np.array_equal(cats == 2, temporal[0].numpy().T)   # temporal cells in their own colour
    assert np.array_equal(cats > 0, mask[0].numpy().T)
    assert len(ax.texts) == int((~mask[0]).sum())             # token ids written on kept cells only
    assert ax.get_xlabel() == "time step t"
    plt.close("all")


def test_mask_row_and_curves():
    masks = [masking.random_mask_1d(1, 8, 7, r)[0] for r in (0.2, 0.5, 0.9)]
    fig, axes = viz.plot_mask_row(masks, ["a", "b", "c"], suptitle="row")
    assert len(axes) == 3 and [a.get_title() for a in axes] == ["a", "b", "c"]
    ax = viz.plot_curves(np.arange(3), {"one": np.ones(3), "two": np.zeros(3)}, xlabel="x", ylabel="y")
    assert [line.get_label() for line in ax.lines] == ["one", "two"]
    assert ax.lines[0].get_color() != ax.lines[1].get_color()
    plt.close("all")


def test_diagrams_draw():
    ax = viz.draw_architecture(num_layers=3)
    assert sum("expert block" in t.get_text() for t in ax.texts) == 3
    ax = viz.draw_course_map(COURSE_MAP)
    assert sum(t.get_text().startswith("0") for t in ax.texts) == len(COURSE_MAP)
    assert len(ax.patches) >= len(COURSE_MAP)
    plt.close("all")


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"\(T, D\)"):
        viz.plot_token_grid(np.zeros((2, 3, 4), dtype=bool))
    with pytest.raises(ValueError, match="one title per mask"):
        viz.plot_mask_row([np.zeros((2, 2))], ["a", "b"])
    plt.close("all")


def test_attention_and_layer_alignment_drawings():
    alpha = torch.softmax(torch.randn(6, 10), -1)
    ax = viz.plot_attention(alpha, {"self": 6, "AQ": 1, "task": 3})
    assert ax.images[0].get_array().shape == (6, 10)
    assert [t.get_text() for t in ax.texts] == ["self (6)", "AQ (1)", "task (3)"]
    with pytest.raises(ValueError, match="blocks"):
        viz.plot_attention(alpha, {"self": 6, "task": 3})
    aligned = viz.draw_layer_alignment(3, aligned=True)
    last = viz.draw_layer_alignment(3, aligned=False)
    ends = lambda ax: sorted(round(p._posA_posB[0][1], 2) for p in ax.patches if hasattr(p, "_posA_posB"))  # noqa: E731
    assert len(set(ends(aligned))) == 3 and len(set(ends(last))) == 1
    plt.close("all")


def test_decode_history_plot():
    from tsmask_lite.decoding import remask_decode
    table = torch.randn(4, 3, 256)
    _, history = remask_decode(lambda t, m: table.expand(2, -1, -1, -1), 2, 4, 3, 4, return_history=True,
                               generator=torch.Generator().manual_seed(0))
    fig, axes = viz.plot_decode_history(history, index=1)
    assert axes.shape == (2, 4)
    first = axes[0, 0].images[0].get_array()
    assert (first == 2).sum() == int(history[0].mask[1].sum()) and (first == 0).sum() == 0
    last = axes[0, 3].images[0].get_array()
    assert (last == 2).sum() == 0 and (last == 0).sum() == int((~history[3].filled[1]).sum())
    with pytest.raises(ValueError, match="empty"):
        viz.plot_decode_history([])
    plt.close("all")


def test_architecture_command_writes_a_png(tmp_path, capsys):
    out = tmp_path / "figures" / "architecture.png"
    viz.main(["--architecture", str(out)])
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and 10_000 < len(data) < 300_000   # a real image, and a small one
    assert str(out) in capsys.readouterr().out
    again = tmp_path / "again.png"
    viz.main(["--architecture", str(again)])
    assert again.read_bytes() == data                                          # deterministic: no time stamp
    assert b"Software" not in data
    with pytest.raises(SystemExit):
        viz.main(["--architecture", str(tmp_path / "architecture.jpg")])
    plt.close("all")
