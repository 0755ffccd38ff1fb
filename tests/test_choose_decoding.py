"""Choosing decoding settings on the validation layouts: the grid, the score, the choice, resuming."""

import pytest
import torch

import tsmask_lite.experiments.choose_decoding as chooser
from tsmask_lite.envs import list_tasks
from tsmask_lite.pipeline.evaluate import evaluation_seed

HEADER = {"execute": 4, "num_iters": 8, "greedy": False, "temperature": 1.6}


def test_the_grid_keeps_the_headers_values_and_runs_greedy_once():
    grid = chooser.settings_grid(HEADER, execute=[1, 2], decode=["sample", "greedy"], temperature=[1.0, 2.0])
    assert len(grid) == 2 * (2 + 1)
    assert {"execute": 1, "num_iters": 8, "greedy": True, "temperature": 1.0} in grid
    assert all(s["num_iters"] == 8 for s in grid)
    assert chooser.settings_grid(HEADER) == [HEADER]
    assert chooser.setting_name(grid[0]) == "temperature_1_execute_1_iters_8"


def fake_run(tasks, episodes, seed, failed_for):
    """An evaluate summary whose failures per task come from ``failed_for(task, episode index)``."""
    all_tasks = list_tasks()
    failed = {t: [evaluation_seed(seed, all_tasks.index(t), e) for e in range(episodes) if failed_for(t, e)]
              for t in tasks}
    rates = {t: 1 - len(f) / episodes for t, f in failed.items()}
    return {"failed_seeds": failed, "episodes_per_task": episodes, "seed": seed, "tasks": rates,
            "average_success": sum(rates.values()) / len(rates), "episodes": episodes * len(tasks)}


def test_the_score_counts_distinct_validation_episodes_and_the_best_setting_is_chosen(tmp_path, monkeypatch):
    checkpoint = tmp_path / "policy.safetensors"
    checkpoint.write_bytes(b"weights one")
    tasks = list_tasks("spatial") + list_tasks("goal") + list_tasks("long")
    monkeypatch.setattr(chooser, "trained_tasks", lambda _: tasks)
    calls = []

    def fake_evaluate(ckpt, run_tasks, episodes, seed, parallel, workers, decoding, progress):
        calls.append((tuple(run_tasks), episodes, seed, decoding["execute"]))
        # execute 2 fails only the last layout of each long task; execute 1 every odd layout everywhere
        if decoding["execute"] == 2:
            return fake_run(run_tasks, episodes, seed, lambda t, e: t.startswith("long/") and e == episodes - 1)
        return fake_run(run_tasks, episodes, seed, lambda t, e: e % 2 == 1)

    monkeypatch.setattr(chooser, "evaluate", fake_evaluate)
    grid = chooser.settings_grid(HEADER, execute=[1, 2])
    result = chooser.choose(checkpoint, grid, tmp_path / "runs", progress=False)
    weak = [t for t in chooser.WEAK_TASKS if t in tasks]
    assert {c[:3] for c in calls} == {(tuple(tasks), 10, 1000), (tuple(weak), 20, 1000)}
    rows = {r["setting"]["execute"]: r for r in result["rows"]}
    total = 10 * (len(tasks) - len(weak)) + 20 * len(weak)
    assert rows[2]["of"] == rows[1]["of"] == total
    # the weak set's episodes replace the validation set's for its tasks: 3 long tasks fail once each
    assert rows[2]["solved"] == total - 3 and rows[1]["solved"] == total // 2
    assert result["chosen"]["execute"] == 2
    # kept: a second call evaluates nothing; other weights are evaluated again
    calls.clear()
    assert chooser.choose(checkpoint, grid, tmp_path / "runs", progress=False)["rows"] == result["rows"]
    assert calls == []
    checkpoint.write_bytes(b"weights two")
    chooser.choose(checkpoint, grid[:1], tmp_path / "runs", progress=False)
    assert len(calls) == 2


def test_ties_go_to_the_validation_rate_then_to_the_earlier_setting(tmp_path, monkeypatch):
    checkpoint = tmp_path / "policy.safetensors"
    checkpoint.write_bytes(b"w")
    monkeypatch.setattr(chooser, "trained_tasks", lambda _: list_tasks("spatial"))
    monkeypatch.setattr(chooser, "evaluate", lambda ckpt, tasks, episodes, seed, **_: fake_run(
        tasks, episodes, seed, lambda t, e: e == 0))
    result = chooser.choose(checkpoint, chooser.settings_grid(HEADER, execute=[3, 1, 2]), tmp_path / "r", progress=False)
    assert result["chosen"]["execute"] == 3 and len({r["solved"] for r in result["rows"]}) == 1


def test_the_command_refuses_bad_values(tmp_path):
    for argv in (["--execute", "0"], ["--temperature", "-1"], ["--num-iters", "0"]):
        with pytest.raises(SystemExit):
            chooser.main(["--checkpoint", "x", *argv, "--runs", str(tmp_path / "r"), "--json", str(tmp_path / "o.json")])


def test_the_written_checkpoint_is_what_a_retrain_with_the_chosen_setting_writes(tmp_path):
    """Training reads no decoding setting but num_iters, so writing the chosen one into the header
    gives the weights and decoding a run with it in its recipe gives."""
    import hashlib

    from tsmask_lite.pipeline.config import train_config_from_file
    from tsmask_lite.pipeline.train import train
    from tsmask_lite.utils.checkpoint import load_checkpoint

    recipe = train_config_from_file("configs/policy.json")
    short = {"data": "data/sample", "steps": 2, "warmup_steps": 1, "batch_size": 8, "val_episodes_per_task": 0,
             "task_weights": "", "log_every": 1, "eval_every": 2, "checkpoint_every": 2, "threads": 1}
    runs = {}
    for execute in (2, 8):
        out = tmp_path / f"execute_{execute}"
        train(recipe.override(out=str(out), execute=execute, **short), progress=False)
        runs[execute] = out / "policy.safetensors"
    chosen = {**load_checkpoint(runs[2])[1]["decoding"], "execute": 8}
    choice = {"checkpoint": str(runs[2]), "checkpoint_sha256": hashlib.sha256(runs[2].read_bytes()).hexdigest(),
              "rows": [{"setting": chosen, "solved": 5, "of": 9}], "chosen": chosen, "command": "choose"}
    written = chooser.write_chosen_decoding(choice, tmp_path / "chosen.safetensors")
    (state, meta), (retrained, retrained_meta) = load_checkpoint(written), load_checkpoint(runs[8])
    assert state.keys() == retrained.keys() and all(torch.equal(state[k], retrained[k]) for k in state)
    assert meta["decoding"] == retrained_meta["decoding"] == chosen
    assert meta["decoding_chosen_on_validation"]["trained_with"]["execute"] == 2
    assert meta["decoding_chosen_on_validation"]["solved"] == 5
    with pytest.raises(ValueError, match="num_iters 4 differs"):
        chooser.write_chosen_decoding({**choice, "chosen": {**chosen, "num_iters": 4},
                                       "rows": [{"setting": {**chosen, "num_iters": 4}, "solved": 1, "of": 9}]},
                                      tmp_path / "x.safetensors")
    runs[2].write_bytes(runs[8].read_bytes())
    with pytest.raises(ValueError, match="changed since its decoding was chosen"):
        chooser.write_chosen_decoding(choice, tmp_path / "y.safetensors")
