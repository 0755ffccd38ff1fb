"""The evaluation command: intervals, seeds held out from the demonstrations, summaries, and a
real (short) run of a policy in the environment writing the JSON the issue asks for."""

import json
from pathlib import Path

import numpy as np
import pytest

from test_policy_and_train import tiny_config
from tsmask_lite.envs import list_tasks
from tsmask_lite.pipeline.collect import episode_seed
from tsmask_lite.pipeline.data import load_episode
from tsmask_lite.pipeline.evaluate import (
    chunk_path,
    evaluation_seed,
    first_episodes,
    main,
    paired_comparison,
    summarise,
    wilson_interval,
)
from tsmask_lite.pipeline.train import train


def test_wilson_interval_matches_known_values():
    low, high = wilson_interval(0, 10)
    assert low == 0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = wilson_interval(10, 10)
    assert low == pytest.approx(0.7225, abs=1e-4) and high == 1
    low, high = wilson_interval(45, 50)
    assert low < 0.9 < high
    with pytest.raises(ValueError):
        wilson_interval(0, 0)


def test_evaluation_layouts_never_reuse_demonstration_seeds():
    demo = {episode_seed(s, i, e) for s in (0, 1, 999) for i in range(12) for e in range(200)}
    evaluation = {evaluation_seed(s, i, e) for s in (0, 1, 999) for i in range(12) for e in range(200)}
    assert not demo & evaluation
    assert len({evaluation_seed(0, i, e) for i in range(12) for e in range(200)}) == 12 * 200


def test_summary_pools_suites_and_averages_tasks():
    outcomes = {"spatial/a": [True, False], "spatial/b": [True, True], "long/c": [False, False]}
    s = summarise(outcomes)
    assert s["tasks"] == {"spatial/a": 0.5, "spatial/b": 1.0, "long/c": 0.0}
    assert s["suites"] == {"spatial": 0.75, "long": 0.0}
    assert s["average_success"] == pytest.approx(0.5) and s["episodes"] == 6
    assert s["intervals"]["long"][0] == 0


def test_first_episodes_rebuilds_the_shorter_runs_outcomes_from_the_failed_seeds():
    tasks = list_tasks()[:2]
    outcomes = {tasks[0]: [True, False, True, False], tasks[1]: [False, True, True, True]}
    seeds = {t: [evaluation_seed(3, list_tasks().index(t), e) for e in range(4)] for t in tasks}
    summary = summarise(outcomes)
    summary.update(seed=3, episodes_per_task=4,
                   failed_seeds={t: [s for s, ok in zip(seeds[t], outcomes[t]) if not ok] for t in tasks})
    assert first_episodes(summary, 4)["tasks"] == summary["tasks"]
    two = first_episodes(summary, 2)
    assert two["tasks"] == {tasks[0]: 0.5, tasks[1]: 0.5} and two["episodes"] == 4
    assert two == summarise({t: o[:2] for t, o in outcomes.items()})
    with pytest.raises(ValueError, match="episodes_per_task"):
        first_episodes(summary, 5)


def test_chunk_path_integrates_clipped_deltas():
    path = chunk_path(np.zeros(3), np.array([[1, 0, 0, 1], [2, 0, -1, 1]]))
    np.testing.assert_allclose(path, [[0, 0, 0], [0.02, 0, 0], [0.04, 0, -0.02]])


def test_evaluate_command_writes_results_rollouts_and_videos(tmp_path):
    out = tmp_path / "run"
    train(tiny_config(out, steps=2, checkpoint_every=2), progress=False)
    json_path = tmp_path / "eval.json"
    main(["--checkpoint", str(out / "policy.safetensors"), "--episodes-per-task", "2", "--seed", "3",
          "--tasks", "object/red_cube_in_bin", "--json", str(json_path), "--rollouts", str(tmp_path / "roll"),
          "--videos", str(tmp_path / "vid"), "--parallel", "2", "--temperature", "1.5"])
    result = json.loads(json_path.read_text())
    assert result["decoding"]["temperature"] == 1.5 and result["decoding"]["greedy"] is False
    assert {"average_success", "episodes", "suites", "tasks", "intervals", "command"} <= set(result)
    assert result["episodes"] == 2 and set(result["tasks"]) == {"object/red_cube_in_bin"}
    assert 0 <= result["average_success"] <= 1
    files = sorted((tmp_path / "roll").glob("*.npz"))
    assert len(files) == 2
    episodes = [load_episode(f) for f in files]
    assert sum(len(ep["actions"]) for ep in episodes) == 2 * result["mean_steps"]["object/red_cube_in_bin"]
    episode = episodes[0]
    assert str(episode["task"]) == "object/red_cube_in_bin"
    assert episode["predicted_path"].shape == (len(episode["actions"]), 9, 3)
    assert (tmp_path / "vid" / "object__red_cube_in_bin__0000.mp4").stat().st_size > 1000
    # every failure is diagnosed as it happened, and a replay of its recording says the same
    from tsmask_lite.pipeline.evaluate import describe, diagnose
    failures = result["failures"]["object/red_cube_in_bin"]
    assert failures, "a 2-step policy should fail"
    assert [f["seed"] for f in failures] == result["failed_seeds"]["object/red_cube_in_bin"]
    replayed = {int(ep["seed"]): diagnose(str(ep["task"]), int(ep["seed"]), ep["qpos"]) for ep in episodes}
    for failure in failures:
        assert {k: failure[k] for k in ("stages", "other_cubes_moved")} == replayed[failure["seed"]]
        assert failure["what"] == describe(replayed[failure["seed"]])


