"""The on-device sampler over transitions in network layout."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch as th

from sb3_demodice.data.transitions import Transitions


def is_absorbing(observations: th.Tensor) -> th.Tensor:
    """Which rows of network-layout observations (B, D) with the flag column of :func:`add_absorbing_states` are the
    absorbing state: (B,) bool."""
    return observations[:, -1] > 0.5


class TransitionBatch(NamedTuple):
    """One sampled batch; B = batch size, D = network observation width, A = action dim."""

    observations: th.Tensor  # (B, D)
    actions: th.Tensor  # (B, A), scaled to (-1, 1) and clipped just inside
    next_observations: th.Tensor  # (B, D)
    terminations: th.Tensor  # (B,) float 0/1
    source: th.Tensor  # (B,) int8


class TransitionBuffer:
    """A :class:`Transitions` moved once to a device, sampled with index tensors drawn on that device.

    Observations are stored as the networks see them (normalised, with the absorbing flag column when used) and
    actions already scaled to (-1, 1), so sampling is a few ``index_select`` calls and nothing leaves the device.

    :param data: the transitions, already in network layout
    :param device: where the tensors live
    :param generator: the random stream of the batch indices, a ``torch.Generator`` on ``device`` (the model's
        ``rng``); ``None`` draws from torch's global generator
    """

    def __init__(self, data: Transitions, device: th.device | str, generator: th.Generator | None = None) -> None:
        self.device = th.device(device)
        self.generator = generator

        def put(x: np.ndarray, dtype: th.dtype = th.float32) -> th.Tensor:
            return th.as_tensor(x, device=self.device).to(dtype)

        self.observations = put(data.observations)
        self.actions = put(data.actions)
        self.next_observations = put(data.next_observations)
        self.terminations = put(data.terminations)
        self.source = put(data.source, th.int8)
        self.initial_observations = put(data.initial_observations)
        self.size = len(data)

    def __len__(self) -> int:
        return self.size

    def sample(self, batch_size: int) -> TransitionBatch:
        """Draw ``batch_size`` transitions uniformly with replacement."""
        idx = th.randint(0, self.size, (batch_size,), device=self.device, generator=self.generator)
        return TransitionBatch(
            self.observations.index_select(0, idx),
            self.actions.index_select(0, idx),
            self.next_observations.index_select(0, idx),
            self.terminations.index_select(0, idx),
            self.source.index_select(0, idx),
        )

    def sample_initial(self, batch_size: int) -> th.Tensor:
        """Draw ``batch_size`` initial observations uniformly with replacement: (B, D)."""
        idx = th.randint(0, len(self.initial_observations), (batch_size,), device=self.device, generator=self.generator)
        return self.initial_observations.index_select(0, idx)
