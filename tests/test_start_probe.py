"""benchmarks/start_probe.py's rollout: the kick's actions are played first, then the model's, from a seeded reset."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load_start_probe():
    spec = importlib.util.spec_from_file_location("start_probe", ROOT / "benchmarks" / "start_probe.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class ConstantModel:
    """A stand-in for a trained model: always the same action, and counts its calls."""

    def __init__(self, action: np.ndarray) -> None:
        self.action, self.calls = action, 0

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        self.calls += 1
        return self.action, None


def recorded_return(actions: np.ndarray, seed: int) -> float:
    env = gym.make("Pendulum-v1")
    env.reset(seed=seed)
    return float(sum(env.step(action)[1] for action in actions))


def test_kicked_returns_plays_the_kick_then_the_model() -> None:
    start_probe = load_start_probe()
    rng = np.random.default_rng(0)
    kick = rng.uniform(-2.0, 2.0, size=(50, 1)).astype(np.float32)
    model = ConstantModel(np.array([0.5], dtype=np.float32))
    returns = start_probe.kicked_returns(model, gym.make("Pendulum-v1"), kick, episodes=2, seed=7)
    assert model.calls == 2 * (200 - 50)  # Pendulum-v1 episodes last 200 steps
    expected = recorded_return(np.concatenate([kick, np.full((150, 1), 0.5, dtype=np.float32)]), seed=7)
    assert returns[0] == expected
    assert returns[1] != returns[0]  # the second episode starts from seed 8, another initial state
