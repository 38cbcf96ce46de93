"""research/gain_probe.py's Jacobian: the mean local response of a batched policy, per action and observation."""

from __future__ import annotations

import numpy as np

from research import gain_probe


def test_mean_jacobian_recovers_a_linear_policy_and_averages_a_nonlinear_one() -> None:
    rng = np.random.default_rng(0)
    states = rng.normal(size=(64, 3))
    gains = np.array([[1.0, -2.0, 0.5], [0.0, 3.0, -1.0]])  # (A=2, O=3)
    jacobian = gain_probe.mean_jacobian(lambda s: s @ gains.T, states, np.full(3, 1e-3))
    np.testing.assert_allclose(jacobian, gains, atol=1e-9)
    squared = gain_probe.mean_jacobian(lambda s: s[:, :1] ** 2, states, np.full(3, 1e-3))  # d s0^2 / d s0 = 2 s0
    np.testing.assert_allclose(squared, [[2 * states[:, 0].mean(), 0.0, 0.0]], atol=1e-9)
