"""Synthetic continuous actions for the notebooks that come before the robot (notebooks 01-02).

``smooth_trajectory`` draws a made-up smooth multi-dimensional signal; ``pick_place_actions``
imitates what a scripted pick-and-place expert emits: end-effector deltas (metres per step) from a
proportional controller through waypoints, with noise, plus a binary gripper command. They are the
continuous actions the paper's tokenizer (Sec. "Uniform Quantized Action Tokenization") discretizes.
"""

from __future__ import annotations

import numpy as np

GRIPPER_OPEN, GRIPPER_CLOSED = 1.0, -1.0


def smooth_trajectory(T: int, D: int, seed: int = 0, amplitude: float = 0.8) -> np.ndarray:
    """A (T, D) float64 signal in [-amplitude, amplitude]: per dimension a sum of three random sines."""
    if T < 1 or D < 1:
        raise ValueError(f"T and D must be positive, got T={T}, D={D}")
    if not 0 < amplitude <= 1:
        raise ValueError(f"amplitude must lie in (0, 1], got {amplitude}")
    rng = np.random.default_rng(seed)
    u = np.linspace(0, 1, T)[:, None]
    freq = rng.uniform(0.3, 2.0, size=(3, D))
    phase = rng.uniform(0, 2 * np.pi, size=(3, D))
    weight = rng.dirichlet(np.ones(3), size=D).T
    signal = (weight[:, None, :] * np.sin(2 * np.pi * freq[:, None, :] * u[None] + phase[:, None, :])).sum(0)
    return amplitude * signal / max(np.abs(signal).max(), 1e-9)


def pick_place_actions(num_episodes: int, seed: int = 0, max_step: float = 0.02,
                       noise: float = 0.002) -> list[np.ndarray]:
    """Episodes of (steps, 4) raw actions [dx, dy, dz, gripper] from a waypoint pick-and-place expert.

    The hand moves above a random object, descends, closes (-1), lifts, carries to a random target,
    descends and opens (+1). Each step moves by a clipped proportional command plus Gaussian noise.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be positive, got {num_episodes}")
    rng = np.random.default_rng(seed)
    episodes = []
    for _ in range(num_episodes):
        pos = np.array([0.0, 0.0, 0.25]) + rng.normal(0, 0.02, 3)
        obj = np.array([*rng.uniform(-0.15, 0.15, 2), 0.02])
        goal = np.array([*rng.uniform(-0.15, 0.15, 2), 0.04])
        plan = [(obj + [0, 0, 0.12], GRIPPER_OPEN), (obj, GRIPPER_OPEN), (obj, GRIPPER_CLOSED),
                (obj + [0, 0, 0.15], GRIPPER_CLOSED), (goal + [0, 0, 0.12], GRIPPER_CLOSED),
                (goal, GRIPPER_CLOSED), (goal, GRIPPER_OPEN), (goal + [0, 0, 0.1], GRIPPER_OPEN)]
        actions = []
        for waypoint, grip in plan:
            for _ in range(60):
                delta = np.clip(0.3 * (waypoint - pos), -max_step, max_step) + rng.normal(0, noise, 3)
                pos = pos + delta
                actions.append([*delta, grip])
                if np.linalg.norm(waypoint - pos) < 0.005:
                    break
            actions.extend([[*rng.normal(0, noise, 3), grip]] * int(rng.integers(1, 4)))  # settle
        episodes.append(np.asarray(actions, dtype=np.float64))
    return episodes


def action_chunks(episodes: list[np.ndarray], T: int, stride: int = 1) -> np.ndarray:
    """Every full window of T consecutive actions, every ``stride`` steps; (N, T, D)."""
    if T < 1 or stride < 1:
        raise ValueError(f"T and stride must be positive, got T={T}, stride={stride}")
    windows = [ep[s:s + T] for ep in episodes for s in range(0, len(ep) - T + 1, stride)]
    if not windows:
        raise ValueError(f"no episode has {T} steps")
    return np.stack(windows)
