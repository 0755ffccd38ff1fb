"""``python -m tsmask_lite.evaluate``: success rates of a trained policy on the course's tasks.

``--checkpoint PATH --episodes-per-task N --seed S --json OUT [--suites ...] [--rollouts DIR]
[--videos DIR] [--workers K]`` runs the policy on N fresh layouts of every task and writes
``{"average_success", "episodes", "suites": {name: rate}, "tasks": {name: rate}, "intervals": ...}``
with 95% Wilson intervals (the paper's Table I reports success rates per suite and their average).
Evaluation layouts come from seeds that demonstrations never use (``evaluation_seed``), so every
number is on held-out layouts. Episodes of one task run side by side, so one decode serves several
environments (the VLM still runs once per chunk per environment).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from tsmask_lite.envs import DMC_SUITE, SUITES, interface, list_tasks, make, succeeded
from tsmask_lite.envs.dmc import SUCCESS_REWARD, SUCCESS_STEPS, pinch_path
from tsmask_lite.envs.tasks import MAX_STEP
from tsmask_lite.pipeline.collect import episode_seed
from tsmask_lite.pipeline.policy import RUNTIMES, ChunkController, TSMaskPolicy
from tsmask_lite.utils.atomic import atomic_path, require_writable, save_npz_atomic, write_json_atomic
from tsmask_lite.utils.runtime import configure_rendering

EVALUATION_SEED_OFFSET = 10_000_000     # demonstrations use episode_seed(...) < 2 * 10**6 for seeds < 10**6


def evaluation_seed(seed: int, task_index: int, episode: int) -> int:
    """Layout seed of evaluation episode ``episode`` of the ``task_index``-th task: disjoint from the
    demonstration seeds of ``collect`` for any collection seed below one million."""
    return EVALUATION_SEED_OFFSET + episode_seed(seed, task_index, episode)


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial rate (sensible at 0% and 100%, unlike the normal one)."""
    if n <= 0:
        raise ValueError("an interval needs at least one episode")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def chunk_path(tcp: np.ndarray, chunk: np.ndarray) -> np.ndarray:
    """End-effector targets (T + 1, 3) a chunk of actions (T, D) would visit from ``tcp``."""
    steps = MAX_STEP * np.clip(np.asarray(chunk)[:, :3], -1, 1)
    return np.asarray(tcp)[None] + np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])


