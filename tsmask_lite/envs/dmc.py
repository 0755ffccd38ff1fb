"""dm_control's own manipulation tasks (Kinova Jaco arm, three-finger hand) behind the course's interface.

``dmc/reach_site``, ``dmc/lift_brick`` and ``dmc/place_brick`` are dm_control's ``*_vision`` tasks,
built by dm_control's own constructors: its arena, arm, props, ``front_close`` camera and reward,
which is passed through unchanged, plus dm_control's own ``left_close`` camera (``shared/cameras.py``)
as a second view. What the course adds: an ``instruction`` per task, a
``proprio`` observation, and a success test made from the reward, since dm_control defines none:
**the reward at least 0.9 for 10 consecutive control steps** (``SUCCESS_REWARD``,
``SUCCESS_STEPS``); ``DmcEnvironment`` ends the episode there, as LIBERO-mini's end on success, and
sums the episode's return beside it, as dm_control users report. The action is dm_control's: 6 arm joint velocities (rad/s) and 3 finger
velocities, 9-D, every 0.04 s; an episode lasts 10 s (250 steps).

Observations: ``front`` is dm_control's ``front_close`` camera and ``left`` its ``left_close`` (84 x 84
by default). The side view is there for depth: from the front alone, a target floating anywhere in
``reach_site``'s 40 cm deep box, with no shadow under it, looks the same near and far. A third view,
``wrist`` (``WRIST_CAMERA``), is the course's: a camera fixed to the hand beside its fingers, looking
past them at the pinch point, so that it turns with the hand and shows the brick's position and turn
relative to the fingers, which a grasp needs and the fixed views show a few pixels of. Which views are
rendered is the caller's choice (``cameras``); by default ``front`` and ``left``. ``proprio``
(18-D) holds the arm joints' sine and cosine (12), the finger positions (3) and the pinch site's position (3). No
velocities: the joint velocities nearly equal the previous command, so a policy given them learns to
repeat its last action (the "copycat" shortcut of behaviour cloning, Wen et al., 2020) instead of
reading the scene. The arena's light casts no shadow, the floor reflects nothing
and images are not multisampled: frames render faster on a CPU (``envs.bench``), and nothing the
reward reads changes.

``DmcExpert`` solves the tasks from privileged state: inverse kinematics for the pinch site
(``dm_control.utils.inverse_kinematics``), joint-velocity tracking of the solution, then the
grasp, lift and place phases.
"""

from __future__ import annotations

from dataclasses import dataclass

import dm_env
import mujoco
import numpy as np
from dm_control import composer
from dm_control import manipulation as _manipulation  # noqa: F401  (fills dm_control's task registry)
from dm_control.composer.observation import observable
from dm_control.manipulation.shared import registry, workspaces
from dm_control.manipulation.shared.cameras import LEFT_CLOSE
from dm_control.utils import inverse_kinematics, transformations

SUCCESS_REWARD = 0.9
SUCCESS_STEPS = 10
TIME_LIMIT_S = 10.0


@dataclass(frozen=True)
class DmcTaskSpec:
    """One dm_control task: its registry name, the course's instruction, and the expert's plan."""

    registry_name: str
    instruction: str
    plan: str                 # "reach", "lift" or "place"
    time_limit: float = TIME_LIMIT_S


DMC_TASKS = {
    "dmc/reach_site": DmcTaskSpec("reach_site_vision", "move the hand to the red target", "reach"),
    "dmc/lift_brick": DmcTaskSpec("lift_brick_vision", "lift the brick", "lift"),
    "dmc/place_brick": DmcTaskSpec("place_brick_vision", "put the brick on the one on the pedestal", "place"),
}


class SuccessTracker:
    """Counts consecutive steps with reward >= ``SUCCESS_REWARD``; success once ``SUCCESS_STEPS`` in a row."""

    def __init__(self) -> None:
        self.streak = 0
        self.succeeded = False

    def update(self, reward: float | None) -> bool:
        """Fold in one step's reward; returns whether the episode has succeeded by now."""
        self.streak = self.streak + 1 if reward is not None and reward >= SUCCESS_REWARD else 0
        self.succeeded |= self.streak >= SUCCESS_STEPS
        return self.succeeded


