"""The policy (observation -> real action chunk), its checkpoint, and the training command's
config, schedule, augmentation and resume-without-loss."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from tsmask_lite.pipeline.config import TrainConfig
from tsmask_lite.pipeline.policy import ChunkController, TSMaskPolicy
from tsmask_lite.pipeline.train import learning_rate, parse_config, random_shift, read_log, train
from tsmask_lite.utils.checkpoint import save_checkpoint

SAMPLE = "data/sample"


def tiny_config(out, **overrides) -> TrainConfig:
    config = TrainConfig().override(data=SAMPLE, out=str(out), steps=6, batch_size=8, warmup_steps=2, width=32,
                                    num_layers=1, num_heads=2, channels=8, num_action_queries=2,
                                    val_episodes_per_task=0, log_every=2, eval_every=2, checkpoint_every=3,
                                    num_iters=2, threads=1)
    return config.override(**overrides)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    policy = train(tiny_config(out), progress=False)
    return out, policy


def observations(n, proprio=None):
    rng = np.random.default_rng(0)
    return [{"front": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)[::-1],     # negative strides, as dm_control
             "wrist": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
             "proprio": np.zeros(4, np.float32) if proprio is None else proprio} for _ in range(n)]


def test_training_writes_policy_log_and_config(trained):
    out, _ = trained
    assert json.loads((out / "config.json").read_text())["optim"]["steps"] == 6
    rows = read_log(out / "log.jsonl")
    assert [r["step"] for r in rows] == [2, 4, 6]
    assert all(np.isfinite(r["loss"]) and r["lr"] > 0 for r in rows)
    policy, meta = TSMaskPolicy.load(out / "policy.safetensors")
    assert meta["training"]["steps"] == 6 and meta["training"]["config"]["model"]["width"] == 32
    assert meta["code_version"].startswith("0.")
    assert policy.words.vocabulary == trained[1].words.vocabulary
    # the proprioception statistics of the training data travel with the checkpoint
    from tsmask_lite.pipeline.data import DemonstrationDataset

    mean, std = DemonstrationDataset(SAMPLE).proprio_statistics()      # no hold-out in tiny_config
    np.testing.assert_allclose(policy.model.backbone.proprio_proj.mean.numpy(), mean, rtol=1e-6)
    np.testing.assert_allclose(policy.model.backbone.proprio_proj.std.numpy(), std, rtol=1e-6)
    assert min(std) > 1e-3 and meta["vlm"]["proprio_std"] == pytest.approx(std)


def test_policy_predicts_real_action_chunks_within_the_normaliser_range(trained):
    policy = trained[1]
    chunk = policy.predict(observations(3), ["put the red cube in the bin"] * 3)
    assert chunk.shape == (3, 8, 4) and chunk.dtype == np.float32
    assert (chunk >= policy.normalizer.low - 1e-5).all() and (chunk <= policy.normalizer.high + 1e-5).all()


def test_policy_rejects_bad_observations(trained):
    policy = trained[1]
    with pytest.raises(ValueError, match="NaN"):
        policy.predict(observations(1, proprio=np.full(4, np.nan, np.float32)), ["put the red cube in the bin"])
    bad = observations(1)
    bad[0]["front"] = bad[0]["front"].astype(np.float32)
    with pytest.raises(ValueError, match="uint8"):
        policy.predict(bad, ["put the red cube in the bin"])
    with pytest.raises(ValueError, match="one instruction per observation"):
        policy.predict(observations(2), ["put the red cube in the bin"])


def test_chunk_controller_decodes_once_per_executed_part_of_a_chunk(trained):
    policy = trained[1]
    policy.execute = 4
    controller = ChunkController(policy, batch=2, generator=torch.Generator().manual_seed(3))
    obs, text = observations(2), ["put the red cube in the bin"] * 2
    actions = [controller.act(obs, text) for _ in range(8)]
    assert controller.decodes == 2 and actions[0].shape == (2, 4)
    first = policy.predict(obs, text, torch.Generator().manual_seed(3))     # the same draw: the same chunk
    np.testing.assert_allclose(actions[0], first[:, 0])
    np.testing.assert_allclose(actions[3], first[:, 3])


def test_policy_checkpoint_of_another_kind_is_a_clear_error(tmp_path):
    path = save_checkpoint(tmp_path / "x.safetensors", {"w": torch.zeros(2)}, {"kind": "toy"})
    with pytest.raises(ValueError, match="not a TS-Mask policy"):
        TSMaskPolicy.load(path)


def test_a_killed_run_resumes_to_exactly_the_uninterrupted_result(tmp_path, trained):
    out = tmp_path / "resumed"
    train(tiny_config(out), progress=False, stop_after=3)
    assert not (out / "policy.safetensors").exists()
    assert [r["step"] for r in read_log(out / "log.jsonl")] == [2, 3]
    resumed = train(tiny_config(out), progress=False)
    reference = trained[1].model.state_dict()
    for name, value in resumed.model.state_dict().items():
        torch.testing.assert_close(value, reference[name], rtol=0, atol=0, msg=name)
    assert [r["step"] for r in read_log(out / "log.jsonl")][-2:] == [4, 6]


def test_weight_average_warms_up_and_swaps_in_and_out():
    from tsmask_lite.pipeline.weight_average import WeightAverage

    model = torch.nn.Linear(2, 1)
    torch.nn.init.zeros_(model.weight)
    average = WeightAverage(model, decay=0.99)
    assert average.decay_at(1) == pytest.approx(2 / 11) and average.decay_at(10 ** 6) == 0.99
    with torch.no_grad():
        model.weight.fill_(1.0)
    average.update(model, step=1)                       # 2/11 of the old zeros, 9/11 of the new ones
    assert torch.allclose(average.shadow["weight"], torch.full((1, 2), 9 / 11))
    with average.applied(model):
        assert torch.allclose(model.weight, torch.full((1, 2), 9 / 11))
    assert torch.equal(model.weight, torch.ones(1, 2))
    with pytest.raises(ValueError, match="EMA decay"):
        WeightAverage(model, 1.0)


def test_an_ema_run_trains_the_same_weights_saves_their_average_and_resumes_exactly(tmp_path, trained):
    ema = train(tiny_config(tmp_path / "ema", ema_decay=0.9), progress=False)
    plain_log, ema_log = read_log(trained[0] / "log.jsonl"), read_log(tmp_path / "ema" / "log.jsonl")
    assert [r["loss"] for r in ema_log] == [r["loss"] for r in plain_log], "the average does not change training"
    raw = trained[1].model.state_dict()
    assert any(not torch.equal(v, raw[k]) for k, v in ema.model.state_dict().items() if v.is_floating_point())
    saved, _ = TSMaskPolicy.load(tmp_path / "ema" / "policy.safetensors")
    for name, value in saved.model.state_dict().items():
        torch.testing.assert_close(value, ema.model.state_dict()[name], rtol=0, atol=0)
    out = tmp_path / "ema_resumed"
    train(tiny_config(out, ema_decay=0.9), progress=False, stop_after=3)
    resumed = train(tiny_config(out, ema_decay=0.9), progress=False)
    for name, value in resumed.model.state_dict().items():
        torch.testing.assert_close(value, ema.model.state_dict()[name], rtol=0, atol=0, msg=name)
    with pytest.raises(ValueError, match="ema_decay must lie in"):
        tiny_config(out, ema_decay=1.0).validate()


def test_resume_refuses_a_different_config(tmp_path):
    out = tmp_path / "run"
    train(tiny_config(out), progress=False, stop_after=3)
    with pytest.raises(ValueError, match="different config"):
        train(tiny_config(out, lam=0.0), progress=False)


def test_resume_refuses_data_that_changed_since_the_run_started(tmp_path):
    import shutil

    data = tmp_path / "demos"
    shutil.copytree(SAMPLE, data)
    out = tmp_path / "run"
    train(tiny_config(out, data=str(data)), progress=False, stop_after=3)
    manifest = json.loads((data / "manifest.json").read_text())
    manifest["command"] = "the same data, collected by another command line"
    (data / "manifest.json").write_text(json.dumps(manifest))
    train(tiny_config(out, data=str(data)), progress=False, stop_after=4)       # the command is not the data
    manifest["normalizer"]["high"][0] += 0.5                                    # as a refit after more episodes
    (data / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="changed since this run started"):
        train(tiny_config(out, data=str(data)), progress=False)


def test_config_from_the_command_line_and_bad_values(tmp_path):
    config = parse_config(["--steps", "7", "--layer-aligned", "false", "--mask-scheme", "1d", "--lam", "0"])
    assert (config.optim.steps, config.model.layer_aligned, config.loss.mask_scheme, config.loss.lam) == (
        7, False, "1d", 0.0)
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"train": {"optim": {"steps": 9}, "loss": {"bin_sigma": 0.0}}}))
    config = parse_config(["--config", str(path), "--steps", "11"])
    assert (config.optim.steps, config.loss.bin_sigma) == (11, 0.0)
    path.write_text(json.dumps({"steps": 9, "bin_sigma": 0.0}))          # a flat config (old run folders) too
    assert parse_config(["--config", str(path)]).optim.steps == 9
    with pytest.raises(SystemExit):
        parse_config(["--mask-scheme", "3d"])
    for typo in ({"stpes": 9}, {"train": {"optim": {"stpes": 9}}}):
        path.write_text(json.dumps(typo))
        with pytest.raises(SystemExit):
            parse_config(["--config", str(path)])


def test_numpy_numbers_in_a_config_become_plain_python_values():
    config = TrainConfig().override(T=np.int64(8), steps=np.int32(5), lr=np.float32(0.5))
    assert (type(config.model.T), type(config.optim.steps), type(config.optim.lr)) == (int, int, float)
    assert json.loads(json.dumps(config.to_dict()))["model"]["T"] == 8            # config.json can be written
    config.validate()


def test_learning_rate_warms_up_then_decays_by_cosine():
    config = TrainConfig().override(steps=100, warmup_steps=10, lr=1e-3, min_lr_ratio=0.1)
    lrs = [learning_rate(config, s) for s in range(100)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:]))
    assert learning_rate(config, 100) == pytest.approx(1e-4)


def test_random_shift_moves_images_by_at_most_the_pad():
    g = torch.Generator().manual_seed(0)
    image = torch.zeros(16, 3, 16, 16, dtype=torch.uint8)
    image[:, :, 8, 8] = 255
    shifted = random_shift(image, 2, g)
    assert shifted.dtype == torch.uint8 and shifted.shape == image.shape
    ys, xs = torch.nonzero(shifted[:, 0] == 255, as_tuple=True)[1:]
    assert ((ys - 8).abs() <= 2).all() and ((xs - 8).abs() <= 2).all()
    assert len(set(zip(ys.tolist(), xs.tolist()))) > 1
    assert torch.equal(random_shift(image, 0, g), image)


def test_mean_interval_over_seeds():
    from tsmask_lite.experiments.ablations import mean_interval

    stats = mean_interval([0.5, 0.7, 0.6])
    assert stats["mean"] == pytest.approx(0.6) and stats["n"] == 3
    low, high = stats["interval"]
    assert low == pytest.approx(0.6 - 4.303 * 0.1 / 3 ** 0.5) and high > 0.6
    assert mean_interval([0.4])["interval"] is None


def test_paired_differences_subtract_the_first_variant_seed_by_seed():
    from tsmask_lite.experiments.ablations import paired_differences

    table = {"runs": {"a": [{"seed": 0, "val_mae": 0.30}, {"seed": 1, "val_mae": 0.20}, {"seed": 2, "val_mae": 0.25}],
                      "b": [{"seed": 2, "val_mae": 0.27}, {"seed": 0, "val_mae": 0.318}, {"seed": 1, "val_mae": 0.222}]}}
    paired = paired_differences(table)["b"]
    assert paired["minus"] == "a" and paired["differences"] == pytest.approx([0.018, 0.022, 0.02])
    low, high = paired["interval"]
    assert paired["mean"] == pytest.approx(0.02) and 0 < low < 0.02 < high      # all three positive, resolved
    table["runs"]["b"].pop()
    with pytest.raises(ValueError, match="seeds"):
        paired_differences(table)


def test_ablation_table_trains_each_variant_and_shares_identical_runs(tmp_path):
    from tsmask_lite.experiments.ablations import run_table

    base = tiny_config(tmp_path, steps=2, checkpoint_every=2, val_windows=16)
    results = run_table("unroll", base, seeds=[0], runs=tmp_path / "runs")
    assert set(results["variants"]) == {"lambda_0", "lambda_0.5", "lambda_1"}
    assert 0 <= results["variants"]["lambda_1"]["val_token_acc"]["mean"] <= 1
    assert set(results["paired"]) == {"lambda_0.5", "lambda_1"} and results["paired"]["lambda_1"]["minus"] == "lambda_0"
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [
        "2d_lam0.5_aligned_sigma1.5_seed0", "2d_lam0_aligned_sigma1.5_seed0", "2d_lam1_aligned_sigma1.5_seed0"]
    again = run_table("masks", base, seeds=[0], runs=tmp_path / "runs")     # its 2D run is reused, not retrained
    assert again["runs"]["2d"] == results["runs"]["lambda_0.5"]


def test_the_recipe_tables_levers_get_their_own_runs_and_its_base_is_the_2d_run(tmp_path):
    from tsmask_lite.experiments.ablations import REFERENCE, TABLES, run_name

    base = tiny_config(tmp_path)
    names = {v: run_name(base.override(**o, seed=2)) for v, o in TABLES["recipe"].items()}
    assert names["base"] == run_name(base.override(**TABLES["masks"]["2d"], seed=2)) == "2d_lam0.5_aligned_sigma1.5_seed2"
    assert names["ema"] == "2d_lam0.5_aligned_sigma1.5_ema0.999_seed2"
    assert names["unroll_fill"] == "2d_lam0.5_aligned_sigma1.5_fill_seed2"
    assert names["second_stage"] == "2d_lam0.5_aligned_sigma1.5_stage3_seed2"
    assert names["release_count"] == "2d_lam0.5_aligned_sigma1.5_releases_seed2"
    assert base.override(**TABLES["recipe"]["ema"]).optim.ema_decay == 0.999 and REFERENCE["recipe"] == "base"


def test_closed_loop_ablation_evaluates_each_run_once_on_the_same_layouts_and_pairs_by_seed(tmp_path, monkeypatch):
    import tsmask_lite.pipeline.evaluate as evaluate_module
    from tsmask_lite.envs import list_tasks
    from tsmask_lite.experiments.ablations import closed_loop_tables

    calls = []

    def fake_evaluate(checkpoint, tasks, episodes, seed=0, **_):
        calls.append((Path(checkpoint).parent.name, tuple(tasks), episodes, seed))
        # a rate that differs by run, so the pairing has something to subtract
        rate = 0.5 + 0.1 * ("lam0_" in str(checkpoint)) + 0.05 * int(Path(checkpoint).parent.name[-1])
        confused = {"stages": [{"done": True, "ever_lifted": True, "nearest_earlier_goal_m": None, "distance_to_goal_m": 0},
                               {"done": False, "ever_lifted": True, "nearest_earlier_goal_m": 0.01,
                                "distance_to_goal_m": 0.2}], "other_cubes_moved": []}
        return {"tasks": {t: rate for t in tasks}, "failed_seeds": {t: [] for t in tasks},
                "failures": {t: [confused] for t in tasks}}

    monkeypatch.setattr(evaluate_module, "evaluate", fake_evaluate)
    base = tiny_config(tmp_path, steps=2, checkpoint_every=2, val_windows=16)
    settings = {"eval_seed": 2000, "long_episodes": 3, "episodes": 2}
    snapshots = []
    results = closed_loop_tables(["unroll"], base, [0, 1], tmp_path / "runs", settings,
                                 on_run=lambda r: snapshots.append({k: list(v["seeds"]) for k, v in r["variants"].items()}))
    # every run evaluated twice (long tasks at 3 episodes, the others at 2), always at the same layouts
    assert len(calls) == 2 * 3 * 2 and {c[3] for c in calls} == {2000}
    assert {c[1]: c[2] for c in calls} == {tuple(list_tasks("long")): 3,
                                           tuple(t for t in list_tasks() if t.split("/")[0] in
                                                 ("spatial", "object", "goal")): 2}
    # seeds are taken in turn, so a sweep killed after seed 0 holds a complete paired set (the first
    # snapshot is what was there before any run: nothing)
    assert snapshots[0] == {"lambda_0": [], "lambda_0.5": [], "lambda_1": []}
    assert snapshots[3] == {"lambda_0": [0], "lambda_0.5": [0], "lambda_1": [0]} and len(snapshots) == 7
    paired = results["paired"]["lambda_0-lambda_0.5"]
    assert paired["seeds"] == [0, 1] and paired["average_success"]["differences"] == pytest.approx([0.1, 0.1])
    assert paired["mean"] == pytest.approx(0.1) and set(results["paired"]) == {"lambda_0-lambda_0.5", "lambda_1-lambda_0.5"}
    assert results["variants"]["lambda_1"]["average_success"] == pytest.approx([0.5, 0.55])
    assert results["variants"]["lambda_1"]["long_stage_confusions"] == [3, 3]        # one per long task
    # a second sweep (another table sharing the lambda 0.5 run) reuses the kept evaluations
    calls.clear()
    again = closed_loop_tables(["unroll"], base, [0, 1], tmp_path / "runs", settings)
    assert calls == [] and again["paired"] == results["paired"]
    closed_loop_tables(["unroll"], base, [0], tmp_path / "runs", {**settings, "eval_seed": 7})
    assert {c[3] for c in calls} == {7} and len(calls) == 3 * 2        # other layouts: evaluated afresh
    with pytest.raises(ValueError, match="unknown table"):
        closed_loop_tables(["nope"], base, [0], tmp_path / "runs", settings)


@pytest.fixture
def evaluated_runs(monkeypatch):
    """The folder names of the runs that closed-loop sweeps evaluate, each at 25% success (no environment)."""
    import tsmask_lite.pipeline.evaluate as evaluate_module

    calls = []

    def fake_evaluate(checkpoint, tasks, episodes, seed=0, **_):
        calls.append(Path(checkpoint).parent.name)
        return {"tasks": {t: 0.25 for t in tasks}, "failed_seeds": {t: [] for t in tasks},
                "failures": {t: [] for t in tasks}}

    monkeypatch.setattr(evaluate_module, "evaluate", fake_evaluate)
    return calls


def test_closed_loop_sweep_resumed_without_run_folders_takes_finished_runs_from_earlier_json(tmp_path, evaluated_runs):
    from tsmask_lite.experiments.ablations import closed_loop_tables, run_name, scores_of_earlier_sweeps

    calls = evaluated_runs
    base = tiny_config(tmp_path, steps=2, checkpoint_every=2, val_windows=16)
    settings = {"eval_seed": 2000, "long_episodes": 3, "episodes": 2}
    budget = {"steps": 2, **settings}
    kept_name = run_name(base.override(lam=0.5, seed=0))
    earlier = {"budget": budget, "variants": {"2d": {"runs": [kept_name], "average_success": [0.9],
                                                     "long_success": [0.7], "long_stage_confusions": [4]}}}
    (tmp_path / "earlier.json").write_text(json.dumps(earlier))
    (tmp_path / "other_budget.json").write_text(json.dumps({**earlier, "budget": {**budget, "steps": 3}}))
    scores = scores_of_earlier_sweeps([tmp_path / "other_budget.json", tmp_path / "missing.json"], budget)
    assert scores == {}                                  # another budget, or no file: nothing reused
    scores = scores_of_earlier_sweeps([tmp_path / "earlier.json"], budget)
    results = closed_loop_tables(["unroll"], base, [0], tmp_path / "runs", settings, earlier=scores)
    # the finished run is neither trained nor evaluated: its scores are the earlier JSON's
    assert kept_name not in calls and not (tmp_path / "runs" / kept_name).exists()
    assert results["reused"] == [kept_name] and len(calls) == 2 * 2
    row = results["variants"]["lambda_0.5"]
    assert (row["average_success"], row["long_success"], row["long_stage_confusions"]) == ([0.9], [0.7], [4])
    assert results["paired"]["lambda_0-lambda_0.5"]["average_success"]["differences"] == pytest.approx([0.25 - 0.9])


def test_a_sweep_with_only_trains_those_variants_and_reports_the_others_kept_runs(tmp_path, evaluated_runs):
    from tsmask_lite.experiments.ablations import _without_only, closed_loop_tables

    calls = evaluated_runs
    base = tiny_config(tmp_path, steps=2, checkpoint_every=2, val_windows=16)
    settings = {"eval_seed": 2000, "long_episodes": 3, "episodes": 2}
    first = closed_loop_tables(["unroll"], base, [0], tmp_path / "runs", settings, only={"lambda_0"})
    assert {v: r["seeds"] for v, r in first["variants"].items()} == {"lambda_0": [0], "lambda_0.5": [], "lambda_1": []}
    assert len(calls) == 2 and first["paired"] == {}
    calls.clear()
    second = closed_loop_tables(["unroll"], base, [0], tmp_path / "runs", settings, only={"lambda_0.5"})
    assert len(calls) == 2 and all("lam0.5" in c for c in calls)        # lambda 0's kept run is not redone
    assert second["variants"]["lambda_0"]["seeds"] == [0] and set(second["paired"]) == {"lambda_0-lambda_0.5"}
    # a sweep that trains nothing new still reports every finished run, from the start
    snapshots = []
    closed_loop_tables(["unroll"], base, [0], tmp_path / "runs", settings, only={"lambda_1"},
                       on_run=lambda r: snapshots.append({k: list(v["seeds"]) for k, v in r["variants"].items()}))
    assert snapshots[0] == {"lambda_0": [0], "lambda_0.5": [0], "lambda_1": []}
    with pytest.raises(ValueError, match="unknown variant"):
        closed_loop_tables(["unroll"], base, [0], tmp_path / "runs", settings, only={"lambda_9"})
    assert _without_only(["--table", "recipe", "--only", "a", "b", "--seeds", "0"]) == ["--table", "recipe", "--seeds", "0"]


def test_tasks_field_restricts_training_to_those_tasks(tmp_path):
    from tsmask_lite.pipeline.train import split_datasets

    train_set, val_set = split_datasets(tiny_config(tmp_path, tasks="spatial/left_cube_in_bin,object/red_cube_in_bin"))
    assert {str(ep["task"]) for ep in train_set.episodes} == {"spatial/left_cube_in_bin", "object/red_cube_in_bin"}
    assert val_set is None


def test_task_weights_draw_windows_in_proportion_and_reject_bad_entries(tmp_path):
    from tsmask_lite.pipeline.train import WindowSampler, parse_task_weights, split_datasets

    train_set, _ = split_datasets(tiny_config(tmp_path))
    tasks = np.array([str(train_set.episodes[e]["task"]) for e in train_set.episode_of])
    heavy = tasks[0]
    share = float(np.mean(tasks == heavy))
    generator = torch.Generator().manual_seed(0)
    drawn = tasks[WindowSampler(train_set, f"{heavy}=4")(20000, generator).numpy()]
    expected = 4 * share / (4 * share + 1 - share)
    assert abs(np.mean(drawn == heavy) - expected) < 0.02 and abs(share - expected) > 0.1
    # no weights: the uniform draw the loop made before the option existed
    uniform = WindowSampler(train_set, "")(64, torch.Generator().manual_seed(3))
    assert torch.equal(uniform, torch.randint(len(train_set), (64,), generator=torch.Generator().manual_seed(3)))
    assert parse_task_weights(" a/b=2 , c/d=0.5") == {"a/b": 2.0, "c/d": 0.5}
    for bad in ("a/b", "a/b=0", "a/b=-1", "=2", "a/b=nan", "a/b=x"):
        with pytest.raises(ValueError, match="task_weights entry"):
            parse_task_weights(bad)
    with pytest.raises(ValueError, match="does not hold"):
        WindowSampler(train_set, "goal/no_such_task=2")
    with pytest.raises(ValueError, match="task_weights entry"):
        tiny_config(tmp_path, task_weights="x=0").validate()


def test_the_second_stage_approach_runs_from_the_first_release_to_the_next_grasp(tmp_path):
    from tsmask_lite.pipeline.train import WindowSampler, split_datasets

    train_set, _ = split_datasets(tiny_config(tmp_path))
    approach = train_set.second_stage_approach()
    for entry, episode, first in zip(train_set.entries, train_set.episodes, train_set.firsts):
        mine = approach[first:first + len(episode["actions"])]
        on = episode["actions"][:, -1] > 0
        if not entry["task"].startswith("long/"):
            assert not mine.any()
            continue
        steps = np.flatnonzero(mine)
        assert steps.size and not on[steps].any()                     # suction off throughout
        assert on[steps[0] - 1] and not (on[:steps[0] - 1] & ~on[1:steps[0]]).any()   # the first release ...
        assert steps[-1] + 1 == len(on) or on[steps[-1] + 1]          # ... and ends at the next grasp
        assert np.all(np.diff(steps) == 1)                            # one stretch
    generator = torch.Generator().manual_seed(0)
    drawn = WindowSampler(train_set, "", second_stage_weight=3.0)(20000, generator).numpy()
    share = approach.mean()
    expected = 3 * share / (3 * share + 1 - share)
    assert abs(approach[drawn].mean() - expected) < 0.02 and 0 < share < expected
    with pytest.raises(ValueError, match="second_stage_weight must be a positive number"):
        tiny_config(tmp_path, second_stage_weight=0.0).validate()


def test_release_counts_count_the_gripper_releases_before_each_frame():
    from tsmask_lite.pipeline.data import gripper_releases, release_counts

    gripper = np.array([-1, 1, 1, -1, -1, 1, -1, -1], np.float32)       # grasp, release at 3, grasp, release at 6
    actions = np.stack([np.zeros_like(gripper), gripper], axis=1)
    assert gripper_releases(actions).tolist() == [3, 6]
    # frame t counts the releases among a_0 ... a_{t-1}: the release executed at step 3 shows from frame 4
    assert release_counts(actions).tolist() == [0, 0, 0, 0, 1, 1, 1, 2]
    assert release_counts(actions[:1]).tolist() == [0]


def test_a_release_count_policy_reads_the_releases_its_controller_counted(tmp_path):
    from tsmask_lite.pipeline.data import DemonstrationDataset, release_counts

    dataset = DemonstrationDataset(SAMPLE, release_count=True)
    plain = DemonstrationDataset(SAMPLE)
    assert dataset.frames["proprio"].shape[1] == plain.frames["proprio"].shape[1] + 1
    first, n = dataset.firsts[0], len(dataset.episodes[0]["actions"])
    np.testing.assert_array_equal(dataset.frames["proprio"][first:first + n, -1],
                                  release_counts(dataset.episodes[0]["actions"]))
    assert dataset.frames["proprio"][:, -1].max() >= 1                # the sample's episodes release the cube
    policy = train(tiny_config(tmp_path / "run", steps=2, release_count=True), progress=False)
    loaded, meta = TSMaskPolicy.load(tmp_path / "run" / "policy.safetensors")
    assert loaded.release_count and meta["release_count"] and meta["vlm"]["proprio_dim"] == 5
    with pytest.raises(ValueError, match="'releases' count"):
        loaded.predict(observations(1), ["put the red cube in the bin"])
    # the controller counts each environment's releases among the actions it returned, and feeds them
    seen = []
    policy.predict = lambda obs, text, generator: (seen.append([o["releases"] for o in obs]) or
                                                   np.tile(chunk, (len(obs), 1, 1)))
    policy.execute = 1
    chunk = np.zeros((8, 4), np.float32)
    controller = ChunkController(policy, batch=2)
    for suction in (1, -1, 1, -1, -1):                                   # two releases in environment 0
        chunk[:, -1] = suction
        controller.act(observations(2), ["put the red cube in the bin"] * 2, active=[True, suction < 0])
    assert seen == [[0], [0, 0], [1], [1, 0], [2, 0]] and controller.releases == [2, 0]
    controller.reset(0)
    assert controller.releases == [0, 0] and controller.gripper_on == [False, False]


def test_torchrun_two_processes_stay_in_sync(tmp_path):
    import os
    import subprocess
    import sys

    out = tmp_path / "ddp"
    args = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m",
            "tsmask_lite.pipeline.train", "--data", SAMPLE, "--out", str(out), "--steps", "4", "--batch-size", "4",
            "--width", "32", "--num-layers", "1", "--num-heads", "2", "--channels", "8", "--num-action-queries", "2",
            "--val-episodes-per-task", "0", "--log-every", "2", "--checkpoint-every", "2", "--warmup-steps", "1",
            "--threads", "1"]
    done = subprocess.run(args, capture_output=True, text=True, timeout=240, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr[-2000:]
    sync = json.loads((out / "sync.json").read_text())
    assert sync["world_size"] == 2 and sync["step"] == 4
    assert sync["checksums"][0] == sync["checksums"][1]
    _, meta = TSMaskPolicy.load(out / "policy.safetensors")
    assert meta["training"]["processes"] == 2
    single = train(tiny_config(tmp_path / "single", steps=4, batch_size=4, checkpoint_every=2, width=32,
                               num_heads=2, warmup_steps=1), progress=False)
    from tsmask_lite.pipeline.train import parameter_checksums
    assert parameter_checksums(single.model, 1)[0] != sync["checksums"][0]     # two processes saw more data


def test_probe_fits_a_linear_read_out_from_the_chosen_states(tmp_path):
    from tsmask_lite.experiments.probe import main, run_probe

    config = tiny_config(tmp_path, augment_shift=0)
    for readout in ("aq", "all"):
        result = run_probe(config, readout, steps=4, eval_every=2)
        assert [row["step"] for row in result["curve"]] == [2, 4]
        assert all(len(row["val_mae_per_dim"]) == 4 and np.isfinite(row["val_mae_per_dim"]).all()
                   for row in result["curve"])
    with pytest.raises(ValueError, match="unknown readout"):
        run_probe(config, "cls", steps=1, eval_every=1)
    out = tmp_path / "probe.json"
    main(["--data", SAMPLE, "--tasks", "", "--steps", "2", "--eval-every", "1", "--batch-size", "4",
          "--val-episodes-per-task", "0", "--json", str(out)])
    assert json.loads(out.read_text())["readout"] == "aq"


def test_course_scale_switches_train_log_and_reload(tmp_path):
    config = tiny_config(tmp_path, aq_readout=True, aq_summary=True, aux_weight=0.5)
    policy = train(config, progress=False)
    rows = read_log(tmp_path / "log.jsonl")
    assert all(r["aux_loss"] > 0 for r in rows)
    loaded, meta = TSMaskPolicy.load(tmp_path / "policy.safetensors")
    assert meta["expert"]["aux_regression"] and meta["expert"]["aq_summary"] and meta["vlm"]["aq_readout"]
    assert loaded.model.aux_head is not None and loaded.model.backbone.aq_readout is not None
    obs = observations(2)
    np.testing.assert_array_equal(loaded.predict(obs, ["put the red cube in the bin"] * 2, torch.Generator().manual_seed(0)),
                                  policy.predict(obs, ["put the red cube in the bin"] * 2, torch.Generator().manual_seed(0)))


@pytest.mark.parametrize("head", ["regression", "autoregressive"])
def test_baseline_heads_train_save_reload_and_act_through_the_same_policy(tmp_path, head):
    from tsmask_lite.baselines import BaselineModel

    config = tiny_config(tmp_path, head=head, steps=4, log_every=2, eval_every=4, aux_weight=0.0, aq_summary=False)
    policy = train(config, progress=False)
    rows = read_log(tmp_path / "log.jsonl")
    assert [r["step"] for r in rows] == [2, 4] and "mask_loss" not in rows[0]
    assert all(np.isfinite(r["loss"]) for r in rows)
    loaded, meta = TSMaskPolicy.load(tmp_path / "policy.safetensors")
    assert isinstance(loaded.model, BaselineModel) and meta["head"]["kind"] == head and "expert" not in meta
    obs = observations(3)
    chunk = loaded.predict(obs, ["put the red cube in the bin"] * 3, torch.Generator().manual_seed(0))
    assert chunk.shape == (3, 8, 4)
    np.testing.assert_array_equal(chunk, policy.predict(obs, ["put the red cube in the bin"] * 3,
                                                        torch.Generator().manual_seed(0)))
    with pytest.raises(ValueError, match="history"):
        loaded.predict_tokens(loaded.observation_batch(obs, ["put the red cube in the bin"] * 3), return_history=True)


def test_regression_baseline_loss_falls_when_fitting_one_batch(tmp_path):
    from tsmask_lite.pipeline.data import DemonstrationDataset
    from tsmask_lite.pipeline.train import make_policy

    dataset = DemonstrationDataset(SAMPLE)
    config = tiny_config(tmp_path, head="regression", aux_weight=0.0, aq_summary=False)
    model = make_policy(config, dataset).model.train()
    batch = dataset.batch(np.arange(0, 400, 25))
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss = model.loss(batch, batch["tokens"], batch["actions"], batch["valid"])["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.6 * losses[0]


def test_baseline_head_config_errors():
    from tsmask_lite.baselines import HeadConfig

    with pytest.raises(ValueError, match="unknown baseline head 'lstm'"):
        HeadConfig("lstm", 8, 4, 32)
    with pytest.raises(ValueError, match="head must be"):
        TrainConfig().override(head="lstm", aux_weight=0.0, aq_summary=False).validate()
    with pytest.raises(ValueError, match="aux_weight"):
        TrainConfig().override(head="regression", aux_weight=1.0).validate()


def test_layout_check_reports_a_collapsed_image_encoder(tmp_path):
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from tsmask_lite.experiments.layout_check import layout_check
    from tsmask_lite.pipeline.collect import collect
    from tsmask_lite.pipeline.data import DemonstrationDataset
    from tsmask_lite.pipeline.train import make_policy

    collect(tmp_path / "demos", ["object/red_cube_in_bin"], episodes=3, seed=0, noise=0.3)
    dataset = DemonstrationDataset(tmp_path / "demos")
    results = {}
    for conv_norm in (True, False):
        policy = make_policy(tiny_config(tmp_path, conv_norm=conv_norm), dataset)
        with torch.no_grad():                  # every pre-activation deep in GELU's flat region
            encoder = policy.model.backbone.image_encoder
            for conv in [*encoder.conv_stack, *encoder.patchify]:
                conv.bias.fill_(-50.0)
        results[conv_norm] = layout_check(policy, dataset, "object/red_cube_in_bin", episodes=3)
    assert results[True]["episodes"] == 3 and len(results[True]["conv_std"]) == 3
    assert min(results[True]["conv_std"]) > 1e-3 and max(results[False]["conv_std"]) < 1e-6
    assert all(0 <= p <= 1 for p in results[False]["p_x_positive"])
    assert np.ptp(results[False]["p_x_positive"]) < 1e-5           # blind: the same answer for every layout
    with pytest.raises(ValueError, match="no episode of task"):
        layout_check(policy, dataset, "goal/blue_on_red")


def test_the_policy_samples_tokens_by_default_and_greedy_is_repeatable(trained):
    policy = trained[1]
    assert policy.greedy is False                          # the paper's ReMask samples token values
    batch = policy.observation_batch(observations(4), ["put the red cube in the bin"] * 4)
    draws = [policy.predict_tokens(batch, torch.Generator().manual_seed(k)) for k in range(2)]
    assert not torch.equal(draws[0], draws[1])
    torch.testing.assert_close(policy.predict_tokens(batch, torch.Generator().manual_seed(0)), draws[0])
    torch.testing.assert_close(policy.predict_tokens(batch, torch.Generator().manual_seed(0), greedy=True),
                               policy.predict_tokens(batch, torch.Generator().manual_seed(1), greedy=True))


def test_a_diverging_run_stops_before_writing_non_finite_weights(tmp_path):
    from tsmask_lite.utils.checkpoint import load_checkpoint

    config = tiny_config(tmp_path, lr=1e6, steps=30, warmup_steps=1, checkpoint_every=1, log_every=1)
    with pytest.raises(FloatingPointError, match="training diverged at step"):
        train(config, progress=False)
    state = tmp_path / "state.safetensors"
    assert state.exists(), "the steps before the divergence were saved"
    tensors, meta = load_checkpoint(state)
    assert meta["step"] < 30 and all(torch.isfinite(t).all() for t in tensors.values() if t.is_floating_point())
    assert not (tmp_path / "policy.safetensors").exists()


@pytest.mark.parametrize("field", ["lr", "grad_clip", "bin_sigma", "lam", "temperature"])
def test_non_finite_numbers_in_the_recipe_are_refused(tmp_path, field):
    with pytest.raises(ValueError, match=f"{field} must be a finite number"):
        tiny_config(tmp_path, **{field: float("nan")}).validate()


def test_a_finished_run_is_never_overwritten_without_its_state(tmp_path):
    train(tiny_config(tmp_path, steps=2, checkpoint_every=2), progress=False)
    finished = (tmp_path / "policy.safetensors").read_bytes()
    (tmp_path / "state.safetensors").unlink()
    with pytest.raises(ValueError, match="holds a finished run"):
        train(tiny_config(tmp_path, steps=2, checkpoint_every=2, lr=5e-4), progress=False)
    assert (tmp_path / "policy.safetensors").read_bytes() == finished
    (tmp_path / "policy.safetensors").unlink()                 # config.json alone still names the run
    with pytest.raises(ValueError, match=r"different config \(\['lr'\]\)"):
        train(tiny_config(tmp_path, steps=2, checkpoint_every=2, lr=5e-4), progress=False)
    train(tiny_config(tmp_path, steps=2, checkpoint_every=2), progress=False)     # the same config starts again
    assert (tmp_path / "policy.safetensors").exists()


@pytest.mark.parametrize("field, value, message", [("val_windows", 0, "val_windows must be at least 1"),
                                                   ("augment_shift", -1, "augment_shift must be at least 0"),
                                                   ("val_episodes_per_task", -1, "val_episodes_per_task must be at least 0")])
def test_bad_data_settings_are_refused_before_training(tmp_path, field, value, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(tmp_path, **{field: value}).validate()