def run_episodes(policy: TSMaskPolicy, task: str, seeds: Sequence[int], parallel: int = 8,
                 record: bool = False, generator: torch.Generator | None = None) -> list[dict]:
    """Run the policy on ``task`` at each layout seed, ``parallel`` environments at a time, each
    rendering the policy's cameras at the policy's image size.

    Each result: ``success``, ``steps``, ``seed``, ``episode_return`` (the sum of the task's rewards),
    ``diagnosis`` (``StageTracker.report``, or ``RewardTracker.report`` on a ``dmc`` task, at the end)
    and, with ``record``, the episode arrays in the format of ``tsmask_lite.pipeline.data`` (images,
    proprio, actions, qpos, ...) plus ``predicted_path`` (n, T + 1, 3), the end-effector path of the
    chunk in force at each step (``chunk_path``; on a ``dmc`` task ``envs.dmc.pinch_path``).
    """
    available = interface(task).available_cameras
    if not set(policy.cameras) <= set(available):
        raise ValueError(f"the policy reads cameras {policy.cameras}, task {task} gives {available}: "
                         "it was trained on another suite")
    cameras = policy.cameras
    cartesian = task not in list_tasks(DMC_SUITE)      # end-effector deltas; the dmc tasks' are joint velocities
    envs = [make(task, seed=int(s), image_size=policy.image_size, cameras=cameras)
            for s in seeds[:max(1, min(parallel, len(seeds)))]]
    results = []
    for start in range(0, len(seeds), len(envs)):
        wave = list(seeds[start:start + len(envs)])
        timesteps, logs = [], []
        trackers = []
        for env, seed in zip(envs, wave):
            env.random_state.seed(int(seed))
            timesteps.append(env.reset())
            trackers.append(StageTracker(env) if cartesian else RewardTracker(env))
            logs.append({k: [] for k in (*cameras, "proprio", "actions", "qpos", "predicted_path")})
        controller = ChunkController(policy, len(wave), generator)
        instructions = [env.task.instruction for env in envs[:len(wave)]]
        done, steps, returns = [False] * len(wave), [0] * len(wave), [0.0] * len(wave)
        while not all(done):
            observations = [ts.observation for ts in timesteps]
            actions = controller.act(observations, instructions, active=[not d for d in done])
            for i, env in enumerate(envs[:len(wave)]):
                if done[i]:
                    continue
                if record:
                    log = logs[i]
                    for key in (*cameras, "proprio"):
                        log[key].append(np.asarray(observations[i][key]).copy())
                    log["actions"].append(actions[i])
                    log["qpos"].append(env.physics.data.qpos.copy())
                    log["predicted_path"].append(chunk_path(observations[i]["proprio"][:3], controller.chunks[i])
                                                 if cartesian else pinch_path(env, controller.chunks[i]))
                timesteps[i] = env.step(actions[i])
                trackers[i].update()
                steps[i] += 1
                returns[i] += timesteps[i].reward or 0.0
                done[i] = timesteps[i].last()
        for i, (env, seed) in enumerate(zip(envs, wave)):
            result = {"success": succeeded(env), "steps": steps[i], "seed": int(seed),
                      "episode_return": float(returns[i]), "diagnosis": trackers[i].report()}
            if record:
                result.update({k: np.stack(v) for k, v in logs[i].items()})
                result.update(instruction=np.array(env.task.instruction), task=np.array(task),
                              cameras=np.array(cameras), success_flag=np.array(result["success"]))
            results.append(result)
    return results


def save_rollout(path: str | Path, result: dict) -> Path:
    """Write one recorded rollout as an episode file the viewer and ``load_episode`` read."""
    arrays = {k: result[k] for k in (*result["cameras"], "cameras", "proprio", "actions", "qpos", "instruction",
                                     "task", "predicted_path")}
    arrays.update(success=result["success_flag"], seed=np.array(result["seed"]))
    return save_npz_atomic(path, arrays)


def save_video(path: str | Path, frames: np.ndarray, fps: float = 20.0) -> Path:
    """Write (n, H, W, 3) RGB frames as an MP4 (OpenCV), enlarged 4x for viewing."""
    import cv2

    path = Path(path)
    h, w = frames.shape[1:3]
    with atomic_path(path, suffix=".tmp.mp4") as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (4 * w, 4 * h))
        for frame in frames:
            writer.write(cv2.resize(frame[:, :, ::-1], (4 * w, 4 * h), interpolation=cv2.INTER_NEAREST))
        writer.release()
    return path


LIFTED_M = 0.02       # a cube or brick this far above its start was picked up


class StageTracker:
    """Follows the cubes through an episode for ``diagnose``: where each started and the highest it got."""

    def __init__(self, env) -> None:
        self.env = env
        self.start = self._positions()
        self.highest = {k: v[2] for k, v in self.start.items()}

    def _positions(self) -> dict[str, np.ndarray]:
        return {key: self.env.task.cube_position(self.env.physics, key) for key in self.env.task.named}

    def update(self) -> None:
        """Record the cubes' heights now (call after every step)."""
        for key, position in self._positions().items():
            self.highest[key] = max(self.highest[key], position[2])

    def report(self) -> dict:
        """Per stage, from the state now: done, how far its cube is from its goal and (after the first
        stage) from the nearest earlier stage's goal, whether it was ever lifted (2 cm above its
        start, ``LIFTED_M``); and which cubes no stage names moved more than 2 cm."""
        task, physics = self.env.task, self.env.physics
        end, stages = self._positions(), []
        goals = [task.place_position(physics, stage.place) for stage in task.spec.stages]

        def distance(key: str, goal: np.ndarray) -> float:
            return round(float(np.linalg.norm(end[key][:2] - goal[:2])), 3)

        for k, stage in enumerate(task.spec.stages):
            stages.append({"stage": k + 1, "pick": stage.pick, "place": stage.place,
                           "done": bool(task.stage_done(physics, stage)),
                           "distance_to_goal_m": distance(stage.pick, goals[k]),
                           "nearest_earlier_goal_m": min((distance(stage.pick, g) for g in goals[:k]), default=None),
                           "ever_lifted": bool(self.highest[stage.pick] > self.start[stage.pick][2] + LIFTED_M)})
        targets = {stage.pick for stage in task.spec.stages} | {stage.place for stage in task.spec.stages}
        moved = [k for k in end if k not in targets and np.linalg.norm(end[k][:2] - self.start[k][:2]) > 0.02]
        return {"stages": stages, "other_cubes_moved": moved}