class DmcEnvironment(composer.Environment):
    """dm_control's environment with the course's success test: ``succeeded`` once the reward has
    stayed at least ``SUCCESS_REWARD`` for ``SUCCESS_STEPS`` steps, when the episode ends unless
    ``terminate_on_success`` is off (demonstration recording keeps a short tail);
    ``episode_return`` is the sum of the episode's rewards so far."""

    ACTION_DIM = 9

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.terminate_on_success = True
        self._tracker, self.episode_return = SuccessTracker(), 0.0

    @property
    def succeeded(self) -> bool:
        """Whether the current episode has met the success test."""
        return self._tracker.succeeded

    def reset(self) -> dm_env.TimeStep:
        """Start an episode: the success count and the return start from zero."""
        self._tracker, self.episode_return = SuccessTracker(), 0.0
        return super().reset()

    def step(self, action) -> dm_env.TimeStep:
        """dm_control's step with a checked 9-D action; the last step once the success test is met."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.ACTION_DIM,):
            raise ValueError(f"action must have shape ({self.ACTION_DIM},), got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action contains NaN or inf: {action}")
        timestep = super().step(action)
        if timestep.first():                      # the step after a finished episode reset it
            return timestep
        self.episode_return += timestep.reward or 0.0
        if self._tracker.update(timestep.reward) and self.terminate_on_success and not timestep.last():
            self._reset_next_step = True
            timestep = timestep._replace(step_type=dm_env.StepType.LAST)
        return timestep


def _proprio(task) -> observable.Generic:
    arm, hand = task.arm, task.hand

    def read(physics) -> np.ndarray:
        angles = physics.bind(arm.joints).qpos
        return np.concatenate([np.sin(angles), np.cos(angles), physics.bind(hand.joints).qpos,
                               physics.bind(hand.tool_center_point).xpos]).astype(np.float32)
    return observable.Generic(read)


DMC_CAMERAS = ("front", "left", "wrist")
DEFAULT_CAMERAS = ("front", "left")
# In the hand's frame, whose -z axis points from the palm to the pinch site (at z = -0.193 m): 7 cm to
# the side of the palm, looking down -z tilted 18 degrees toward the fingers (a camera looks along its -z).
WRIST_CAMERA = {"pos": (0.07, 0.0, -0.05), "xyaxes": (0.95, 0.0, -0.31, 0.0, 1.0, 0.0), "fovy": 75.0}


def make_dmc(name: str, seed: int | None = None, image_size: int = 84, render: bool = True,
             cameras: tuple[str, ...] = DEFAULT_CAMERAS, time_limit: float | None = None) -> DmcEnvironment:
    """The dm_control environment of ``dmc/...`` task ``name``: dm_control's task and reward,
    observations ``proprio`` and each view in ``cameras`` (of ``DMC_CAMERAS``, checked by ``envs.make``;
    ``render=False``: ``proprio`` only, for expert checks); ``env.task.instruction`` is its instruction.
    ``time_limit`` (s) defaults to the task's."""
    spec = DMC_TASKS[name]
    task = registry.get_constructor(spec.registry_name)()
    scene = task.root_entity.mjcf_model
    for light in scene.find_all("light"):               # rendering only: nothing the reward reads
        light.castshadow = False
    for material in scene.find_all("material"):
        material.reflectance = 0
    scene.visual.quality.offsamples = 0                 # no multisampling
    observables = task.observables
    for obs in observables.values():
        obs.enabled = False
    views = {"front": task.task_observables.pop("front_close"),
             "left": observable.MJCFCamera(scene.worldbody.add("camera", **LEFT_CLOSE._asdict())),
             "wrist": observable.MJCFCamera(task.hand.mjcf_model.find("body", "hand").add(
                 "camera", name="wrist", **WRIST_CAMERA))}
    for view in cameras if render else ():
        views[view].configure(height=int(image_size), width=int(image_size), enabled=True)
        task.task_observables[view] = views[view]
    proprio = _proprio(task)
    proprio.enabled = True
    task.task_observables["proprio"] = proprio
    task.instruction = spec.instruction
    task.spec_name = name
    return DmcEnvironment(task, time_limit=spec.time_limit if time_limit is None else time_limit,
                          random_state=seed, strip_singleton_obs_buffer_dim=True,
                          raise_exception_on_physics_error=True)


