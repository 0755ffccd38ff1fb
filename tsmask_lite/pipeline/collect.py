"""``python -m tsmask_lite.collect``: demonstrations from the scripted experts.

``--out DIR --episodes-per-task N --seed S [--tasks ...] [--workers K]`` writes one compressed
``.npz`` per episode (the suite's camera images, proprioception, the expert's actions,
instruction, success flag), each
written atomically, skipping episodes already on disk (so an interrupted run resumes), then
``manifest.json``: schema version, the normalisation statistics of all actions, the command and
seed, and the episode list. Demonstrations are DART-style: the executed action is the expert's
plus Gaussian noise (``--noise``), the recorded label is the expert's clean action, so the data
show recoveries from small errors with correct labels. Evaluation episodes end on success, at the
first step with the suction off; recording goes on for ``--post-success-steps`` more steps (the
expert's release and rise), so a policy sees more than one "release" label per stage.

``--takeover CHECKPOINT [--takeover-steps LOW HIGH] [--base DIR]`` (``dmc`` tasks) records takeover
demonstrations instead: the policy acts first, unrecorded, then the expert resumes from the state it
left (``record_episode``); ``--base`` lists an existing dataset's episodes in the new folder too.

``--expert-check --episodes-per-task N --seed S --json PATH`` runs every task's expert on N layouts
(seeds S, S+1, ...) without saving anything and writes
``{"tasks": {"suite/task": {"success_rate": ..., "episodes": N, "mean_steps": ...}}, ...}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm.auto import tqdm

from tsmask_lite.utils.atomic import atomic_path, require_writable, save_npz_atomic, write_json_atomic
from tsmask_lite.utils.recipe import parse_with_recipe
from tsmask_lite.utils.runtime import configure_rendering

if TYPE_CHECKING:                                   # dm_control loads only when a command needs it
    from tsmask_lite.envs import SuiteInterface


def expert_check(tasks: list[str], episodes: int, seed: int) -> dict:
    """Success rate and mean episode length of each task's expert over ``episodes`` seeds (the
    ``dmc`` tasks' experts read state only, so their camera is not rendered)."""
    from tsmask_lite.envs import make
    from tsmask_lite.envs.dmc import DMC_TASKS, make_dmc
    from tsmask_lite.envs.experts import run_expert

    results = {}
    start = time.perf_counter()
    for name in tasks:
        env = make_dmc(name, seed=seed, render=False) if name in DMC_TASKS else make(name, seed=seed)
        outcomes = [run_expert(env, seed + k) for k in tqdm(range(episodes), desc=name, leave=False)]
        results[name] = {"success_rate": sum(ok for ok, _ in outcomes) / episodes, "episodes": episodes,
                         "mean_steps": sum(n for _, n in outcomes) / episodes,
                         "failed_seeds": [seed + k for k, (ok, _) in enumerate(outcomes) if not ok]}
    return {"tasks": results, "seed": seed, "seconds": round(time.perf_counter() - start, 1),
            "command": "python -m tsmask_lite.collect " + " ".join(sys.argv[1:])}


def episode_seed(seed: int, task_index: int, episode: int) -> int:
    """The layout seed of episode ``episode`` of the ``task_index``-th task (distinct across tasks)."""
    return seed + 100_000 * task_index + episode


def episode_path(out: Path, task: str, episode: int) -> Path:
    """Where one episode's file lives: ``out/episodes/suite__task__0007.npz``."""
    return out / "episodes" / f"{task.replace('/', '__')}__{episode:04d}.npz"


POST_SUCCESS_STEPS = 6


def run_policy(env, timestep, policy, steps: int, seed: int):
    """Execute ``policy`` (a ``TSMaskPolicy``, chunks as in evaluation) for ``steps`` control steps
    from ``timestep``, or until the episode ends; returns the last timestep."""
    import torch

    from tsmask_lite.pipeline.policy import ChunkController

    controller = ChunkController(policy, 1, torch.Generator().manual_seed(seed))
    for _ in range(steps):
        if timestep.last():
            break
        timestep = env.step(controller.act([timestep.observation], [env.task.instruction])[0])
    return timestep


