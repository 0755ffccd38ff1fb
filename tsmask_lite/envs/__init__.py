"""LIBERO-mini task suites in dm-control: ``list_tasks()`` and ``make(name, seed=...)``.

Four suites mirror LIBERO's (spatial, object, goal, long), three tasks each, named ``suite/task``.
"""

from __future__ import annotations

import numbers

from dm_control import composer

from tsmask_lite.envs.tasks import TASKS, PickPlaceTask

SUITES = ("spatial", "object", "goal", "long")


def list_tasks(suite: str | None = None) -> list[str]:
    """All task names, or those of one suite."""
    if suite is not None and suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; expected one of {SUITES}")
    return [name for name in TASKS if suite is None or name.split("/")[0] == suite]


def make(name: str, seed: int | None = None, image_size: int = 64, pretty: bool = False) -> composer.Environment:
    """The dm_control environment of task ``name``; ``env.task.instruction`` is its instruction."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    if seed is not None and not (isinstance(seed, numbers.Integral) and 0 <= seed < 2**32):
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    if not (isinstance(image_size, numbers.Integral) and image_size >= 8):
        raise ValueError(f"image_size must be an integer of at least 8 pixels, got {image_size!r}")
    task = PickPlaceTask(TASKS[name], image_size=int(image_size), pretty=pretty)
    return composer.Environment(task, time_limit=TASKS[name].time_limit,
                                random_state=None if seed is None else int(seed),
                                strip_singleton_obs_buffer_dim=True, raise_exception_on_physics_error=True)