def test_an_evaluation_on_onnx_runtime_takes_the_same_actions(tmp_path):
    pytest.importorskip("onnxruntime")
    out = tmp_path / "run"
    train(tiny_config(out, steps=2, checkpoint_every=2), progress=False)
    actions = {}
    for runtime in ("torch", "onnx"):
        json_path = tmp_path / f"{runtime}.json"
        main(["--checkpoint", str(out / "policy.safetensors"), "--episodes-per-task", "1", "--seed", "3",
              "--tasks", "object/red_cube_in_bin", "--json", str(json_path), "--rollouts", str(tmp_path / runtime),
              "--parallel", "1", "--runtime", runtime])
        assert json.loads(json_path.read_text())["decoding"]["runtime"] == runtime
        (episode,) = [load_episode(f) for f in (tmp_path / runtime).glob("*.npz")]
        actions[runtime] = episode["actions"]
    assert np.array_equal(actions["torch"], actions["onnx"])


def test_unknown_task_is_an_error_listing_valid_ones(tmp_path):
    with pytest.raises(SystemExit):
        main(["--checkpoint", "x.safetensors", "--tasks", "spatial/nope"])


def test_missing_or_corrupt_checkpoint_is_a_usage_error_naming_it(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--checkpoint", str(tmp_path / "none.safetensors"), "--tasks", "object/red_cube_in_bin"])
    assert "none.safetensors does not exist" in capsys.readouterr().err
    (tmp_path / "bad.safetensors").write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit):
        main(["--checkpoint", str(tmp_path / "bad.safetensors"), "--tasks", "object/red_cube_in_bin"])
    assert "bad.safetensors is corrupt" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["0", "-1", "nan"])
def test_temperature_must_be_a_positive_number(value, capsys):
    with pytest.raises(SystemExit):
        main(["--checkpoint", "x.safetensors", "--temperature", value])
    assert "--temperature must be a positive number" in capsys.readouterr().err


def test_diagnosis_of_a_finished_and_an_unfinished_episode():
    from tsmask_lite.pipeline.evaluate import describe, diagnose

    ep = load_episode("data/sample/episodes/long__red_in_bin_then_blue_on_plate__0000.npz")
    task, seed = str(ep["task"]), int(ep["seed"])
    done = diagnose(task, seed, ep["qpos"])
    assert [s["done"] for s in done["stages"]] == [True, True] and done["other_cubes_moved"] == []
    assert describe(done) == "stage 1 done; stage 2 done"
    early = diagnose(task, seed, ep["qpos"][:3])
    assert not any(s["done"] or s["ever_lifted"] for s in early["stages"])
    assert "the red cube was never picked up" in describe(early)
    from tsmask_lite.pipeline.evaluate import failure_kind
    assert failure_kind(early) == "stage 1 (red -> bin): never picked up"
    assert failure_kind(done) == "every stage done"
    lifted = {"stages": [dict(done["stages"][0]), dict(done["stages"][1], done=False)], "other_cubes_moved": []}
    assert failure_kind(lifted) == "stage 2 (blue -> plate): lifted, left off the goal"