def record_episode(env, task: str, seed: int, noise: float, post_success_steps: int = POST_SUCCESS_STEPS,
                   cameras: tuple[str, ...] | None = None, policy=None, takeover_step: int = 0,
                   near_miss: str = "approach") -> dict:
    """One DART-style expert episode of ``task``: execute expert action + noise, record the clean
    action; keep recording ``post_success_steps`` steps after the task first succeeds (or until the
    time limit). The noise goes on the motion dimensions only, never on the grasp: LIBERO-mini's
    end-effector deltas (std ``noise``, actions in [-1, 1]), the ``dmc`` arm's six joint velocities
    (std ``noise`` times each joint's velocity limit). ``cameras``: the views recorded (default: the suite's).

    With ``policy`` (``dmc`` tasks only), a takeover demonstration: the policy acts for the first
    ``takeover_step`` steps, unrecorded, then the expert resumes from that state (``DmcExpert.resume``,
    with ``near_miss``)
    and is recorded for at most the task's own episode length, so the data hold the expert's
    corrections from the states the policy drives into (as DAgger's do, with the expert's own chunks
    as labels). Give such an environment an unbounded time limit."""
    import numpy as np

    from tsmask_lite.envs import interface, succeeded
    from tsmask_lite.envs.dmc import DMC_TASKS, DmcEnvironment, DmcExpert
    from tsmask_lite.envs.experts import ScriptedExpert

    if post_success_steps < 0:
        raise ValueError(f"post_success_steps must be >= 0, got {post_success_steps}")
    dmc = isinstance(env, DmcEnvironment)
    if policy is not None and not dmc:
        raise ValueError(f"takeover demonstrations need a dmc task (its expert resumes from any state), got {task}")
    stopper = env if dmc else env.task                  # who ends an episode on success
    cameras = interface(task).cameras if cameras is None else cameras
    spec = env.action_spec()
    moving = slice(0, 6) if dmc else slice(0, 3)
    scale = noise * (spec.maximum[moving] if dmc else 1.0)
    env.random_state.seed(seed)
    stopper.terminate_on_success = False
    try:
        timestep = env.reset()
        rng = np.random.default_rng(seed)
        budget = float("inf")
        if policy is not None:
            timestep = run_policy(env, timestep, policy, takeover_step, seed)
            budget = round(DMC_TASKS[task].time_limit / env.control_timestep())
        expert = DmcExpert(env) if dmc else ScriptedExpert(env.task, rng)
        if policy is not None:
            expert.resume(env.physics, near_miss)
        frames = {k: [] for k in (*cameras, "proprio", "actions", "qpos")}
        after_success = 0
        while not timestep.last() and after_success <= post_success_steps and len(frames["actions"]) < budget:
            action = expert.act(env.physics)
            frames["qpos"].append(env.physics.data.qpos.copy())
            for key in (*cameras, "proprio"):
                frames[key].append(timestep.observation[key])
            frames["actions"].append(action.astype(np.float32))
            executed = action.copy()
            executed[moving] = np.clip(executed[moving] + rng.normal(0, 1, executed[moving].shape) * scale,
                                       spec.minimum[moving], spec.maximum[moving])
            timestep = env.step(executed)
            after_success += after_success > 0 or succeeded(env)
    finally:
        stopper.terminate_on_success = True
    # success as evaluation counts it (an episode ends the first time the task is solved), so that what the
    # tail does afterwards (the noisy rise can knock a stacked cube) does not drop the demonstration
    arrays = {k: np.stack(v) for k, v in frames.items()}
    arrays["proprio"] = arrays["proprio"].astype(np.float32)
    return {**arrays, "cameras": np.array(cameras), "success": np.array(after_success > 0),
            "instruction": np.array(env.task.instruction), "task": np.array(task), "seed": np.array(seed),
            **({"takeover_step": np.array(takeover_step)} if policy is not None else {})}


def takeover_step(seed: int, low: int, high: int) -> int:
    """The step (in [low, high]) at which the expert takes over the episode at layout ``seed``."""
    import numpy as np

    return int(np.random.default_rng([seed, 1]).integers(low, high + 1))


_POLICIES: dict = {}             # a worker's takeover policy, loaded once


def _collect_job(job: tuple) -> str:
    task, episode, seed, noise, image_size, out, post_success_steps, cameras, takeover = job
    from tsmask_lite.envs import make

    path = episode_path(Path(out), task, episode)
    if path.exists():
        return str(path)
    if takeover is None:
        env = make(task, seed=seed, image_size=image_size, cameras=cameras)
        save_npz_atomic(path, record_episode(env, task, seed, noise, post_success_steps, cameras))
        return str(path)
    import torch

    from tsmask_lite.envs.dmc import make_dmc
    from tsmask_lite.pipeline.policy import TSMaskPolicy

    checkpoint, low, high, near_miss = takeover
    if checkpoint not in _POLICIES:
        torch.set_num_threads(1)
        _POLICIES[checkpoint] = TSMaskPolicy.load(checkpoint)[0]
    env = make_dmc(task, seed, image_size, cameras=tuple(cameras), time_limit=float("inf"))
    save_npz_atomic(path, record_episode(env, task, seed, noise, post_success_steps, cameras,
                                         _POLICIES[checkpoint], takeover_step(seed, low, high), near_miss))
    return str(path)


