"""Checkpoints (safetensors + JSON, atomic, clear errors), timing, and the toy task of notebook 04."""

import json

import pytest
import torch

from tsmask_lite.course.toy_task import (
    TOY_INSTRUCTIONS,
    ToyTrajectoryTask,
    evaluate_toy_model,
    load_toy_model,
    make_toy_model,
    save_toy_model,
    train_toy_model,
)
from tsmask_lite.utils.checkpoint import load_checkpoint, save_checkpoint
from tsmask_lite.utils.timing import interleaved_median_ms, median_ms


def test_checkpoint_round_trip_and_errors(tmp_path):
    path = save_checkpoint(tmp_path / "sub" / "a.safetensors", {"w": torch.arange(6.0).view(2, 3)}, {"steps": 3})
    state, meta = load_checkpoint(path)
    assert torch.equal(state["w"], torch.arange(6.0).view(2, 3)) and meta == {"steps": 3}
    assert [p.name for p in path.parent.iterdir()] == ["a.safetensors"], "no temporary file left behind"
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(path.read_bytes()[:40])
    with pytest.raises(ValueError, match="truncated.safetensors is corrupt"):
        load_checkpoint(truncated)
    pickle = tmp_path / "pickle.safetensors"
    torch.save({"w": torch.ones(1)}, pickle)
    with pytest.raises(ValueError, match="pickle.safetensors is corrupt or not a safetensors file"):
        load_checkpoint(pickle)
    with pytest.raises(FileNotFoundError, match="missing.safetensors"):
        load_checkpoint(tmp_path / "missing.safetensors")
    with pytest.raises(TypeError):
        save_checkpoint(tmp_path / "b.safetensors", {"w": torch.ones(1)}, {"bad": object()})
    assert not (tmp_path / "b.safetensors").exists()


def test_bytes_changed_inside_a_tensor_are_refused_on_load(tmp_path):
    import struct

    weights = {"w": torch.linspace(-1, 1, 64), "b": torch.zeros(3, dtype=torch.int64)}
    path = save_checkpoint(tmp_path / "a.safetensors", weights, {"steps": 3})
    data = bytearray(path.read_bytes())
    start = 8 + struct.unpack("<Q", bytes(data[:8]))[0]          # safetensors: header length, header, tensor bytes
    data[start + 40] ^= 0xFF
    altered = tmp_path / "altered.safetensors"
    altered.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="altered.safetensors is corrupt: its tensors do not match the SHA-256"):
        load_checkpoint(altered)
    state, _ = load_checkpoint(path)                              # the untouched file still loads
    assert torch.equal(state["w"], weights["w"])


def test_median_ms_restores_threads():
    before = torch.get_num_threads()
    t = median_ms(lambda: sum(range(1000)), repeats=5, threads=1)
    assert t["p10"] <= t["median"] <= t["p90"] and t["repeats"] == 5
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="repeats"):
        median_ms(lambda: None, repeats=0)


def test_interleaved_median_ms_runs_each_function_in_turn():
    order = []
    before = torch.get_num_threads()
    t = interleaved_median_ms({"a": lambda: order.append("a"), "b": lambda: order.append("b")}, repeats=4, warmup=1,
                              threads=1)
    assert set(t) == {"a", "b"} and t["a"]["repeats"] == 4 and t["b"]["p10"] <= t["b"]["median"] <= t["b"]["p90"]
    assert order == ["a", "b", "a", "b", "b", "a", "a", "b", "b", "a"]     # warm-up, then rotating rounds
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="repeats"):
        interleaved_median_ms({"a": lambda: None}, repeats=0)


def test_toy_task_samples():
    task = ToyTrajectoryTask(T=8)
    data = task.sample(200, torch.Generator().manual_seed(0))
    assert data.actions.shape == (200, 8, 3) and data.actions.abs().max() <= 1
    assert data.tokens.dtype == torch.long and data.modes.shape == (200, 2, 8, 3)
    # the data's chunk is one of its two modes; the modes differ only where the direction is open
    is_mode = (data.modes - data.actions[:, None]).abs().amax(dim=(2, 3)) < 1e-6
    assert is_mode.any(dim=1).all()
    open_direction = (data.family == 0) | (data.family == 2)
    differ = (data.modes[:, 0] - data.modes[:, 1]).abs().amax(dim=(1, 2)) > 1e-3
    assert torch.equal(differ, open_direction)
    # "move to the centre" ends at the centre; the third dimension follows the radius
    centre = data.family == 3
    assert data.actions[centre, -1, :2].abs().max() < 1e-6
    radius = data.actions[..., :2].norm(dim=-1)
    torch.testing.assert_close(data.actions[..., 2], 2 * radius - 1, atol=1e-5, rtol=0)
    part = data.subset(centre)
    assert torch.equal(part.tokens, data.tokens[centre]) and torch.equal(part.inputs["proprio"], data.inputs["proprio"][centre])
    again = task.sample(200, torch.Generator().manual_seed(0))
    assert torch.equal(again.tokens, data.tokens)
    assert len(set(TOY_INSTRUCTIONS)) == 4


