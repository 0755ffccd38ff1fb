"""LIBERO-mini: language-conditioned tabletop tasks in ``dm_control.composer`` (docs/design.md, section 5).

Every task is a list of pick-and-place *stages*; a stage names the cube to pick (by colour, or in
the ``spatial`` suite by where it lies: left, middle, right) and where to put it (the bin, the
plate, or on another cube). Layouts are randomised per episode; success is a predicate on the
physics state (every stage's cube where it belongs, and released); an episode ends on success or at
the time limit. Actions are 4-D in [-1, 1]: end-effector deltas (dx, dy, dz, each scaled by
``MAX_STEP`` metres per control step) and the suction command (> 0: on).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from dm_control import composer
from dm_control.composer.observation import observable
from dm_env import specs

from tsmask_lite.envs.arena import TableArena
from tsmask_lite.envs.camera import CachedCamera
from tsmask_lite.envs.props import BIN_HALF, BIN_WALL, CUBE_HALF, PLATE_HALF_HEIGHT, PLATE_RADIUS, Bin, Cube, Plate
from tsmask_lite.envs.robot import HOME, WORKSPACE_HIGH, WORKSPACE_LOW, GantryGripper

CONTROL_TIMESTEP = 0.05
PHYSICS_TIMESTEP = 0.005
MAX_STEP = 0.02                      # metres per control step at |action| = 1
ACTION_DIM = 4
PROPRIO_DIM = 4                      # end-effector x, y, z and the suction command
SPATIAL_SLOTS = ("left", "middle", "right")


@dataclass(frozen=True)
class Stage:
    """Pick the cube ``pick`` (a colour or a spatial slot) and put it at ``place`` (bin, plate or a colour)."""

    pick: str
    place: str


@dataclass(frozen=True)
class TaskSpec:
    """One task: its name, instruction, the cubes on the table, its stages and its time limit (s)."""

    name: str
    instruction: str
    cubes: tuple[str, ...]
    stages: tuple[Stage, ...]
    time_limit: float = 16.0

    @property
    def spatial(self) -> bool:
        """True when cubes are named by where they lie, not by colour."""
        return self.stages[0].pick in SPATIAL_SLOTS


def _spec(name, instruction, cubes, stages, time_limit=16.0):
    return TaskSpec(name, instruction, tuple(cubes), tuple(Stage(*s) for s in stages), time_limit)


TASKS = {spec.name: spec for spec in [
    _spec("spatial/left_cube_in_bin", "put the cube on the left in the bin", ["yellow"] * 3, [("left", "bin")]),
    _spec("spatial/middle_cube_in_bin", "put the cube in the middle in the bin", ["yellow"] * 3, [("middle", "bin")]),
    _spec("spatial/right_cube_on_plate", "put the cube on the right on the plate", ["yellow"] * 3, [("right", "plate")]),
    _spec("object/red_cube_in_bin", "put the red cube in the bin", ["red", "green", "blue"], [("red", "bin")]),
    _spec("object/green_cube_in_bin", "put the green cube in the bin", ["red", "green", "blue"], [("green", "bin")]),
    _spec("object/blue_cube_in_bin", "put the blue cube in the bin", ["red", "green", "blue"], [("blue", "bin")]),
    _spec("goal/red_cube_on_plate", "put the red cube on the plate", ["red", "green", "blue"], [("red", "plate")]),
    _spec("goal/blue_on_red", "stack the blue cube on the red cube", ["red", "green", "blue"], [("blue", "red")]),
    _spec("goal/green_on_blue", "stack the green cube on the blue cube", ["red", "green", "blue"], [("green", "blue")]),
    _spec("long/red_in_bin_then_blue_on_plate", "put the red cube in the bin, then the blue cube on the plate",
          ["red", "green", "blue"], [("red", "bin"), ("blue", "plate")], 30.0),
    _spec("long/green_on_plate_then_red_on_green", "put the green cube on the plate, then stack the red cube on it",
          ["red", "green", "blue"], [("green", "plate"), ("red", "green")], 30.0),
    _spec("long/blue_in_bin_then_green_on_red", "put the blue cube in the bin, then stack the green cube on the red cube",
          ["red", "green", "blue"], [("blue", "bin"), ("green", "red")], 30.0),
]}


class PickPlaceTask(composer.Task):
    """A LIBERO-mini task: randomised layout, instruction, 4-D end-effector control, success predicate."""

    def __init__(self, spec: TaskSpec, image_size: int = 64, pretty: bool = False) -> None:
        self.spec = spec
        self.instruction = spec.instruction
        self.terminate_on_success = True
        self._arena = TableArena(pretty=pretty)
        self.robot = GantryGripper()
        self._arena.attach(self.robot)
        self.bin, self.plate = Bin(), Plate()
        self._arena.attach(self.bin)
        self._arena.attach(self.plate)
        self.cubes = [Cube(colour, name=f"cube{i}_{colour}") for i, colour in enumerate(spec.cubes)]
        for cube in self.cubes:
            self._arena.add_free_entity(cube)
        self.set_timesteps(control_timestep=CONTROL_TIMESTEP, physics_timestep=PHYSICS_TIMESTEP)
        self._target = np.array(HOME)
        self.named: dict[str, Cube] = {}
        front = self._arena.mjcf_model.find("camera", "front")
        self._task_observables = {
            "front": CachedCamera(front, height=image_size, width=image_size),
            "wrist": CachedCamera(self.robot.wrist_camera, height=image_size, width=image_size),
            "proprio": observable.Generic(self.proprio),
        }
        for obs in self._task_observables.values():
            obs.enabled = True

    @property
    def root_entity(self) -> TableArena:
        """The arena, root of the scene."""
        return self._arena

    @property
    def task_observables(self) -> dict:
        """``front`` and ``wrist`` images (uint8, H x W x 3) and ``proprio`` (4,)."""
        return self._task_observables

    def action_spec(self, physics) -> specs.BoundedArray:
        """[dx, dy, dz, suction] in [-1, 1]."""
        return specs.BoundedArray((ACTION_DIM,), np.float64, -np.ones(ACTION_DIM), np.ones(ACTION_DIM), name="action")

    def proprio(self, physics) -> np.ndarray:
        """End-effector position (m) and the suction command (0 or 1)."""
        return np.append(physics.bind(self.robot.tcp).xpos, physics.bind(self.robot.actuators[3]).ctrl).astype(np.float32)

    def _layout(self, random_state: np.random.RandomState) -> dict[str, np.ndarray]:
        """Random, non-overlapping table positions for the bin, the plate and the cubes."""
        for _ in range(1000):
            spots = {"bin": np.array([random_state.uniform(-0.2, 0.2), random_state.uniform(0.1, 0.2)]),
                     "plate": np.array([random_state.uniform(-0.2, 0.2), random_state.uniform(0.1, 0.2)])}
            if np.linalg.norm(spots["bin"] - spots["plate"]) < 0.16:
                continue
            if self.spec.spatial:
                xs = np.array([-0.14, 0.0, 0.14]) + random_state.uniform(-0.025, 0.025, 3)
                cubes = [np.array([x, random_state.uniform(-0.14, -0.06)]) for x in xs]
            else:
                cubes = [np.array([random_state.uniform(-0.2, 0.2), random_state.uniform(-0.18, 0.0)])
                         for _ in self.cubes]
            points = [*cubes]
            if all(np.linalg.norm(a - b) > 0.07 for i, a in enumerate(points) for b in points[i + 1:]):
                return {**spots, **{f"cube{i}": p for i, p in enumerate(cubes)}}
        raise RuntimeError("could not place the objects without overlap")

    def initialize_episode(self, physics, random_state: np.random.RandomState) -> None:
        """Place everything at random, the robot at home with suction off, and name the cubes."""
        spots = self._layout(random_state)
        self.bin.set_pose(physics, position=(*spots["bin"], 0.0))
        self.plate.set_pose(physics, position=(*spots["plate"], 0.0))
        for i, cube in enumerate(self.cubes):
            yaw = random_state.uniform(-0.3, 0.3)
            cube.set_pose(physics, position=(*spots[f"cube{i}"], CUBE_HALF + 0.001),
                          quaternion=(np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)))
        physics.bind(self.robot.joints).qpos = HOME
        physics.bind(self.robot.joints).qvel = 0
        self._target = np.array(HOME)
        physics.bind(self.robot.actuators).ctrl = (*HOME, 0.0)
        if self.spec.spatial:
            order = np.argsort([spots[f"cube{i}"][0] for i in range(len(self.cubes))])
            self.named = {slot: self.cubes[j] for slot, j in zip(SPATIAL_SLOTS, order)}
        else:
            self.named = {cube.colour: cube for cube in self.cubes}

    def before_step(self, physics, action: np.ndarray, random_state) -> None:
        """Move the end-effector target by the clipped deltas; switch suction on when action[3] > 0."""
        raw = np.asarray(action)
        if raw.dtype.kind not in "biuf":          # complex or object values would be cast silently
            raise ValueError(f"action must hold real numbers, got dtype {raw.dtype}: {raw}")
        action = raw.astype(np.float64)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action contains NaN or inf: {action}")
        action = np.clip(action, -1, 1)
        self._target = np.clip(self._target + MAX_STEP * action[:3], WORKSPACE_LOW, WORKSPACE_HIGH)
        physics.bind(self.robot.actuators).ctrl = (*self._target, 1.0 if action[3] > 0 else 0.0)

    def cube_position(self, physics, key: str) -> np.ndarray:
        """World position of the cube named ``key`` (colour or spatial slot) this episode."""
        return physics.bind(self.named[key].geom).xpos.copy()

    def place_position(self, physics, place: str) -> np.ndarray:
        """Where a cube's centre should end for ``place``: the bin floor, the plate top, or on a cube."""
        if place == "bin":
            return np.append(physics.bind(self.bin.mjcf_model.find("geom", "floor")).xpos[:2], 0.006 + CUBE_HALF)
        if place == "plate":
            return np.append(physics.bind(self.plate.mjcf_model.find("geom", "disc")).xpos[:2],
                             2 * PLATE_HALF_HEIGHT + CUBE_HALF)
        return self.cube_position(physics, place) + (0, 0, 2 * CUBE_HALF)

    def stage_done(self, physics, stage: Stage) -> bool:
        """The stage's cube lies where it belongs (within tolerance) and suction is off."""
        if physics.bind(self.robot.actuators[3]).ctrl > 0:
            return False
        cube, goal = self.cube_position(physics, stage.pick), self.place_position(physics, stage.place)
        dx, dy = np.abs(cube[:2] - goal[:2])
        if stage.place == "bin":
            inner = BIN_HALF - BIN_WALL - CUBE_HALF * 0.5
            return dx < inner and dy < inner and cube[2] < 0.006 + 3 * CUBE_HALF
        if stage.place == "plate":
            return np.hypot(dx, dy) < PLATE_RADIUS and abs(cube[2] - goal[2]) < 0.01
        return dx < CUBE_HALF and dy < CUBE_HALF and abs(cube[2] - goal[2]) < 0.01

    def success(self, physics) -> bool:
        """Every stage done at once (so a later stage may not undo an earlier one)."""
        return all(self.stage_done(physics, stage) for stage in self.spec.stages)

    def get_reward(self, physics) -> float:
        """1 on success, else 0."""
        return float(self.success(physics))

    def should_terminate_episode(self, physics) -> bool:
        """End the episode on success (the time limit is the environment's), unless
        ``terminate_on_success`` was switched off (demonstration recording keeps a short tail)."""
        return self.terminate_on_success and self.success(physics)

    def get_discount(self, physics) -> float:
        """0 after success, else 1."""
        return 0.0 if self.success(physics) else 1.0