SETTINGS_FILE = "collect_settings.json"


def _refuse_other_settings(out: Path, settings: dict) -> dict | None:
    """The previous manifest of ``out`` (None if there is none); a folder whose episodes were made
    with other settings (the settings file written when collection starts, else the manifest's) is
    refused with the difference named, so a manifest never describes episodes it did not make."""
    manifest_path, settings_path = out / "manifest.json", out / SETTINGS_FILE
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else None
    before = json.loads(settings_path.read_text()) if settings_path.exists() else manifest
    if before is not None:    # a setting an old manifest did not record is not compared, but one written
        from tsmask_lite.envs import LIBERO_MINI  # before cameras were recorded is LIBERO-mini's

        before = {"cameras": list(LIBERO_MINI.cameras), "action_dim": LIBERO_MINI.action_dim, **before}
        differ = [k for k, v in settings.items() if k in before and before[k] != v]
        if differ:
            named = ", ".join(f"{k} {before[k]} (this run: {settings[k]})" for k in differ)
            raise ValueError(f"{out} holds episodes collected with {named}; resume with those settings, "
                             "or collect into another --out")
    write_json_atomic(settings_path, settings)
    return manifest


def suite_interface(tasks: list[str]) -> SuiteInterface:
    """The one ``envs.SuiteInterface`` all ``tasks`` share; tasks of suites with different cameras
    or action sizes cannot share a dataset, and are refused."""
    from tsmask_lite.envs import interface

    interfaces = {t: interface(t) for t in tasks}
    if len(set(interfaces.values())) > 1:
        by_kind = {f"{i.cameras}, {i.action_dim}-D actions": [t for t in tasks if interfaces[t] == i]
                   for i in set(interfaces.values())}
        raise ValueError(f"these tasks differ in cameras or action size and cannot share one dataset: {by_kind}; "
                         "collect each suite into its own --out")
    return interfaces[tasks[0]]