class RewardTracker:
    """``StageTracker``'s counterpart on the ``dmc`` tasks, whose state is judged by their reward:
    the episode's best reward and the return so far, and on a task with a brick (lift, place) how high
    it ever got above its start: a failure that never raised it missed the grasp."""

    def __init__(self, env) -> None:
        self.env, self.best = env, 0.0
        self.brick = getattr(env.task, "_prop", None)       # dm_control keeps the prop private
        self.start_z = self._brick_z() if self.brick is not None else 0.0
        self.raised = 0.0

    def _brick_z(self) -> float:
        return float(self.brick.get_pose(self.env.physics)[0][2])

    def update(self) -> None:
        """Fold in the reward and the brick's height of the state now (call after every step)."""
        self.best = max(self.best, float(self.env.task.get_reward(self.env.physics)))
        if self.brick is not None:
            self.raised = max(self.raised, self._brick_z() - self.start_z)

    def report(self) -> dict:
        """The best reward reached, the return and (with a brick) ``brick_raised_m``, each rounded."""
        report = {"best_reward": round(self.best, 3), "episode_return": round(float(self.env.episode_return), 2)}
        if self.brick is not None:
            report["brick_raised_m"] = round(self.raised, 3)
        return report


def diagnose(task: str, seed: int, qpos: np.ndarray) -> dict:
    """What happened in a recorded episode (``qpos`` per step), replayed: ``StageTracker.report`` at
    its last recorded state (a recording holds the state before each action, so one step short of
    what ``run_episodes`` reports live)."""
    env = make(task, seed=seed)
    env.random_state.seed(int(seed))
    env.reset()

    def show(t: int) -> None:
        env.physics.data.qpos[:] = qpos[t]
        env.physics.forward()

    show(0)
    tracker = StageTracker(env)
    for t in range(1, len(qpos)):
        show(t)
        tracker.update()
    return tracker.report()


def describe(diagnosis: dict) -> str:
    """One line of plain words for a ``diagnose`` result (or a ``RewardTracker`` report)."""
    if "stages" not in diagnosis:
        line = (f"the reward peaked at {diagnosis['best_reward']:.2f} (success needs {SUCCESS_REWARD} for "
                f"{SUCCESS_STEPS} steps); return {diagnosis['episode_return']:.1f}")
        raised = diagnosis.get("brick_raised_m")
        if raised is None:
            return line
        return line + ("; the brick was never raised" if raised < LIFTED_M
                       else f"; the brick was raised {100 * raised:.0f} cm at most")
    parts = []
    for st in diagnosis["stages"]:
        if st["done"]:
            parts.append(f"stage {st['stage']} done")
        elif not st["ever_lifted"]:
            parts.append(f"stage {st['stage']}: the {st['pick']} cube was never picked up")
        else:
            parts.append(f"stage {st['stage']}: the {st['pick']} cube was lifted but ended "
                         f"{100 * st['distance_to_goal_m']:.0f} cm from the {st['place']}")
    if diagnosis["other_cubes_moved"]:
        parts.append("wrong cube(s) moved: " + ", ".join(diagnosis["other_cubes_moved"]))
    return "; ".join(parts)


STAGE_CONFUSION_RADIUS_M = 0.05


