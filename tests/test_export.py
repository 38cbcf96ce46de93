"""Exported policies (TorchScript, ONNX) give predict(deterministic=True)'s actions at any batch size."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_demodice import BC, BCND, ISWBC, DemoDICE, ValueDICE
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.export import export_onnx, export_torchscript, onnx_predict

ALGOS = [BC, DemoDICE, ValueDICE, BCND, ISWBC]
SMALL: dict[str, dict] = {"BCND": {"n_policies": 2, "policy_steps": 20}}

#: float32 through the same operations in another runtime: a few ulps of the [-2, 2] Pendulum actions
TOLERANCE = 1e-5


def make(algo: type[OfflineAlgorithm], datasets: dict[str, str]) -> OfflineAlgorithm:
    """A small model trained a little; DemoDICE and ValueDICE have the absorbing-flag column, BCND clips."""
    kwargs = {"policy_kwargs": {"net_arch": [32]}, "batch_size": 32, "seed": 0, **SMALL.get(algo.__name__, {})}
    model = algo("MlpPolicy", "Pendulum-v1", datasets["expert"], datasets["random"], **kwargs)
    return model.learn(50)


def observations(n: int) -> np.ndarray:
    """Raw observations well outside the data's range too (x3), so the normaliser and the bounds both matter."""
    return (3 * np.random.default_rng(1).normal(size=(n, 3))).astype(np.float32)


@pytest.mark.parametrize("algo", ALGOS, ids=lambda c: c.__name__)
def test_torchscript_matches_predict_at_any_batch_size(algo, pendulum_datasets, tmp_path: Path) -> None:
    model = make(algo, pendulum_datasets)
    path = export_torchscript(model, tmp_path / "policy.pt")
    module = th.jit.load(str(path))
    for n in (1, 7, 300):
        obs = observations(n)
        with th.no_grad():
            actions = module(th.as_tensor(obs)).numpy()
        expected = model.predict(obs, deterministic=True)[0]
        assert actions.shape == expected.shape == (n, 1)
        np.testing.assert_allclose(actions, expected, atol=TOLERANCE, rtol=0)


# two exports (seconds each): the squashed actor with the absorbing column, and BCND's clipped ensemble mean
@pytest.mark.parametrize("algo", [DemoDICE, BCND], ids=lambda c: c.__name__)
def test_onnx_matches_predict_with_onnxruntime(algo, pendulum_datasets, tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    model = make(algo, pendulum_datasets)
    path = export_onnx(model, tmp_path / "policy.onnx")
    for n in (1, 300):
        obs = observations(n)
        actions = onnx_predict(path, obs)
        expected = model.predict(obs, deterministic=True)[0]
        assert actions.shape == expected.shape
        np.testing.assert_allclose(actions, expected, atol=TOLERANCE, rtol=0)
    assert np.abs(expected).max() > 0.1  # a real policy, not all-zero actions