def collect(out: Path, tasks: list[str], episodes: int, seed: int, noise: float = 0.3, image_size: int | None = None,
            workers: int = 1, post_success_steps: int = POST_SUCCESS_STEPS,
            cameras: list[str] | None = None, takeover: tuple[str, int, int, str] | None = None,
            base: Path | None = None) -> dict:
    """Record ``episodes`` demonstrations per task into ``out`` (resuming; the ``*.tmp.npz`` files a
    killed run left are removed first), then write the manifest. ``image_size`` defaults to the
    suite's, ``cameras`` (the views recorded) to the suite's default ones. A rerun must use the folder's settings (seed, noise, image size, post-success steps,
    cameras); the tasks and episodes an earlier run listed stay in the manifest beside this run's.

    ``takeover`` = (checkpoint, low, high, near_miss): takeover demonstrations (``record_episode``), the
    expert taking over from the policy at a step drawn in [low, high] per layout, a missed grasp
    handled as ``near_miss`` says (``DmcExpert.resume``). ``base``: a dataset folder
    whose episodes are linked into ``out`` first (hard links where the disk allows, else copies) and
    listed in its manifest, numbered before this run's, so one folder trains on both."""
    import numpy as np

    from tsmask_lite.pipeline.data import SCHEMA_VERSION, load_episode, manifest_fingerprint
    from tsmask_lite.tokenizer import ActionNormalizer

    suite = suite_interface(tasks)
    image_size = suite.image_size if image_size is None else image_size
    cameras = suite.cameras if cameras is None else suite.check_cameras(cameras)
    out = Path(out)
    base_manifest = _base_manifest(base, image_size, cameras, suite.action_dim) if base is not None else None
    if takeover is not None:
        _check_takeover_policy(takeover[0], image_size, cameras)
    out.mkdir(parents=True, exist_ok=True)
    extra = {"takeover": list(takeover[:3]) if takeover else None, "takeover_near_miss": takeover[3] if takeover else None,
             "base": str(base) if base is not None else None}
    previous = _refuse_other_settings(out, {"seed": seed, "noise": noise, "image_size": image_size,
                                            "post_success_steps": post_success_steps,
                                            "cameras": list(cameras), "action_dim": suite.action_dim,
                                            **{k: v for k, v in extra.items() if v is not None}})
    for leftover in out.rglob("*.tmp.npz"):      # half-written episodes of a killed run: never loaded
        leftover.unlink()
    if base_manifest:
        link_episodes(base, out, base_manifest)
    first = base_manifest["episodes_per_task"] if base_manifest else 0
    jobs = [(t, k, episode_seed(seed, i, k), noise, image_size, str(out), post_success_steps, cameras, takeover)
            for i, t in enumerate(tasks) for k in range(first, first + episodes)]
    todo = [j for j in jobs if not episode_path(out, j[0], j[1]).exists()]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="episodes")
    if workers > 1:
        import multiprocessing as mp
        with mp.get_context("spawn").Pool(workers) as pool:
            for _ in pool.imap_unordered(_collect_job, todo):
                bar.update()
    else:
        for job in todo:
            _collect_job(job)
            bar.update()
    bar.close()
    task_of = {e["file"]: e["task"] for e in previous["episodes"]} if previous else {}    # an earlier run's: kept
    if base_manifest:
        task_of.update({e["file"]: e["task"] for e in base_manifest["episodes"]})
        tasks = base_manifest["tasks"] + [t for t in tasks if t not in base_manifest["tasks"]]
        episodes += first
    task_of.update({str(episode_path(out, t, k).relative_to(out)): t for t, k, *_ in jobs})
    if previous:
        tasks = previous["tasks"] + [t for t in tasks if t not in previous["tasks"]]
        episodes = max(episodes, previous["episodes_per_task"])
    paths = [out / f for f in sorted(task_of, key=lambda f: (tasks.index(task_of[f]), f))]     # task, then episode
    episodes_meta, actions, instructions = [], [], set()
    for path in paths:
        ep = load_episode(path)
        actions.append(ep["actions"])
        instructions.add(str(ep["instruction"]))
        episodes_meta.append({"file": str(path.relative_to(out)), "task": str(ep["task"]), "steps": len(ep["actions"]),
                              "success": bool(ep["success"]), "seed": int(ep["seed"])})
    manifest = {"schema_version": SCHEMA_VERSION, "image_size": image_size, "noise": noise, "seed": seed,
                "cameras": list(cameras), "action_dim": suite.action_dim,
                "post_success_steps": post_success_steps,
                "episodes_per_task": episodes, "tasks": tasks,
                "normalizer": ActionNormalizer.fit(np.concatenate(actions), method="quantile").to_dict(),
                "instructions": sorted(instructions),
                "command": "python -m tsmask_lite.collect " + " ".join(sys.argv[1:]), "episodes": episodes_meta}
    if takeover:
        manifest["takeover"] = {"checkpoint": takeover[0], "steps": list(takeover[1:3]), "near_miss": takeover[3]}
    if base_manifest:
        manifest["base"] = {"path": str(base), "fingerprint": manifest_fingerprint(base_manifest)}
    write_json_atomic(out / "manifest.json", manifest)
    return manifest


