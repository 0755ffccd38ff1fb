"""Scripted experts: waypoint controllers that solve every LIBERO-mini task (docs/design.md, section 5).

For each stage: move above the cube, descend until the pad touches its top, switch suction on, lift,
move above the place, descend, release, lift. Waypoints are recomputed from the current physics
state, so a cube that slips off is approached again (the demonstrations include recovery). A little
randomness (approach offsets, speed, pauses) makes demonstrations differ; ``rng`` fixes it.
"""

from __future__ import annotations

import numpy as np

from tsmask_lite.envs.dmc import run_dmc_expert
from tsmask_lite.envs.props import CUBE_HALF
from tsmask_lite.envs.tasks import MAX_STEP, PickPlaceTask

CRUISE_Z = 0.13            # travel height of the pad bottom
_REACHED = 0.004           # metres: a waypoint counts as reached


class ScriptedExpert:
    """``act(physics)`` gives the next action for ``task``; one expert per episode."""

    def __init__(self, task: PickPlaceTask, rng: np.random.Generator) -> None:
        self.task = task
        self.rng = rng
        self.stage = 0
        self.phase = "above_pick"
        self.wait = 0
        self.speed = rng.uniform(0.7, 1.0)
        self.offset = rng.uniform(-0.004, 0.004, 2)

    def _move(self, tcp: np.ndarray, goal: np.ndarray, suction: float) -> np.ndarray:
        delta = np.clip((goal - tcp) / MAX_STEP, -self.speed, self.speed)
        return np.append(delta, suction)

    def act(self, physics) -> np.ndarray:
        """The next [dx, dy, dz, suction] action in [-1, 1]."""
        task = self.task
        if self.stage >= len(task.spec.stages):
            return np.array([0.0, 0.0, 0.3, -1.0])
        stage = task.spec.stages[self.stage]
        tcp = physics.bind(task.robot.tcp).xpos.copy()
        cube = task.cube_position(physics, stage.pick)
        holding = self.phase in ("lift", "above_place", "down_place")
        if holding and tcp[2] - cube[2] > 2 * CUBE_HALF:          # the cube fell off: start the stage again
            self.phase = "above_pick"
        if self.wait:
            self.wait -= 1
            return np.array([0.0, 0.0, 0.0, 1.0 if self.phase in ("lift",) else -1.0])
        pick_xy = cube[:2] + self.offset
        if self.phase == "above_pick":
            goal = np.array([*pick_xy, CRUISE_Z])
            if np.linalg.norm(goal - tcp) < _REACHED * 3:
                self.phase = "down_pick"
            return self._move(tcp, goal, -1.0)
        if self.phase == "down_pick":
            goal = np.array([*pick_xy, cube[2] + CUBE_HALF - 0.003])
            if tcp[2] - goal[2] < 0.004:
                self.phase, self.wait = "lift", int(self.rng.integers(2, 5))
            return self._move(tcp, goal, -1.0)
        place = task.place_position(physics, stage.place)
        if self.phase == "lift":
            goal = np.array([tcp[0], tcp[1], CRUISE_Z])
            if tcp[2] > CRUISE_Z - 0.01:
                self.phase = "above_place"
            return self._move(tcp, goal, 1.0)
        if self.phase == "above_place":
            goal = np.array([*place[:2], CRUISE_Z])
            if np.linalg.norm(goal - tcp) < _REACHED * 2:
                self.phase = "down_place"
            return self._move(tcp, goal, 1.0)
        if self.phase == "down_place":
            goal = np.array([*place[:2], place[2] + CUBE_HALF + 0.006])
            if np.linalg.norm(goal - tcp) < _REACHED:
                self.phase, self.wait = "release", int(self.rng.integers(2, 5))
            return self._move(tcp, goal, 1.0)
        # release: suction off, rise, next stage
        goal = np.array([tcp[0], tcp[1], CRUISE_Z])
        if tcp[2] > CRUISE_Z - 0.03:
            self.stage += 1
            self.phase = "above_pick"
            self.offset = self.rng.uniform(-0.004, 0.004, 2)
        return self._move(tcp, goal, -1.0)


def run_expert(env, seed: int) -> tuple[bool, int]:
    """One expert episode on ``env`` with layout seed ``seed``; returns (success, steps). A ``dmc``
    task's expert is ``envs.dmc.DmcExpert``."""
    if str(getattr(env.task, "spec_name", "")).startswith("dmc/"):
        success, steps, _ = run_dmc_expert(env, seed)
        return success, steps
    env.random_state.seed(seed)
    timestep = env.reset()
    expert = ScriptedExpert(env.task, np.random.default_rng(seed))
    steps = 0
    while not timestep.last():
        timestep = env.step(expert.act(env.physics))
        steps += 1
    return env.task.success(env.physics), steps