def stage_confusion(diagnosis: dict) -> bool:
    """True when a later stage's cube was lifted and left within 5 cm of an earlier stage's goal and
    more than 10 cm from its own: the policy did the earlier stage again with the next cube (a
    single-frame policy must read from the scene which stage it is in). A cube left beside its own
    goal is a placing miss, not a confusion, even where the two goals are close (a cube on the plate)."""
    return any(not st["done"] and st["ever_lifted"] and st.get("nearest_earlier_goal_m") is not None
               and st["nearest_earlier_goal_m"] < STAGE_CONFUSION_RADIUS_M
               and st["distance_to_goal_m"] > 2 * STAGE_CONFUSION_RADIUS_M for st in diagnosis.get("stages", ()))


def failure_kind(diagnosis: dict) -> str:
    """The class of a failed episode, by its first stage not done at the end: its cube never picked
    up, or lifted and left off its goal; ``"every stage done"`` when none is left (a timing miss). On a
    ``dmc`` task: whether its brick was ever raised (none on reach)."""
    if "stages" not in diagnosis:
        raised = diagnosis.get("brick_raised_m")
        if raised is None:
            return "reward streak not reached"
        return "brick never raised" if raised < LIFTED_M else "brick raised, reward streak not reached"
    for st in diagnosis["stages"]:
        if not st["done"]:
            what = "never picked up" if not st["ever_lifted"] else "lifted, left off the goal"
            return f"stage {st['stage']} ({st['pick']} -> {st['place']}): {what}"
    return "every stage done"


def summarise(outcomes: dict[str, list[bool]]) -> dict:
    """Rates per task, per suite and on average (over tasks), each with a 95% Wilson interval."""
    tasks = {name: float(np.mean(o)) for name, o in outcomes.items()}
    intervals = {name: wilson_interval(int(sum(o)), len(o)) for name, o in outcomes.items()}
    suites = {}
    for suite in (*SUITES, DMC_SUITE):
        pooled = [x for name, o in outcomes.items() if name.split("/")[0] == suite for x in o]
        if pooled:
            suites[suite] = float(np.mean(pooled))
            intervals[suite] = wilson_interval(int(sum(pooled)), len(pooled))
    everything = [x for o in outcomes.values() for x in o]
    intervals["average"] = wilson_interval(int(sum(everything)), len(everything))
    return {"average_success": float(np.mean(list(tasks.values()))), "episodes": len(everything),
            "suites": suites, "tasks": tasks, "intervals": {k: [round(a, 4), round(b, 4)] for k, (a, b) in intervals.items()}}


def first_episodes(summary: dict, episodes_per_task: int) -> dict:
    """``summarise`` of only the first ``episodes_per_task`` episodes of each task of an ``evaluate``
    summary (rebuilt from its ``failed_seeds``): the same layouts as a shorter run with the same seed,
    so two policies evaluated with different episode counts can be compared on identical layouts."""
    if not 1 <= episodes_per_task <= summary["episodes_per_task"]:
        raise ValueError(f"episodes_per_task must lie in [1, {summary['episodes_per_task']}], got {episodes_per_task}")
    all_tasks = list_tasks()
    outcomes = {}
    for task, failed in summary["failed_seeds"].items():
        failed = set(failed)
        seeds = [evaluation_seed(summary["seed"], all_tasks.index(task), e) for e in range(episodes_per_task)]
        outcomes[task] = [s not in failed for s in seeds]
    return summarise(outcomes)


def paired_comparison(a: dict, b: dict) -> dict:
    """Two ``evaluate`` summaries of the same layouts (same seed, tasks and episode count) compared
    episode by episode from their ``failed_seeds``: how many layouts only ``a`` solved, only ``b``,
    both, neither, and the exact two-sided McNemar p-value (a binomial test on the discordant
    layouts). Pairing removes the layout-to-layout variation that the two Wilson intervals both carry."""
    for key in ("seed", "episodes_per_task"):
        if a[key] != b[key]:
            raise ValueError(f"the runs differ in {key} ({a[key]} against {b[key]}): not the same layouts")
    if set(a["failed_seeds"]) != set(b["failed_seeds"]):
        raise ValueError("the runs cover different tasks: not the same layouts")
    counts = {"a_only": 0, "b_only": 0, "both": 0, "neither": 0}
    for task, failed_a in a["failed_seeds"].items():
        failed_a, failed_b = set(failed_a), set(b["failed_seeds"][task])
        counts["a_only"] += len(failed_b - failed_a)
        counts["b_only"] += len(failed_a - failed_b)
        counts["neither"] += len(failed_a & failed_b)
    counts["both"] = a["episodes_per_task"] * len(a["failed_seeds"]) - sum(counts.values())
    discordant, fewer = counts["a_only"] + counts["b_only"], min(counts["a_only"], counts["b_only"])
    tail = sum(math.comb(discordant, k) for k in range(fewer + 1)) / 2 ** discordant
    return {**counts, "p_value": min(1.0, 2 * tail)}


