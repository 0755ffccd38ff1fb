"""The course's tasks in dm-control: ``list_tasks()`` and ``make(name, seed=...)``.

LIBERO-mini: four suites mirror LIBERO's (spatial, object, goal, long), three tasks each, named
``suite/task`` (``SUITES``). After them, the ``dmc`` suite: dm_control's own Jaco-arm manipulation
tasks with their own rewards (``envs/dmc.py``). What differs between the two suites (the
cameras, the action's size, the image size) is a property of the suite, ``interface(name)``,
which the data pipeline reads instead of assuming the gantry's.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass

from dm_control import composer
from dm_control.manipulation.shared.constants import CONTROL_TIMESTEP as DMC_CONTROL_TIMESTEP

from tsmask_lite.envs.dmc import DEFAULT_CAMERAS as DMC_DEFAULT_CAMERAS
from tsmask_lite.envs.dmc import DMC_CAMERAS, DMC_TASKS, DmcEnvironment, make_dmc
from tsmask_lite.envs.tasks import ACTION_DIM, CONTROL_TIMESTEP, TASKS, PickPlaceTask

SUITES = ("spatial", "object", "goal", "long")          # LIBERO-mini
DMC_SUITE = "dmc"


@dataclass(frozen=True)
class SuiteInterface:
    """What a task suite gives a policy: the camera observations (``cameras`` by default, any of
    ``available_cameras`` on request), the action's size, the default (square) image size and the
    seconds between two actions."""

    cameras: tuple[str, ...]
    action_dim: int
    image_size: int
    control_timestep: float
    extra_cameras: tuple[str, ...] = ()

    @property
    def available_cameras(self) -> tuple[str, ...]:
        """Every view the suite can render: its default ``cameras``, then the optional ones."""
        return self.cameras + self.extra_cameras

    def check_cameras(self, cameras: Sequence[str]) -> tuple[str, ...]:
        """``cameras`` as a tuple, or a ValueError naming the views this suite does not have."""
        unknown = [c for c in cameras if c not in self.available_cameras]
        if unknown or not cameras or len(set(cameras)) != len(cameras):
            raise ValueError(f"cameras must be distinct views of {self.available_cameras}, got {list(cameras)}")
        return tuple(cameras)


LIBERO_MINI = SuiteInterface(cameras=("front", "wrist"), action_dim=ACTION_DIM, image_size=64,
                             control_timestep=CONTROL_TIMESTEP)
DMC = SuiteInterface(cameras=DMC_DEFAULT_CAMERAS, action_dim=DmcEnvironment.ACTION_DIM, image_size=84,
                     control_timestep=DMC_CONTROL_TIMESTEP,
                     extra_cameras=tuple(c for c in DMC_CAMERAS if c not in DMC_DEFAULT_CAMERAS))


def interface(name: str) -> SuiteInterface:
    """The interface of task ``name``'s suite."""
    if name in DMC_TASKS:
        return DMC
    if name in TASKS:
        return LIBERO_MINI
    raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(list_tasks())}")


def succeeded(env: composer.Environment) -> bool:
    """Whether ``env``'s current episode has succeeded: LIBERO-mini's predicate on the physics
    state, or the ``dmc`` tasks' reward streak (``DmcEnvironment``)."""
    return env.succeeded if isinstance(env, DmcEnvironment) else bool(env.task.success(env.physics))


def list_tasks(suite: str | None = None) -> list[str]:
    """All task names (LIBERO-mini's, then dm_control's), or those of one suite."""
    if suite is not None and suite not in (*SUITES, DMC_SUITE):
        raise ValueError(f"unknown suite {suite!r}; expected one of {(*SUITES, DMC_SUITE)}")
    return [name for name in (*TASKS, *DMC_TASKS) if suite is None or name.split("/")[0] == suite]


def make(name: str, seed: int | None = None, image_size: int | None = None,
         pretty: bool = False, cameras: Sequence[str] | None = None) -> composer.Environment:
    """The dm_control environment of task ``name``; ``env.task.instruction`` is its instruction.
    ``image_size`` defaults to 64 for LIBERO-mini and to dm_control's 84 for the ``dmc`` tasks;
    ``cameras`` (the views rendered) to the suite's ``cameras``."""
    suite = interface(name)
    cameras = suite.cameras if cameras is None else suite.check_cameras(cameras)
    if seed is not None and not (isinstance(seed, numbers.Integral) and 0 <= seed < 2**32):
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    if image_size is None:
        image_size = suite.image_size
    if not (isinstance(image_size, numbers.Integral) and image_size >= 8):
        raise ValueError(f"image_size must be an integer of at least 8 pixels, got {image_size!r}")
    if name in DMC_TASKS:
        return make_dmc(name, None if seed is None else int(seed), int(image_size), cameras=cameras)
    task = PickPlaceTask(TASKS[name], image_size=int(image_size), pretty=pretty)
    return composer.Environment(task, time_limit=TASKS[name].time_limit,
                                random_state=None if seed is None else int(seed),
                                strip_singleton_obs_buffer_dim=True, raise_exception_on_physics_error=True)