def test_stage_confusion_is_a_later_cube_left_at_an_earlier_stage_goal():
    from tsmask_lite.pipeline.evaluate import diagnose, stage_confusion

    ep = load_episode("data/sample/episodes/long__red_in_bin_then_blue_on_plate__0000.npz")
    done = diagnose(str(ep["task"]), int(ep["seed"]), ep["qpos"])
    first, second = done["stages"]
    assert first["nearest_earlier_goal_m"] is None and second["nearest_earlier_goal_m"] > 0.05   # blue on the plate
    assert not stage_confusion(done)
    in_the_bin = dict(second, done=False, distance_to_goal_m=0.2, nearest_earlier_goal_m=0.02)
    assert stage_confusion({"stages": [first, in_the_bin], "other_cubes_moved": []})
    beside_its_goal = dict(in_the_bin, distance_to_goal_m=0.04)      # both goals close: a placing miss
    assert not stage_confusion({"stages": [first, beside_its_goal], "other_cubes_moved": []})
    never_lifted = dict(in_the_bin, ever_lifted=False)         # knocked there, not carried there
    assert not stage_confusion({"stages": [first, never_lifted], "other_cubes_moved": []})


def test_viewer_opens_policy_rollouts_with_their_predicted_paths(tmp_path):
    from tsmask_lite.pipeline.viewer import RolloutViewer

    out = tmp_path / "run"
    train(tiny_config(out, steps=2, checkpoint_every=2), progress=False)
    viewer = RolloutViewer.from_policy(out / "policy.safetensors", "object/red_cube_in_bin", seeds=[5],
                                       out=tmp_path / "live", port=8093)
    try:
        assert viewer.url.startswith("http://127.0.0.1:")
        paths = viewer.predicted[0]
        assert len(paths) == len(viewer.episodes[0]["actions"]) and paths[0].shape == (9, 3)
        viewer.show(3)
    finally:
        viewer.stop()
    assert len(list((tmp_path / "live").glob("*.npz"))) == 1


def test_offline_metrics_scores_checkpoints_beside_the_median_action(tmp_path):
    import shutil

    from tsmask_lite.experiments.offline_metrics import main as offline_main

    data = tmp_path / "demos"
    (data / "episodes").mkdir(parents=True)
    manifest = json.loads(Path("data/sample/manifest.json").read_text())
    entries = []
    for entry in manifest["episodes"][:2]:                      # two tasks, three copies of their episode each
        for k in range(3):
            name = entry["file"].replace("__0000", f"__{k:04d}")
            shutil.copy(Path("data/sample") / entry["file"], data / name)
            entries.append({**entry, "file": name})
    manifest.update(episodes=entries, tasks=[e["task"] for e in manifest["episodes"][:2]])
    (data / "manifest.json").write_text(json.dumps(manifest))
    run = tmp_path / "run"
    train(tiny_config(run, steps=2, checkpoint_every=2), progress=False)
    out = tmp_path / "offline.json"
    offline_main(["--checkpoints", str(run / "policy.safetensors"), "--data", str(data), "--windows", "32",
                  "--json", str(out)])
    result = json.loads(out.read_text())
    metrics = result["checkpoints"][str(run / "policy.safetensors")]
    assert 0 < metrics["val_mae"] < 2 and 0 <= metrics["val_within_2"] <= 1
    assert result["median_action_mae"] > 0 and result["command"].startswith("python -m tsmask_lite.experiments.offline_metrics")
    with pytest.raises(SystemExit):                              # every episode of data/sample would be held out
        offline_main(["--checkpoints", str(run / "policy.safetensors"), "--data", "data/sample"])


def test_paired_comparison_counts_layouts_and_gives_the_exact_mcnemar_p_value():
    a = {"seed": 0, "episodes_per_task": 20, "failed_seeds": {"x": [1, 2], "y": []}}
    b = {"seed": 0, "episodes_per_task": 20, "failed_seeds": {"x": [2, 3, 4, 5, 6, 7], "y": [8, 9, 10, 11, 12]}}
    result = paired_comparison(a, b)
    assert (result["a_only"], result["b_only"], result["neither"], result["both"]) == (10, 1, 1, 28)
    assert result["p_value"] == pytest.approx(2 * (1 + 11) / 2 ** 11)      # P(at most 1 of 11 discordant | fair coin), doubled
    swapped = paired_comparison(b, a)
    assert (swapped["a_only"], swapped["b_only"]) == (1, 10) and swapped["p_value"] == result["p_value"]
    assert paired_comparison(a, a)["p_value"] == 1.0
    with pytest.raises(ValueError, match="seed"):
        paired_comparison(a, {**b, "seed": 1})
    with pytest.raises(ValueError, match="different tasks"):
        paired_comparison(a, {**b, "failed_seeds": {"x": []}})
