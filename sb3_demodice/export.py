"""Export a trained policy as one self-contained network: ONNX (``export_onnx``) or TorchScript (``export_torchscript``).

The exported network takes raw env observations (B, *obs_shape) at any batch size B and returns env actions (B, A):
the observation normaliser, the absorbing-flag column, the tanh squashing (or BCND's clipping) and the rescaling to
the action bounds are all inside, so it gives ``model.predict(obs, deterministic=True)``'s actions with no Python
package beyond the runtime.

    from sb3_demodice.export import export_onnx
    export_onnx(model, "policy.onnx")
    import onnxruntime
    actions = onnxruntime.InferenceSession("policy.onnx").run(None, {"observation": obs.astype("float32")})[0]
"""

from __future__ import annotations

import copy
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_demodice.common.extras import require
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.common.policies import OfflinePolicy

#: Names of the exported network's input and output (ONNX).
INPUT_NAME, OUTPUT_NAME = "observation", "action"


class DeterministicPolicy(nn.Module):
    """``predict(deterministic=True)`` as one module: raw observations (B, *obs_shape) -> env actions (B, A).

    :param policy: a trained policy; it is copied to the CPU in eval mode, the original is untouched
    """

    action_low: th.Tensor
    action_high: th.Tensor

    def __init__(self, policy: OfflinePolicy) -> None:
        super().__init__()
        assert isinstance(policy.action_space, spaces.Box)
        self.policy = copy.deepcopy(policy).cpu().eval()
        self.register_buffer("action_low", th.as_tensor(policy.action_space.low, dtype=th.float32).flatten())
        self.register_buffer("action_high", th.as_tensor(policy.action_space.high, dtype=th.float32).flatten())

    def forward(self, observation: th.Tensor) -> th.Tensor:
        actions = self.policy(observation, deterministic=True)  # (B, A) in [-1, 1]
        # SB3's unscale_action: [-1, 1] -> [low, high]
        return self.action_low + 0.5 * (actions + 1.0) * (self.action_high - self.action_low)


def _policy_of(model: OfflineAlgorithm | OfflinePolicy) -> OfflinePolicy:
    policy = model.policy if isinstance(model, OfflineAlgorithm) else model
    if not isinstance(policy, OfflinePolicy):
        raise TypeError(f"Expected an sb3-demodice model or policy, got {type(model).__name__}.")
    return policy


def _example_observations(policy: OfflinePolicy, batch_size: int = 2) -> th.Tensor:
    """(batch_size, *obs_shape) zeros; the batch dimension stays free in the exported network."""
    return th.zeros((batch_size, *(policy.observation_space.shape or ())), dtype=th.float32)


def _write_whole(path: Path, write: Callable[[str], None]) -> Path:
    """Call ``write(temporary path)`` beside ``path``, then move it into place, so ``path`` is never half written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def export_torchscript(model: OfflineAlgorithm | OfflinePolicy, path: str | Path) -> Path:
    """Trace the deterministic policy to a TorchScript file (``torch.jit.load(path)(obs)`` at any batch size)."""
    module = DeterministicPolicy(_policy_of(model))
    with th.no_grad():
        traced = th.jit.trace(module, _example_observations(module.policy))
    return _write_whole(Path(path), lambda tmp: th.jit.save(traced, tmp))


def export_onnx(model: OfflineAlgorithm | OfflinePolicy, path: str | Path, opset_version: int | None = None) -> Path:
    """Export the deterministic policy to ONNX: input ``observation`` (B, *obs_shape) float32, output ``action`` (B, A).

    Needs the ``export`` extra (``pip install sb3-demodice[export]``: onnx, onnxscript; onnxruntime to run it).
    """
    require("export", "onnxscript")
    module = DeterministicPolicy(_policy_of(model))
    batch = th.export.Dim("batch")
    shapes = ({0: batch},)

    def write(tmp: str) -> None:
        with th.no_grad():
            program = th.onnx.export(
                module, (_example_observations(module.policy),), input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                dynamic_shapes=shapes, opset_version=opset_version, dynamo=True, external_data=False, verbose=False,
            )  # fmt: skip
        assert program is not None
        program.save(tmp, external_data=False)

    return _write_whole(Path(path), write)


def onnx_predict(path: str | Path, observations: np.ndarray) -> np.ndarray:
    """Run an exported ONNX policy with onnxruntime: (B, *obs_shape) -> (B, A)."""
    onnxruntime = require("export", "onnxruntime")
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run([OUTPUT_NAME], {INPUT_NAME: np.asarray(observations, dtype=np.float32)})[0]
