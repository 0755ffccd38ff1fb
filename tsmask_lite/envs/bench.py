"""``python -m tsmask_lite.envs.bench --task NAME --json PATH``: environment steps per second with every camera.

Runs ``--repeats`` blocks of ``--steps`` random-action steps of one task (the suite's cameras, or those
``--cameras`` names, at its image size rendered every step, as a policy or the collector sees them:
LIBERO-mini's two 64 x 64 views, the ``dmc`` tasks' 84 x 84 ``front`` and ``left``) and reports the
median rate; MuJoCo steps and
renders on one core. Also the rate of physics alone and of rendering alone, to show where the time
goes: one front frame from a kept ``Camera`` (what the observations do, see ``envs/camera.py``) and
through ``physics.render`` (a new ``Camera`` per frame, dm_control's default).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from tsmask_lite.utils.atomic import write_json_atomic
from tsmask_lite.utils.runtime import configure_rendering


def _rate(fn, steps: int, repeats: int) -> float:
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            fn()
        rates.append(steps / (time.perf_counter() - start))
    return statistics.median(rates)


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.envs.bench", description=__doc__)
    parser.add_argument("--task", default="object/red_cube_in_bin")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--image-size", type=int, default=None, help="default: the suite's")
    parser.add_argument("--cameras", nargs="+", default=None, help="the views rendered (default: the suite's)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    configure_rendering()
    from dm_control.mujoco.engine import Camera

    from tsmask_lite.envs import interface, list_tasks, make

    if args.task not in list_tasks():
        parser.error(f"unknown task {args.task!r}; valid tasks: {', '.join(list_tasks())}")
    args.image_size = args.image_size or interface(args.task).image_size
    try:
        cameras = interface(args.task).check_cameras(args.cameras or interface(args.task).cameras)
    except ValueError as exc:
        parser.error(str(exc))
    env = make(args.task, seed=0, image_size=args.image_size, cameras=cameras)
    env.reset()
    rng = np.random.default_rng(0)
    spec = env.action_spec()

    def env_step():
        if env.step(rng.uniform(spec.minimum, spec.maximum)).last():
            env.reset()

    env_rate = _rate(env_step, args.steps, args.repeats)
    physics = env.physics                       # after the resets above: reset recompiles the physics
    substeps = round(env.control_timestep() / physics.timestep())
    front = "front_close" if args.task in list_tasks("dmc") else "front"      # the model's name of the front view
    result = {
        "task": args.task, "cameras": list(cameras), "image_size": args.image_size, "steps": args.steps, "repeats": args.repeats,
        "env_steps_per_s": env_rate,
        "physics_only_control_steps_per_s": _rate(lambda: [physics.step() for _ in range(substeps)], args.steps, args.repeats),
        "renders_per_s_one_camera": _rate(Camera(physics, args.image_size, args.image_size, front).render,
                                          args.steps, args.repeats),
        "renders_per_s_physics_render": _rate(
            lambda: physics.render(args.image_size, args.image_size, camera_id=front), args.steps, args.repeats),
    }
    print(json.dumps(result, indent=1))
    if args.json:
        write_json_atomic(args.json, result)


if __name__ == "__main__":
    main()