def _base_manifest(base: Path, image_size: int, cameras: tuple[str, ...], action_dim: int) -> dict:
    """The manifest of dataset ``base``, checked to match this run's images, cameras and actions."""
    base = Path(base)
    try:
        manifest = json.loads((base / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"base dataset {base}: manifest.json is missing or unreadable: {exc}") from exc
    mine = {"image_size": image_size, "cameras": list(cameras), "action_dim": action_dim}
    differ = {k: manifest.get(k) for k, v in mine.items() if manifest.get(k) != v}
    if differ:
        raise ValueError(f"base dataset {base} has {differ}, this run records {mine}")
    return manifest


def _check_takeover_policy(checkpoint: str, image_size: int, cameras: tuple[str, ...]) -> None:
    """A takeover policy must read views among those recorded, at the recorded size."""
    from tsmask_lite.pipeline.policy import TSMaskPolicy

    policy = TSMaskPolicy.load(checkpoint)[0]
    if not set(policy.cameras) <= set(cameras) or policy.image_size != image_size:
        raise ValueError(f"takeover policy {checkpoint} reads {policy.cameras} at {policy.image_size} pixels; "
                         f"this run records {tuple(cameras)} at {image_size}")


def link_episodes(base: Path, out: Path, manifest: dict) -> None:
    """Hard-link (or copy, across disks) every episode file ``manifest`` lists from ``base`` into ``out``."""
    import os
    import shutil

    for entry in manifest["episodes"]:
        source, target = Path(base) / entry["file"], Path(out) / entry["file"]
        if target.exists():
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(source, target)
        except OSError:                       # another disk: a copy, written atomically
            with atomic_path(target) as partial:
                shutil.copyfile(source, partial)


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.collect", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--expert-check", action="store_true", help="run the experts without saving")
    parser.add_argument("--out", type=Path, default=None, help="dataset folder (required unless --expert-check)")
    parser.add_argument("--episodes-per-task", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tasks", nargs="*", default=None, help="task names (default: all)")
    parser.add_argument("--noise", type=float, default=0.3, help="std of the executed-action noise (DART)")
    parser.add_argument("--post-success-steps", type=int, default=POST_SUCCESS_STEPS,
                        help="steps recorded after the task first succeeds (the release and rise)")
    parser.add_argument("--image-size", type=int, default=None,
                        help="camera image side in pixels (default: the suite's, 64 for LIBERO-mini, 84 for dmc)")
    parser.add_argument("--cameras", nargs="+", default=None,
                        help="the views recorded (default: the suite's; dmc also has 'wrist', on the hand)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--takeover", type=str, default=None, metavar="CHECKPOINT",
                        help="dmc tasks: takeover demonstrations, this policy acting first, then the expert")
    parser.add_argument("--takeover-steps", type=int, nargs=2, default=(20, 150), metavar=("LOW", "HIGH"),
                        help="with --takeover: the expert takes over at a step drawn in [LOW, HIGH]")
    parser.add_argument("--takeover-near-miss", choices=("approach", "direct"), default="approach",
                        help="with --takeover: from a missed grasp the expert approaches again from above, "
                             "or goes straight to the grasp pose")
    parser.add_argument("--base", type=Path, default=None,
                        help="a dataset folder whose episodes are linked into --out and listed with this run's")
    parser.add_argument("--json", type=Path, default=None, help="with --expert-check: write the results here")
    parser.add_argument("--config", type=Path, default=None,
                        help="recipe JSON (e.g. configs/policy.json): its 'collect' section sets the defaults")
    args = parse_with_recipe(parser, argv, "collect")
    for flag in ("episodes_per_task", "workers"):
        if getattr(args, flag) < 1:
            parser.error(f"--{flag.replace('_', '-')} must be at least 1, got {getattr(args, flag)}")
    if not args.expert_check and args.out is None:
        parser.error("give --out DIR to collect demonstrations, or --expert-check")
    require_writable(parser, [args.json], [None if args.expert_check else args.out])   # before any episode runs
    configure_rendering()
    from tsmask_lite.envs import DMC_SUITE, SUITES, list_tasks
    tasks = args.tasks or [t for s in SUITES for t in list_tasks(s)]        # default: LIBERO-mini
    unknown = [t for t in tasks if t not in list_tasks()]
    if unknown:
        parser.error(f"unknown task(s) {unknown}; valid tasks: {', '.join(list_tasks())}")
    if args.expert_check:
        results = expert_check(tasks, args.episodes_per_task, args.seed)
        for name, r in results["tasks"].items():
            print(f"{name:>42}: success {r['success_rate']:.2f} over {r['episodes']} episodes, {r['mean_steps']:.0f} steps")
        if args.json:
            write_json_atomic(args.json, results)
        return
    takeover = None
    if args.takeover is not None:
        low, high = args.takeover_steps
        if not 0 <= low <= high:
            parser.error(f"--takeover-steps needs 0 <= LOW <= HIGH, got {low} {high}")
        if not Path(args.takeover).is_file():
            parser.error(f"--takeover checkpoint {args.takeover} does not exist")
        not_dmc = [t for t in tasks if t not in list_tasks(DMC_SUITE)]
        if not_dmc:
            parser.error(f"--takeover needs dmc tasks (their expert resumes from any state), got {not_dmc}")
        takeover = (args.takeover, low, high, args.takeover_near_miss)
    start = time.perf_counter()
    try:
        manifest = collect(args.out, tasks, args.episodes_per_task, args.seed, args.noise, args.image_size,
                           args.workers, args.post_success_steps, args.cameras, takeover, args.base)
    except ValueError as exc:
        parser.error(str(exc))
    ok = sum(e["success"] for e in manifest["episodes"])
    print(f"{len(manifest['episodes'])} episodes ({ok} successful) in {args.out} after {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