def trained_tasks(checkpoint: str | Path) -> list[str]:
    """The tasks a checkpoint was trained on, as its header lists them (in ``list_tasks`` order);
    LIBERO-mini's four suites for a checkpoint that lists none."""
    from tsmask_lite.utils.checkpoint import load_checkpoint

    listed = set(load_checkpoint(checkpoint)[1].get("training", {}).get("tasks", ()))
    return [t for t in list_tasks() if t in listed] or [t for s in SUITES for t in list_tasks(s)]


def _evaluate_task(job: tuple) -> tuple[str, list[dict]]:
    checkpoint, task, seeds, parallel, record, decoding, threads = job
    torch.set_num_threads(threads)
    policy, _ = TSMaskPolicy.load(checkpoint, **decoding)
    return task, run_episodes(policy, task, seeds, parallel, record, torch.Generator().manual_seed(seeds[0]))


def evaluate(checkpoint: str | Path, tasks: Sequence[str], episodes_per_task: int, seed: int = 0,
             parallel: int = 8, workers: int = 1, rollouts: Path | None = None, videos: Path | None = None,
             decoding: dict | None = None, progress: bool = True) -> dict:
    """Evaluate the policy in ``checkpoint`` on ``tasks``; returns the summary (see ``summarise``)
    plus the decoding settings used (the checkpoint's, overridden by ``decoding``), failed seeds,
    mean steps and wall time. ``rollouts``/``videos`` save every
    episode's recording and an MP4 of the first episode of each task."""
    all_tasks = list_tasks()
    unknown = [t for t in tasks if t not in all_tasks]
    if unknown:
        raise ValueError(f"unknown task(s) {unknown}; valid tasks: {', '.join(all_tasks)}")
    record = rollouts is not None or videos is not None
    policy, _ = TSMaskPolicy.load(checkpoint, **(decoding or {}))       # a bad file fails here, before any worker
    settings = {"num_iters": policy.num_iters, "execute": policy.execute, "greedy": policy.greedy,
                "temperature": policy.temperature, "runtime": policy.runtime}
    threads = max(1, torch.get_num_threads() // workers)
    jobs = [(str(checkpoint), task, [evaluation_seed(seed, all_tasks.index(task), e) for e in range(episodes_per_task)],
             parallel, record, dict(decoding or {}), threads) for task in tasks]
    start = time.perf_counter()
    results: dict[str, list[dict]] = {}
    bar = tqdm(total=len(jobs), desc="tasks", disable=not progress)

    def collect(task: str, episodes: list[dict]) -> None:
        results[task] = episodes
        for k, ep in enumerate(episodes):
            stem = f"{task.replace('/', '__')}__{k:04d}"
            if rollouts is not None:
                save_rollout(Path(rollouts) / f"{stem}.npz", ep)
            if videos is not None and k == 0:
                save_video(Path(videos) / f"{stem}.mp4", ep["front"])
        bar.update()

    if workers > 1:
        import multiprocessing as mp
        with mp.get_context("spawn").Pool(workers) as pool:
            for task, episodes in pool.imap_unordered(_evaluate_task, jobs):
                collect(task, episodes)
    else:
        for job in jobs:
            collect(*_evaluate_task(job))
    bar.close()
    outcomes = {t: [ep["success"] for ep in results[t]] for t in tasks}
    summary = summarise(outcomes)
    summary.update(seed=seed, episodes_per_task=episodes_per_task, checkpoint=str(checkpoint), decoding=settings,
                   mean_steps={t: float(np.mean([ep["steps"] for ep in results[t]])) for t in tasks},
                   mean_return={t: float(np.mean([ep["episode_return"] for ep in results[t]])) for t in tasks},
                   failed_seeds={t: [ep["seed"] for ep in results[t] if not ep["success"]] for t in tasks},
                   failures={t: [{"seed": ep["seed"], "what": describe(ep["diagnosis"]), **ep["diagnosis"]}
                                 for ep in results[t] if not ep["success"]] for t in tasks},
                   stage_confusions={t: sum(stage_confusion(ep["diagnosis"]) for ep in results[t] if not ep["success"])
                                     for t in tasks},
                   wall_s=round(time.perf_counter() - start, 1))
    return summary


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True, help="a policy.safetensors")
    parser.add_argument("--episodes-per-task", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--suites", nargs="*", default=None, choices=(*SUITES, DMC_SUITE),
                        help="default: the checkpoint's training tasks")
    parser.add_argument("--tasks", nargs="*", default=None,
                        help="task names (default: those of --suites, else the tasks the checkpoint was trained on, "
                             "else LIBERO-mini's four suites)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--rollouts", type=Path, default=None, help="save every episode here (for the viewer)")
    parser.add_argument("--videos", type=Path, default=None, help="save one MP4 per task here")
    parser.add_argument("--parallel", type=int, default=8, help="environments run side by side per task")
    parser.add_argument("--workers", type=int, default=1, help="processes (tasks are shared out)")
    parser.add_argument("--num-iters", type=int, default=None, help="ReMask iterations (default: the checkpoint's)")
    parser.add_argument("--execute", type=int, default=None, help="actions executed per chunk (default: checkpoint's)")
    parser.add_argument("--decode", choices=("sample", "greedy"), default=None,
                        help="sample tokens (the paper's ReMask) or take the arg-max (default: the checkpoint's)")
    parser.add_argument("--temperature", type=float, default=None,
                        help="softmax temperature of sampled tokens (default: the checkpoint's)")
    parser.add_argument("--runtime", choices=RUNTIMES, default=None,
                        help="decode with torch (default) or ONNX Runtime (the same tokens, faster; the onnx extra)")
    args = parser.parse_args(argv)
    for flag in ("episodes_per_task", "parallel", "workers"):
        if getattr(args, flag) < 1:
            parser.error(f"--{flag.replace('_', '-')} must be at least 1, got {getattr(args, flag)}")
    if args.temperature is not None and not (args.temperature > 0 and math.isfinite(args.temperature)):
        parser.error(f"--temperature must be a positive number, got {args.temperature}")
    require_writable(parser, [args.json], [args.rollouts, args.videos])      # before the episodes run
    configure_rendering()
    decoding = {k: v for k, v in (("num_iters", args.num_iters), ("execute", args.execute),
                                  ("temperature", args.temperature), ("runtime", args.runtime)) if v is not None}
    if args.decode is not None:
        decoding["greedy"] = args.decode == "greedy"
    try:
        tasks = args.tasks or ([t for s in args.suites for t in list_tasks(s)] if args.suites
                               else trained_tasks(args.checkpoint))
        summary = evaluate(args.checkpoint, tasks, args.episodes_per_task, args.seed, args.parallel, args.workers,
                           args.rollouts, args.videos, decoding)
    except (ValueError, FileNotFoundError) as exc:
        parser.error(str(exc))
    summary["command"] = "python -m tsmask_lite.evaluate " + " ".join(sys.argv[1:] if argv is None else argv)
    for name, rate in summary["tasks"].items():
        print(f"{name:>42}: {rate:.2f}")
    print("suites: " + ", ".join(f"{s} {r:.3f}" for s, r in summary["suites"].items())
          + f"; average {summary['average_success']:.3f} over {summary['episodes']} episodes")
    if args.json:
        write_json_atomic(args.json, summary)


if __name__ == "__main__":
    main()
