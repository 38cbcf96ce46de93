"""research/actor_probe.py starts HalfCheetah in a recorded state: the same observation, and the same future."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from research.actor_probe import place_at


def test_place_at_reproduces_the_observed_state_and_its_dynamics() -> None:
    source, target = gym.make("HalfCheetah-v5"), gym.make("HalfCheetah-v5")
    obs, _ = source.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(30, 6))
    for action in actions[:20]:
        obs, *_ = source.step(action)
    target.reset(seed=1)  # another start: only place_at can make the two agree
    placed = place_at(target, obs)
    np.testing.assert_allclose(placed, obs, atol=1e-12)
    for action in actions[20:]:  # the source's x is far from 0: the same steps follow anyway
        obs, *_ = source.step(action)
        placed, *_ = target.step(action)
    np.testing.assert_allclose(placed, obs, atol=1e-8)