class DmcExpert:
    """``act(physics)`` gives the next 9-D action; phases follow the task's plan.

    Every step solves inverse kinematics for a pinch-site goal (hand pointing down, turned to the
    brick's yaw) at most 5 cm from where the hand is, and commands the arm joints' velocities
    towards the solution (scaled as a whole into the actuators' range). Fingers close at +5 and open at
    -5 to let go; while the hand approaches and goes down they are held half closed (``PRESHAPE``),
    since the open hand's fingertips reach about 9 cm out and land on the pedestal beside the brick;
    on the way to the brick the place plan keeps the hand ``TRAVEL_CLEARANCE`` above the pedestal's
    target (a path straight to the brick can pass over the pedestal low enough for a finger to hit it).
    A brick that drops out of the hand is grasped again. An arm that stops short of its goal (it
    rests against the pedestal or the brick) takes the other of the two turns that grasp the brick.
    """

    GRASP_Z = 0.012          # pinch site above the brick's base when grasping (mid-height of a Duplo)
    REST_Z = 0.02            # the held brick's base above the target site when it is let go
    GAIN, MAX_STEP = 8.0, 0.05
    CARRY_STEP = 0.015       # the held brick moves in smaller steps (a fast swing shakes it loose)
    AIM_TOLERANCE = 0.1      # rad: the hand turned to the brick before it goes down
    STUCK_STEPS, STUCK_M = 15, 0.002   # the pinch site moved less than this over that many steps: stuck
    PRESHAPE = 0.8           # finger joint position (rad) before the grasp: 0.16 is open, about 1.2 holds a brick
    MIN_CLEARANCE = 0.09     # place: the grasp pose's hand at least this far (m) from the pedestal's axis
    TRAVEL_CLEARANCE = 0.08  # place: the hand travels to the brick at least this high above the pedestal's target
    FINGER_GAIN = 20.0       # finger velocity per radian from PRESHAPE

    def __init__(self, env: DmcEnvironment) -> None:
        self.task = env.task
        self.plan = DMC_TASKS[env.task.spec_name].plan
        self.phase, self.since, self.steps = "above", 0, 0
        self.joints = [j.full_identifier for j in self.task.arm.joints]
        self.site = self.task.hand.tool_center_point.full_identifier
        spec = env.action_spec()
        self.low, self.high = spec.minimum, spec.maximum
        model = env.physics.model                                  # the arm joints' qpos addresses, once
        self.qpos_index = model.jnt_qposadr[[model.name2id(j, "joint") for j in self.joints]]
        self.quat = np.array(workspaces.DOWN_QUATERNION)
        self.anchor = np.zeros(3)
        self.aim_pending = True               # turn the hand to the brick when an approach starts
        self.other_turn = self.quat
        self.recent: list[np.ndarray] = []    # the pinch site's last STUCK_STEPS positions

    # dm_control's tasks keep their props and targets in private attributes; the expert reads them
    # (privileged state), the policy never does
    def _prop(self, physics) -> tuple[np.ndarray, np.ndarray]:
        position, quaternion = self.task._prop.get_pose(physics)
        return np.asarray(position, dtype=np.float64), np.asarray(quaternion, dtype=np.float64)

    def _target(self, physics) -> np.ndarray:
        if self.plan == "reach":
            return physics.bind(self.task._target).xpos.copy()
        return physics.bind(self.task._pedestal.target_site).xpos.copy()

    def _aim(self, physics) -> None:
        """Turn the hand to the brick's yaw, pointing down. Of the two turns that grasp the brick
        (yaw and yaw + 180 degrees: the fingers swap sides) take the one nearer the hand's own
        orientation: the brick looks the same both ways, so a policy can only learn a choice it
        can see. The place plan takes the other when the nearer one brings the hand within
        ``MIN_CLEARANCE`` of the pedestal and the other keeps it farther (the fingers otherwise land
        on the pedestal beside the brick)."""
        yaw = transformations.quat_to_euler(self._prop(physics)[1])[2]
        turns = sorted((transformations.quat_mul(transformations.euler_to_quat([0, 0, yaw + turn]),
                                                 np.array(workspaces.DOWN_QUATERNION)) for turn in (0.0, np.pi)),
                       key=lambda quat: self._turn_error(physics, quat))
        if self.plan == "place":
            near, far = (self._clearance(physics, quat) for quat in turns)
            if near < self.MIN_CLEARANCE and far > near:
                turns.reverse()
        self.quat, self.other_turn = turns

    def _clearance(self, physics, quat: np.ndarray) -> float:
        """Horizontal distance (m) from the pedestal's axis to the nearest body of the hand, with the
        hand at the grasp pose turned to ``quat`` (inverse kinematics on a copy of the state)."""
        goal = self._prop(physics)[0] + [0, 0, self.GRASP_Z]
        solution = inverse_kinematics.qpos_from_site_pose(physics, self.site, target_pos=goal, target_quat=quat,
                                                          joint_names=self.joints, max_steps=100)
        probe = physics.copy(share_model=True)
        probe.data.qpos[:] = solution.qpos
        mujoco.mj_kinematics(probe.model.ptr, probe.data.ptr)
        hand = probe.bind(self.task.hand.mjcf_model.find_all("body")).xpos
        axis = physics.bind(self.task._pedestal.target_site).xpos
        return float(np.min(np.linalg.norm(hand[:, :2] - axis[:2], axis=1)))

    def _turn_error(self, physics, goal: np.ndarray | None = None) -> float:
        """Angle (rad) between the hand's orientation and ``goal`` (by default the commanded one)."""
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, physics.bind(self.task.hand.tool_center_point).xmat)
        return 2 * float(np.arccos(min(1.0, abs(np.dot(quat, self.quat if goal is None else goal)))))

    def _arm(self, physics, goal: np.ndarray, quat: np.ndarray | None, max_step: float | None = None) -> np.ndarray:
        tcp = physics.bind(self.task.hand.tool_center_point).xpos
        delta, max_step = goal - tcp, max_step or self.MAX_STEP
        if np.linalg.norm(delta) > max_step:
            goal = tcp + delta * max_step / np.linalg.norm(delta)
        solution = inverse_kinematics.qpos_from_site_pose(physics, self.site, target_pos=goal, target_quat=quat,
                                                          joint_names=self.joints, max_steps=50)
        qpos = physics.bind(self.task.arm.joints).qpos
        velocity = self.GAIN * (solution.qpos[self.qpos_index] - qpos)
        # scaled as a whole into the actuators' range, not clipped per joint: clipping one joint
        # would turn the motion off its direction (near a singularity the arm then drifts away)
        return velocity / max(1.0, float(np.max(velocity / np.where(velocity > 0, self.high[:6], self.low[:6]))))

    HELD_M, HELD_CLOSURE = 0.03, 1.0   # a brick within this of the pinch site, fingers closed past this (rad): held
    NEAR_SIDE, NEAR_ABOVE = 0.06, 0.05  # a pinch site this close sideways and at most this high above the brick: near

    def resume(self, physics, near_miss: str = "approach") -> None:
        """Pick the phase from the state, for an expert that takes over an episode another controller
        started: a brick in the closed hand is lifted (lift plan) or carried (place plan). A hand near
        the brick without it (a missed grasp) starts the approach again from 10 cm above the brick
        (``near_miss="approach"``) or, with ``near_miss="direct"``, turns and goes straight to the grasp
        pose from where it is (the phase ``down``); anything else starts from the approach."""
        if near_miss not in ("approach", "direct"):
            raise ValueError(f"near_miss must be 'approach' or 'direct', got {near_miss!r}")
        if self.plan == "reach":
            return
        tcp = physics.bind(self.task.hand.tool_center_point).xpos
        brick = self._prop(physics)[0]
        closure = float(np.mean(physics.bind(self.task.hand.joints).qpos))
        if np.linalg.norm(brick - tcp) < self.HELD_M and closure > self.HELD_CLOSURE:
            self._go("lift" if self.plan == "lift" else "carry")
            self.anchor = tcp.copy()
        elif (near_miss == "direct" and np.linalg.norm((tcp - brick)[:2]) < self.NEAR_SIDE
              and tcp[2] - brick[2] < self.NEAR_ABOVE):
            self._aim(physics)
            self.aim_pending = False
            self._go("down")

    def _go(self, phase: str) -> None:
        self.phase, self.since = phase, self.steps
        self.aim_pending |= phase == "above"
        self.recent.clear()

    def _unstick(self, tcp: np.ndarray, goal: np.ndarray) -> None:
        """Take the other turn if the pinch site, still more than 1 cm from ``goal``, has stopped."""
        self.recent = [*self.recent[-(self.STUCK_STEPS - 1):], tcp]
        if (len(self.recent) == self.STUCK_STEPS and np.linalg.norm(goal - tcp) > 0.01
                and np.linalg.norm(self.recent[0] - tcp) < self.STUCK_M):
            self.quat, self.other_turn = self.other_turn, self.quat
            self.recent.clear()

    def act(self, physics) -> np.ndarray:
        """The next action: 6 joint velocities, 3 finger velocities."""
        self.steps += 1
        tcp = physics.bind(self.task.hand.tool_center_point).xpos.copy()
        if self.plan == "reach":
            return np.concatenate([self._arm(physics, self._target(physics), None), np.full(3, -5.0)])
        brick = self._prop(physics)[0]
        held = self.phase in ("lift", "carry", "lower")
        if held and tcp[2] - brick[2] > 0.05:                      # dropped: grasp again
            self._go("above")
        preshape = np.clip(self.FINGER_GAIN * (self.PRESHAPE - physics.bind(self.task.hand.joints).qpos), -5.0, 5.0)
        fingers, max_step = preshape, None
        if self.phase == "above":
            if self.aim_pending:
                self._aim(physics)
                self.aim_pending = False
            goal = brick + [0, 0, 0.10]
            if np.linalg.norm(tcp - goal) < 0.01 and (self._turn_error(physics) < self.AIM_TOLERANCE
                                                      or self.steps - self.since > 60):
                self._go("down")
        if self.phase == "down":
            goal = brick + [0, 0, self.GRASP_Z]
            if np.linalg.norm(tcp - goal) < 0.008 or self.steps - self.since > 40:
                self._go("close")
        if self.phase == "close":
            goal, fingers = tcp, 5.0
            if self.steps - self.since > 25:
                self._go("lift" if self.plan == "lift" else "carry")
                self.anchor = tcp.copy()
        if self.phase == "lift":
            goal, fingers = self.anchor + [0, 0, 0.4], 5.0
        if self.phase in ("carry", "lower"):
            obj = physics.bind(self.task._prop_frame).xpos
            target = self._target(physics)
            rise = 0.08 if self.phase == "carry" else self.REST_Z
            goal, fingers, max_step = tcp + (target - obj) + [0, 0, rise], 5.0, self.CARRY_STEP
            if self.phase == "carry" and obj[2] < target[2] + 0.06:        # up first, then across
                goal = tcp + [0, 0, self.CARRY_STEP]
            if self.phase == "carry" and np.linalg.norm(obj - target - [0, 0, rise]) < 0.01:
                self._go("lower")
            elif self.phase == "lower" and ((np.linalg.norm((obj - target)[:2]) < 0.004
                                             and abs(obj[2] - target[2] - rise) < 0.006)
                                            or self.steps - self.since > 40):
                self._go("open")
        if self.phase == "open":
            goal, fingers = tcp, -5.0
            if self.steps - self.since > 15:
                self._go("away")
        if self.phase == "away":
            goal, fingers = self._target(physics) + [0, 0, 0.25], -5.0
        if self.phase in ("above", "down"):
            self._unstick(tcp, goal)
        if self.phase == "above" and self.plan == "place" and np.linalg.norm((goal - tcp)[:2]) > 0.03:
            goal = np.append(goal[:2], max(goal[2], self._target(physics)[2] + self.TRAVEL_CLEARANCE))
        return np.concatenate([self._arm(physics, goal, self.quat, max_step), np.broadcast_to(fingers, 3)])