def test_toy_training_lowers_the_loss_and_checkpoints_round_trip(tmp_path):
    task = ToyTrajectoryTask(T=4)
    model = make_toy_model(task, width=32, num_layers=2, seed=0)
    losses = train_toy_model(model, task, steps=40, batch_size=32, lr=3e-3, seed=0)
    assert sum(losses[-10:]) / 10 < sum(losses[:10]) / 10 - 0.3
    data = task.sample(64, torch.Generator().manual_seed(5))
    scores = evaluate_toy_model(model, task, data, num_iters=4, seed=1)
    assert set(scores) == {"token_accuracy", "within_2_bins", "mae", "coherent"}
    path = save_toy_model(tmp_path / "toy.safetensors", model, task, {"steps": 40})
    loaded, loaded_task, info = load_toy_model(path)
    assert info == {"steps": 40} and loaded_task.T == 4
    assert evaluate_toy_model(loaded, loaded_task, data, num_iters=4, seed=1) == scores
    broken = tmp_path / "broken.safetensors"
    save_checkpoint(broken, model.state_dict(), {"vlm": {}, "expert": {}, "task": {}, "training": {}})
    with pytest.raises(ValueError, match="does not describe a toy TS-Mask model"):
        load_toy_model(broken)
    json.dumps(info)


def test_atomic_path_keeps_the_old_file_when_the_write_fails(tmp_path):
    from tsmask_lite.utils.atomic import atomic_path
    target = tmp_path / "result.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]
    with atomic_path(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new" and oct(target.stat().st_mode & 0o777) == "0o644"


def test_check_writable_names_the_path_before_any_work(tmp_path):
    from tsmask_lite.utils.atomic import check_writable

    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(ValueError, match="cannot write .*a_file/out.json"):
        check_writable(blocker / "out.json")                     # a parent is a file
    with pytest.raises(ValueError, match="output folder .* is a file"):
        check_writable(blocker, folder=True)
    with pytest.raises(ValueError, match="output file .* is a folder"):
        check_writable(tmp_path)
    assert check_writable(tmp_path / "new" / "deep" / "out.json").parent.is_dir()
    assert not list((tmp_path / "new" / "deep").iterdir()), "the probe file is removed"


@pytest.mark.parametrize("command", ["evaluate", "bench", "train", "ablations", "collect"])
def test_commands_refuse_an_unwritable_output_before_the_work(tmp_path, command, capsys):
    import importlib

    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    bad = str(blocker / "out.json")
    argv = {"evaluate": ["--checkpoint", "missing.safetensors", "--json", bad],
            "bench": ["--checkpoint", "missing.safetensors", "--json", bad],
            "train": ["--out", str(blocker / "run")],
            "ablations": ["--table", "masks", "--json", bad],
            "collect": ["--out", str(blocker / "demos"), "--episodes-per-task", "1"]}[command]
    module = {"evaluate": "tsmask_lite.pipeline.evaluate", "bench": "tsmask_lite.experiments.bench",
              "train": "tsmask_lite.pipeline.train", "ablations": "tsmask_lite.experiments.ablations",
              "collect": "tsmask_lite.pipeline.collect"}[command]
    with pytest.raises(SystemExit):
        importlib.import_module(module).main(argv)
    assert "cannot write" in capsys.readouterr().err


def test_a_checkpoint_path_that_is_a_folder_names_the_file_to_give(tmp_path):
    from tsmask_lite.utils.checkpoint import load_checkpoint

    with pytest.raises(FileNotFoundError, match="is a folder; give the .safetensors file in it"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize("module, argv", [
    ("tsmask_lite.pipeline.evaluate", ["--checkpoint", "x.safetensors", "--workers", "0"]),
    ("tsmask_lite.pipeline.evaluate", ["--checkpoint", "x.safetensors", "--parallel", "0"]),
    ("tsmask_lite.pipeline.collect", ["--out", "unused", "--workers", "0"]),
])
def test_zero_workers_or_parallel_environments_are_refused_by_name(module, argv, capsys):
    import importlib

    with pytest.raises(SystemExit):
        importlib.import_module(module).main(argv)
    assert "must be at least 1, got 0" in capsys.readouterr().err
