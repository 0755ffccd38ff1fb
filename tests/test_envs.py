"""LIBERO-mini task suites in dm-control: names, observations, actions, success, experts."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tsmask_lite.envs import SUITES, list_tasks, make  # noqa: E402
from tsmask_lite.envs.experts import ScriptedExpert, run_expert  # noqa: E402
from tsmask_lite.envs.tasks import ACTION_DIM, PROPRIO_DIM, TASKS  # noqa: E402

LIBERO_MINI = [t for s in SUITES for t in list_tasks(s)]


def test_suites_and_names():
    names = LIBERO_MINI
    assert len(names) == 12 and len(set(names)) == 12
    assert list_tasks() == names + list_tasks("dmc"), "dm_control's tasks come after LIBERO-mini's"
    for suite in SUITES:
        assert len(list_tasks(suite)) >= 3 and all(n.startswith(suite + "/") for n in list_tasks(suite))
    assert all(len(TASKS[n].stages) == 2 for n in list_tasks("long")), "long tasks have two stages"
    assert len({TASKS[n].instruction for n in names}) == 12, "every task has its own instruction"
    with pytest.raises(ValueError, match="unknown task 'object/purple'.*spatial/left_cube_in_bin"):
        make("object/purple")
    with pytest.raises(ValueError, match="unknown suite"):
        list_tasks("kitchen")


def test_observations_actions_and_determinism():
    env = make("object/red_cube_in_bin", seed=3)
    first = env.reset().observation
    assert first["front"].shape == (64, 64, 3) and first["front"].dtype == np.uint8
    assert first["wrist"].shape == (64, 64, 3) and first["front"].std() > 5
    assert first["proprio"].shape == (PROPRIO_DIM,)
    spec = env.action_spec()
    assert spec.shape == (ACTION_DIM,) and np.all(spec.minimum == -1) and np.all(spec.maximum == 1)
    again = make("object/red_cube_in_bin", seed=3).reset().observation
    other = make("object/red_cube_in_bin", seed=4).reset().observation
    assert np.array_equal(first["front"], again["front"]), "same seed, same layout"
    assert not np.array_equal(first["front"], other["front"])
    z0 = first["proprio"][2]
    for _ in range(5):
        ts = env.step(np.array([0.0, 0.0, -1.0, 0.0]))
    assert ts.observation["proprio"][2] < z0 - 0.05, "dz < 0 moves the hand down"
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="action must hold real numbers, got dtype complex128"):
        env.step(np.array([0.0, 1j, 0.0, 0.0]))


def test_not_solved_at_start_and_image_size():
    env = make("long/red_in_bin_then_blue_on_plate", seed=0, image_size=32)
    ts = env.reset()
    assert ts.observation["wrist"].shape == (32, 32, 3)
    assert not env.task.success(env.physics) and ts.reward in (None, 0.0)


@pytest.mark.parametrize("name", LIBERO_MINI)
def test_expert_solves_each_task(name):
    env = make(name, seed=0)
    ok, steps = run_expert(env, seed=11)
    assert ok, f"expert failed {name} on seed 11"
    assert steps < TASKS[name].time_limit / env.control_timestep()


def test_spatial_names_follow_positions():
    env = make("spatial/left_cube_in_bin", seed=0)
    env.reset()
    xs = [env.task.cube_position(env.physics, slot)[0] for slot in ("left", "middle", "right")]
    assert xs[0] < xs[1] < xs[2]


def test_demonstrations_differ_between_seeds():
    env = make("object/blue_cube_in_bin", seed=0)
    env.random_state.seed(5)
    env.reset()
    a = ScriptedExpert(env.task, np.random.default_rng(1)).act(env.physics)
    b = ScriptedExpert(env.task, np.random.default_rng(2)).act(env.physics)
    assert not np.allclose(a, b)


@pytest.mark.parametrize("task, cameras, size, flags", [("object/red_cube_in_bin", ["front", "wrist"], 64, []),
                                                         ("dmc/reach_site", ["front", "left"], 84, []),
                                                         ("dmc/reach_site", ["front", "left", "wrist"], 84,
                                                          ["--cameras", "front", "left", "wrist"])])
def test_env_bench_writes_its_numbers(tmp_path, task, cameras, size, flags):
    import json

    from tsmask_lite.envs.bench import main
    main(["--task", task, "--steps", "5", "--repeats", "1", "--json", str(tmp_path / "bench.json"), *flags])
    result = json.loads((tmp_path / "bench.json").read_text())
    assert result["cameras"] == cameras and result["image_size"] == size
    assert result["env_steps_per_s"] > 0 and result["renders_per_s_one_camera"] > 0
    assert result["renders_per_s_physics_render"] > 0
    assert result["physics_only_control_steps_per_s"] > result["env_steps_per_s"], "rendering costs time"


def test_recording_keeps_a_post_success_tail_of_release_and_rise():
    from tsmask_lite.pipeline.collect import record_episode

    task = "object/red_cube_in_bin"
    env = make(task, seed=0)
    short, long = record_episode(env, task, 3, 0.3, post_success_steps=0), record_episode(env, task, 3, 0.3,
                                                                                          post_success_steps=5)
    assert short["success"] and long["success"]
    assert len(long["actions"]) == len(short["actions"]) + 5
    np.testing.assert_array_equal(long["actions"][:len(short["actions"])], short["actions"])
    assert (long["actions"][-5:, 3] < 0).all()                # suction stays off after the release
    assert env.task.terminate_on_success                      # evaluation episodes still end on success
    with pytest.raises(ValueError, match="post_success_steps"):
        record_episode(env, task, 3, 0.3, post_success_steps=-1)


def test_camera_observations_equal_a_fresh_render_every_step():
    env = make("object/red_cube_in_bin", seed=0, image_size=48)
    timestep = env.reset()
    for _ in range(3):
        for name, camera in (("front", "front"), ("wrist", "gantry/wrist")):
            np.testing.assert_array_equal(timestep.observation[name], env.physics.render(48, 48, camera_id=camera))
        timestep = env.step(np.array([0.5, -0.5, -0.3, 1.0]))
    env.reset()                                  # a new episode binds a new camera to the same scene
    np.testing.assert_array_equal(env.step(np.zeros(4)).observation["front"],
                                  env.physics.render(48, 48, camera_id="front"))


@pytest.mark.parametrize("seed", [-1, 2**32, 1.5, "3"])
def test_make_refuses_seeds_numpy_cannot_take_and_says_the_range(seed):
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*32\)"):
        make("object/red_cube_in_bin", seed=seed)


def test_make_takes_numpy_integers_and_refuses_a_zero_image_size():
    env = make("object/red_cube_in_bin", seed=np.int64(3), image_size=np.int64(32))
    assert env.reset().observation["front"].shape == (32, 32, 3)
    with pytest.raises(ValueError, match="image_size must be an integer of at least 8"):
        make("object/red_cube_in_bin", seed=0, image_size=0)


def test_dmc_tasks_keep_dm_controls_task_reward_and_add_instruction_and_proprio():
    from dm_control import manipulation

    env = make("dmc/reach_site", seed=3)
    reference = manipulation.load("reach_site_vision", seed=3)
    ts, ts_ref = env.reset(), reference.reset()
    assert set(ts.observation) == {"front", "left", "proprio"}
    for view in ("front", "left"):
        assert ts.observation[view].shape == (84, 84, 3) and ts.observation[view].dtype == np.uint8
    from dm_control.manipulation.shared import cameras
    for spec in (cameras.FRONT_CLOSE, cameras.LEFT_CLOSE):     # dm_control's own cameras, where it puts them
        np.testing.assert_allclose(env.physics.model.camera(spec.name).pos, spec.pos)
    assert ts.observation["proprio"].shape == (18,) and env.action_spec().shape == (9,)
    assert env.task.instruction == "move the hand to the red target"
    np.testing.assert_array_equal(env.physics.data.qpos, reference.physics.data.qpos)   # the same layout
    action = np.linspace(-0.5, 0.5, 9)
    for _ in range(5):
        ts, ts_ref = env.step(action), reference.step(action)
        assert ts.reward == ts_ref.reward                      # dm_control's reward, unchanged
    angles = env.physics.bind(env.task.arm.joints).qpos          # proprio: angles, fingers, pinch site; no velocities
    np.testing.assert_allclose(ts.observation["proprio"][:12], np.r_[np.sin(angles), np.cos(angles)], atol=1e-6)
    np.testing.assert_allclose(ts.observation["proprio"][-3:], env.physics.bind(env.task.hand.tool_center_point).xpos,
                               atol=1e-6)
    assert make("dmc/lift_brick", seed=0, image_size=32).reset().observation["front"].shape == (32, 32, 3)


def test_dmc_wrist_view_shows_the_brick_between_the_fingers_and_changes_nothing_else():
    from tsmask_lite.envs.dmc import DmcExpert

    with pytest.raises(ValueError, match=r"distinct views of \('front', 'left', 'wrist'\), got \['top'\]"):
        make("dmc/lift_brick", seed=0, cameras=["top"])
    with pytest.raises(ValueError, match="distinct views"):
        make("object/red_cube_in_bin", seed=0, cameras=["left"])
    plain, wrist = make("dmc/lift_brick", seed=5), make("dmc/lift_brick", seed=5, image_size=32,
                                                         cameras=["front", "wrist"])
    ts_plain, ts = plain.reset(), wrist.reset()
    assert set(ts_plain.observation) == {"front", "left", "proprio"}
    assert set(ts.observation) == {"front", "wrist", "proprio"} and ts.observation["wrist"].shape == (32, 32, 3)
    expert_plain, expert = DmcExpert(plain), DmcExpert(wrist)
    while expert.phase != "close":
        action = expert.act(wrist.physics)
        np.testing.assert_array_equal(action, expert_plain.act(plain.physics))   # the camera moves nothing
        ts = wrist.step(action)
        plain.step(action)
        assert not ts.last()
    np.testing.assert_array_equal(wrist.physics.data.qpos, plain.physics.data.qpos)

    def red(image: np.ndarray) -> float:                       # the brick is the scene's only red
        r, g, b = (image[..., k].astype(int) for k in range(3))
        return float(((r > 120) & (g < 80) & (b < 80)).mean())
    assert red(ts.observation["wrist"]) > 0.02, "as the fingers close, the brick is in the wrist view"
    assert red(ts.observation["wrist"]) > 10 * red(ts.observation["front"])   # 4 % against 0.1 % measured


def test_dmc_success_is_ten_consecutive_steps_at_reward_0_9():
    from tsmask_lite.envs.dmc import SuccessTracker

    tracker = SuccessTracker()
    assert not any(tracker.update(r) for r in [0.95] * 9 + [0.5] + [0.9] * 9)    # a dip restarts the count
    assert tracker.update(0.9) and tracker.update(0.0), "once succeeded, an episode stays succeeded"
    assert not SuccessTracker().update(None)


def test_dmc_failures_say_whether_the_brick_was_ever_raised():
    from tsmask_lite.envs.dmc import DmcExpert, make_dmc
    from tsmask_lite.pipeline.evaluate import RewardTracker, describe, failure_kind

    env = make_dmc("dmc/lift_brick", seed=0, render=False)
    env.random_state.seed(0)
    env.reset()
    idle = RewardTracker(env)
    for _ in range(20):
        env.step(np.zeros(9))
        idle.update()
    assert idle.report()["brick_raised_m"] < 0.02 and failure_kind(idle.report()) == "brick never raised"
    assert describe(idle.report()).endswith("; the brick was never raised")
    env.random_state.seed(0)
    env.reset()
    tracker, expert = RewardTracker(env), DmcExpert(env)
    while expert.phase != "lift" or expert.steps - expert.since < 40:
        env.step(expert.act(env.physics))
        tracker.update()
    report = tracker.report()
    assert report["brick_raised_m"] > 0.05 and failure_kind(report) == "brick raised, reward streak not reached"
    assert f"raised {100 * report['brick_raised_m']:.0f} cm at most" in describe(report)
    reach = make_dmc("dmc/reach_site", seed=0, render=False)
    reach.reset()
    assert "brick_raised_m" not in RewardTracker(reach).report()             # no brick on reach


@pytest.mark.parametrize("name, seeds", [("dmc/reach_site", range(4)), ("dmc/lift_brick", range(2))])
def test_dmc_experts_solve_their_tasks(name, seeds):
    from tsmask_lite.envs.dmc import make_dmc, run_dmc_expert

    env = make_dmc(name, seed=0, render=False)       # the expert reads state only
    for seed in seeds:
        ok, steps, total = run_dmc_expert(env, seed)
        assert ok and steps < 250 and total > 9, (name, seed, steps, total)


@pytest.mark.parametrize("name", ["dmc/lift_brick", "dmc/place_brick"])
def test_dmc_expert_turns_the_hand_the_nearer_way_to_the_brick(name):
    """The brick looks the same turned by 180 degrees, so of the two turns that grasp it the expert takes
    the one nearer the hand's orientation (a choice the policy can see); place takes the farther one only
    when the nearer one brings the hand within MIN_CLEARANCE of the pedestal."""
    from tsmask_lite.envs.dmc import DmcExpert, make_dmc

    env = make_dmc(name, seed=0, render=False)
    nearer = 0
    for seed in range(8):
        env.random_state.seed(seed)
        env.reset()
        expert = DmcExpert(env)
        expert._aim(env.physics)
        taken, other = expert._turn_error(env.physics), expert._turn_error(env.physics, expert.other_turn)
        assert abs(taken + other - np.pi) < 1e-6, (seed, taken, other)      # the two turns are 180 degrees apart
        if taken > other:                                                    # only place, only near the pedestal
            assert name == "dmc/place_brick" and expert._clearance(env.physics, expert.other_turn) < DmcExpert.MIN_CLEARANCE
        nearer += taken <= other
    assert nearer >= 6, nearer


@pytest.mark.parametrize("seed", [12, 61])
def test_dmc_place_expert_goes_down_half_closed_and_misses_the_pedestal(seed):
    """Layout 12: the open hand's fingertip landed on the pedestal beside the brick and the grasp failed;
    layout 61: the path straight to the brick passed over the pedestal low enough for a finger to hit it."""
    from tsmask_lite.envs.dmc import DmcExpert, make_dmc

    env = make_dmc("dmc/place_brick", seed=0, render=False)
    env.random_state.seed(seed)
    timestep, expert, at_grasp = env.reset(), DmcExpert(env), None
    while not timestep.last():
        timestep = env.step(expert.act(env.physics))
        if expert.phase == "close" and at_grasp is None:
            at_grasp = env.physics.bind(env.task.hand.joints).qpos.copy()
    assert at_grasp is not None and np.allclose(at_grasp, DmcExpert.PRESHAPE, atol=0.1), at_grasp
    assert env.succeeded


def test_dmc_tasks_go_through_collect_train_evaluate_and_the_viewer(tmp_path):
    """One camera, 9-D joint-velocity actions, 32-pixel images: properties of the suite, not constants."""
    import json

    from tests.test_policy_and_train import tiny_config
    from tsmask_lite.envs import DMC, interface
    from tsmask_lite.experiments.bench import main as bench_main
    from tsmask_lite.pipeline.collect import collect
    from tsmask_lite.pipeline.data import DemonstrationDataset
    from tsmask_lite.pipeline.evaluate import evaluate, trained_tasks
    from tsmask_lite.pipeline.policy import TSMaskPolicy
    from tsmask_lite.pipeline.train import train
    from tsmask_lite.pipeline.viewer import _Scene

    assert interface("dmc/reach_site") == DMC and DMC.cameras == ("front", "left") and DMC.action_dim == 9
    with pytest.raises(ValueError, match="cannot share one dataset"):
        collect(tmp_path / "mixed", ["dmc/reach_site", "object/red_cube_in_bin"], episodes=1, seed=0)
    manifest = collect(tmp_path / "d", ["dmc/reach_site"], episodes=2, seed=0, image_size=32)
    assert manifest["cameras"] == ["front", "left"] and manifest["action_dim"] == 9
    data = DemonstrationDataset(tmp_path / "d", T=4)
    assert data.cameras == ("front", "left") and data.actions.shape[1] == 9
    assert set(data.batch([0])) >= {"front", "left", "valid"}
    assert "wrist" not in data.batch([0])
    policy = train(tiny_config(tmp_path / "run", data=str(tmp_path / "d"), steps=2, T=4), progress=False)
    assert policy.cameras == ("front", "left") and policy.image_size == 32
    checkpoint = tmp_path / "run" / "policy.safetensors"
    assert trained_tasks(checkpoint) == ["dmc/reach_site"]
    summary = evaluate(checkpoint, ["dmc/reach_site"], 1, rollouts=tmp_path / "roll", progress=False)
    assert summary["suites"].keys() == {"dmc"} and summary["episodes"] == 1
    assert summary["mean_return"]["dmc/reach_site"] >= 0
    rollout = np.load(next((tmp_path / "roll").glob("*.npz")))
    assert rollout["front"].shape[1:] == rollout["left"].shape[1:] == (32, 32, 3) and rollout["actions"].shape[1] == 9
    assert rollout["predicted_path"].shape == (len(rollout["actions"]), 5, 3)       # T = 4: the pinch site's path
    bench_main(["--checkpoint", str(checkpoint), "--repeats", "1", "--json", str(tmp_path / "bench.json")])
    bench = json.loads((tmp_path / "bench.json").read_text())
    assert bench["D"] == 9 and bench["control_timestep_s"] == 0.04 and bench["remask_ms"] > 0   # dm_control's 25 Hz
    with pytest.raises(ValueError, match="trained on another suite"):
        evaluate(checkpoint, ["object/red_cube_in_bin"], 1, progress=False)
    loaded, _ = TSMaskPolicy.load(checkpoint)
    with pytest.raises(ValueError, match="reads camera 'front'"):
        loaded.observation_batch([{"proprio": np.zeros(18)}], ["lift the brick"])

    # the viewer's replay puts dm_control's randomised target where the recorded episode had it
    episode = np.load(tmp_path / "d" / "episodes" / "dmc__reach_site__0001.npz")
    env = make("dmc/reach_site", seed=int(episode["seed"]))
    env.random_state.seed(int(episode["seed"]))
    env.reset()
    import viser
    server = viser.ViserServer(host="127.0.0.1", port=8123, verbose=False)
    try:
        scene = _Scene(server, "dmc/reach_site", int(episode["seed"]))
        scene.set_qpos(episode["qpos"][0])
        np.testing.assert_allclose(scene.data.site_xpos, env.physics.data.site_xpos, atol=1e-9)
    finally:
        server.stop()


def test_dmc_cameras_are_a_choice_of_the_dataset_and_the_policy(tmp_path):
    from tests.test_policy_and_train import tiny_config
    from tsmask_lite.pipeline.collect import collect
    from tsmask_lite.pipeline.evaluate import evaluate
    from tsmask_lite.pipeline.policy import TSMaskPolicy
    from tsmask_lite.pipeline.train import train

    with pytest.raises(ValueError, match=r"distinct views of \('front', 'left', 'wrist'\)"):
        collect(tmp_path / "bad", ["dmc/reach_site"], episodes=1, seed=0, image_size=32, cameras=["front", "top"])
    manifest = collect(tmp_path / "d", ["dmc/reach_site"], episodes=1, seed=0, image_size=32, cameras=["front", "wrist"])
    assert manifest["cameras"] == ["front", "wrist"]
    with pytest.raises(ValueError, match=r"cameras \['front', 'wrist'\] \(this run: \['front', 'left'\]\)"):
        collect(tmp_path / "d", ["dmc/reach_site"], episodes=1, seed=0, image_size=32)     # resumed differently
    policy = train(tiny_config(tmp_path / "run", data=str(tmp_path / "d"), steps=1, T=4, separate_encoders=True),
                   progress=False)
    assert policy.cameras == ("front", "wrist")
    loaded, _ = TSMaskPolicy.load(tmp_path / "run" / "policy.safetensors")          # one encoder per view, kept
    assert len(loaded.model.backbone.camera_encoders) == 2 and loaded.model.backbone.image_encoder is None
    evaluate(tmp_path / "run" / "policy.safetensors", ["dmc/reach_site"], 1, rollouts=tmp_path / "roll", progress=False)
    rollout = np.load(next((tmp_path / "roll").glob("*.npz")))
    assert {"front", "wrist"} <= set(rollout.files) and "left" not in rollout.files   # only the policy's views


def test_pinch_path_follows_the_arm_when_it_moves_at_the_commanded_velocities():
    from tsmask_lite.envs.dmc import make_dmc, pinch_path

    env = make_dmc("dmc/reach_site", seed=0, render=False)
    env.reset()
    chunk = np.tile(np.r_[0.3, -0.2, 0.2, 0.0, 0.0, 0.0, np.zeros(3)], (4, 1))
    path = pinch_path(env, chunk)
    site = env.physics.bind(env.task.hand.tool_center_point)
    np.testing.assert_allclose(path[0], site.xpos)
    for action in chunk:                       # the real arm, moving freely in the air, ends near the prediction
        env.step(action)
    assert path.shape == (5, 3) and np.linalg.norm(path[-1] - path[0]) > 0.01
    assert np.linalg.norm(site.xpos - path[-1]) < 0.5 * np.linalg.norm(path[-1] - path[0])


def test_dmc_environment_ends_at_success_sums_the_return_and_refuses_bad_actions():
    from tsmask_lite.envs import succeeded
    from tsmask_lite.envs.dmc import SUCCESS_STEPS, DmcExpert, make_dmc

    env = make_dmc("dmc/reach_site", seed=0, render=False)
    env.random_state.seed(2)
    timestep, expert, rewards = env.reset(), DmcExpert(env), []
    while not timestep.last():
        timestep = env.step(expert.act(env.physics))
        rewards.append(timestep.reward)
    assert succeeded(env) and len(rewards) < 250, "the episode ends at success, not at the time limit"
    assert all(r >= 0.9 for r in rewards[-SUCCESS_STEPS:]) and env.episode_return == pytest.approx(sum(rewards))
    assert env.step(np.zeros(9)).first() and env.episode_return == 0 and not succeeded(env)   # the next step resets
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(9, np.nan))
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        env.step(np.zeros(4))


def test_dmc_expert_resumes_a_held_brick_and_otherwise_starts_the_approach():
    from tsmask_lite.envs.dmc import DmcExpert, make_dmc

    env = make_dmc("dmc/lift_brick", seed=0, render=False)
    env.random_state.seed(2)
    env.reset()
    expert = DmcExpert(env)
    fresh = DmcExpert(env)
    fresh.resume(env.physics)
    assert fresh.phase == "above"                        # nothing in the hand at the start
    while expert.phase != "close":
        env.step(expert.act(env.physics))
    missed = {mode: DmcExpert(env) for mode in ("approach", "direct")}   # at the brick, fingers half closed
    for mode, other in missed.items():
        other.resume(env.physics, mode)
    assert missed["approach"].phase == "above" and missed["direct"].phase == "down"
    assert missed["direct"]._turn_error(env.physics) < DmcExpert.AIM_TOLERANCE   # turned to the brick already
    with pytest.raises(ValueError, match="near_miss"):
        fresh.resume(env.physics, "straight")
    while expert.phase != "lift":
        env.step(expert.act(env.physics))
    for _ in range(10):                                  # the brick off the table, in the closed hand
        env.step(expert.act(env.physics))
    taken_over = DmcExpert(env)
    taken_over.resume(env.physics)
    tcp = env.physics.bind(env.task.hand.tool_center_point).xpos
    assert taken_over.phase == "lift" and np.allclose(taken_over.anchor, tcp)


def test_takeover_demonstrations_start_where_the_policy_left_the_arm(tmp_path):
    """The policy acts for the drawn number of steps, unrecorded; the first recorded frame is the state
    it left, and the base dataset's episodes are listed (linked, not re-recorded) before the new ones."""
    import json

    from tests.test_policy_and_train import tiny_config
    from tsmask_lite.pipeline.collect import collect, run_policy, takeover_step
    from tsmask_lite.pipeline.data import DemonstrationDataset, manifest_fingerprint
    from tsmask_lite.pipeline.policy import TSMaskPolicy
    from tsmask_lite.pipeline.train import train

    base = collect(tmp_path / "d", ["dmc/reach_site"], episodes=1, seed=0, image_size=32)
    train(tiny_config(tmp_path / "run", data=str(tmp_path / "d"), steps=1, T=4), progress=False)
    checkpoint = str(tmp_path / "run" / "policy.safetensors")
    with pytest.raises(ValueError, match="image_size"):
        collect(tmp_path / "t", ["dmc/reach_site"], episodes=1, seed=500, image_size=48,
                takeover=(checkpoint, 6, 6, "approach"), base=tmp_path / "d")
    with pytest.raises(ValueError, match=r"reads \('front', 'left'\) at 32 pixels; this run records \('front', 'wrist'\)"):
        collect(tmp_path / "t2", ["dmc/reach_site"], episodes=1, seed=500, image_size=32,
                cameras=["front", "wrist"], takeover=(checkpoint, 6, 6, "approach"))
    manifest = collect(tmp_path / "t", ["dmc/reach_site"], episodes=1, seed=500, image_size=32,
                       takeover=(checkpoint, 6, 6, "approach"), base=tmp_path / "d")
    assert [e["file"] for e in manifest["episodes"]] == ["episodes/dmc__reach_site__0000.npz",
                                                         "episodes/dmc__reach_site__0001.npz"]
    assert manifest["base"]["fingerprint"] == manifest_fingerprint(base) and manifest["takeover"]["steps"] == [6, 6]
    linked = tmp_path / "t" / manifest["episodes"][0]["file"]
    assert linked.read_bytes() == (tmp_path / "d" / base["episodes"][0]["file"]).read_bytes()
    episode = np.load(tmp_path / "t" / manifest["episodes"][1]["file"])
    # numbered, and so seeded, after the base's one episode per task
    assert int(episode["seed"]) == 501 and int(episode["takeover_step"]) == 6 == takeover_step(501, 6, 6)

    env = make("dmc/reach_site", seed=501, image_size=32)        # the state the policy leaves after 6 steps
    env.random_state.seed(501)
    start = env.reset()
    reset_qpos = env.physics.data.qpos.copy()
    policy = TSMaskPolicy.load(checkpoint)[0]
    run_policy(env, start, policy, 6, 501)
    np.testing.assert_allclose(episode["qpos"][0], env.physics.data.qpos, atol=1e-9)
    assert not np.allclose(episode["qpos"][0], reset_qpos)
    assert len(DemonstrationDataset(tmp_path / "t", T=4).episodes) == 1 + bool(episode["success"])
    with pytest.raises(ValueError, match="takeover"):           # resumed with another policy or steps
        collect(tmp_path / "t", ["dmc/reach_site"], episodes=1, seed=500, image_size=32,
                takeover=(checkpoint, 2, 9, "approach"), base=tmp_path / "d")
    assert json.loads((tmp_path / "t" / "manifest.json").read_text())["episodes"] == manifest["episodes"]