def pinch_path(env: DmcEnvironment, chunk: np.ndarray) -> np.ndarray:
    """The pinch site's positions (T + 1, 3) that a chunk of actions (T, 9) would visit from the state
    now, if the arm joints followed the commanded velocities exactly for one control step each
    (forward kinematics on a copy of the state; the fingers and contacts are ignored)."""
    physics, dt = env.physics, env.control_timestep()
    probe = physics.copy(share_model=True)
    joints = probe.bind(env.task.arm.joints)
    site = probe.bind(env.task.hand.tool_center_point)
    path = [site.xpos.copy()]
    for action in np.asarray(chunk, dtype=np.float64):
        joints.qpos = joints.qpos + dt * action[:len(env.task.arm.joints)]
        mujoco.mj_kinematics(probe.model.ptr, probe.data.ptr)
        path.append(site.xpos.copy())
    return np.stack(path)


def run_dmc_expert(env: DmcEnvironment, seed: int) -> tuple[bool, int, float]:
    """One expert episode at layout seed ``seed``: (success, steps, episode return). The episode
    ends at success, as evaluation's do, or at the time limit."""
    env.random_state.seed(seed)
    timestep = env.reset()
    expert, steps = DmcExpert(env), 0
    while not timestep.last():
        timestep = env.step(expert.act(env.physics))
        steps += 1
    return env.succeeded, steps, env.episode_return
