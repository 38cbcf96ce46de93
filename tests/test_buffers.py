"""The buffer puts batches in network layout when drawn: the rows equal the policy's network_layout bit for bit."""

from __future__ import annotations

import pytest
import torch as th

from sb3_demodice import DemoDICE
from sb3_demodice.common.buffers import TransitionBuffer


@pytest.mark.parametrize("absorbing", [False, True])
def test_rows_equal_the_network_layout_and_share_the_data_memory(absorbing: bool, pendulum_datasets) -> None:
    model = DemoDICE(
        "MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"], absorbing=absorbing, seed=0
    )
    data = model.union_data
    data.terminations[[5, 250]] = True  # Pendulum only truncates: two terminal transitions for absorbing rows
    layout = model.policy.network_layout(data)
    buffer = TransitionBuffer(data, "cpu", layout=model.policy)
    assert len(buffer) == len(layout) == len(data) + (2 if absorbing else 0)
    rows = buffer.rows(th.arange(len(buffer)))
    assert th.equal(rows.observations, th.as_tensor(layout.observations))
    assert th.equal(rows.next_observations, th.as_tensor(layout.next_observations))
    assert th.equal(rows.actions, th.as_tensor(layout.actions))
    assert th.equal(rows.terminations, th.as_tensor(layout.terminations).float())
    assert th.equal(rows.source, th.as_tensor(layout.source))
    assert th.equal(buffer.initial_observations, th.as_tensor(layout.initial_observations))
    assert th.equal(
        buffer.absorbing_rows(),
        th.as_tensor(layout.observations[:, -1] > 0.5) if absorbing else th.zeros(len(buffer), dtype=bool),
    )
    assert buffer._raw_observations.data_ptr() == data.observations.ctypes.data  # no copy of the observations
