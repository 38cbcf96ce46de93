"""Scripted experts: cheap, deterministic, near-optimal controllers for tests and embedded defaults."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

#: Pendulum-v1 dynamics: theta'' = 15 sin(theta) + 3 u, so E = theta'^2 / 2 + 15 cos(theta) is 15 upright at rest.
_GRAVITY_TERM = 15.0


def pendulum_swing_up(obs: np.ndarray) -> np.ndarray:
    """Energy-pumping swing-up with a PD catch near the top, for Pendulum-v1 (about -140 mean return vs -1250 random).

    :param obs: (3,) = (cos theta, sin theta, theta dot), theta = 0 upright
    :return: (1,) torque in [-2, 2]
    """
    cos, sin, theta_dot = (float(x) for x in obs)
    if cos > 0.9:  # close to upright: gravity is weak enough for the 2 Nm motor to hold it
        torque = -10.0 * np.arctan2(sin, cos) - 2.0 * theta_dot
    else:
        energy_gap = 0.5 * theta_dot**2 + _GRAVITY_TERM * (cos - 1.0)  # < 0: too little energy to reach the top
        direction = 1.0 if abs(theta_dot) < 1e-3 else np.sign(theta_dot)
        torque = 2.0 * direction if energy_gap < 0 else -2.0 * direction
    return np.array([np.clip(torque, -2.0, 2.0)], dtype=np.float32)


#: What gymnasium's lunar-lander heuristic reads of its env: only whether the actions are continuous.
_CONTINUOUS_LANDER = SimpleNamespace(unwrapped=SimpleNamespace(continuous=True))


def lunar_lander_heuristic(obs: np.ndarray) -> np.ndarray:
    """Gymnasium's own heuristic pilot (``gymnasium.envs.box2d.lunar_lander.heuristic``), for
    LunarLanderContinuous-v3: mean return 281 over 410 episodes vs -222 random. Needs the ``box2d`` extra.

    :param obs: (8,) = (x, y, vx, vy, angle, angular velocity, left leg contact, right leg contact)
    :return: (2,) main and lateral engine throttles in [-1, 1]
    """
    from gymnasium.envs.box2d.lunar_lander import heuristic

    return np.clip(np.asarray(heuristic(_CONTINUOUS_LANDER, obs), dtype=np.float32), -1.0, 1.0)
