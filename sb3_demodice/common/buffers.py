"""The on-device sampler over transitions in network layout."""

from __future__ import annotations

from typing import NamedTuple, Protocol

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


class NetworkLayout(Protocol):
    """What the buffer needs of the policy to put data in network layout (see :class:`OfflinePolicy`)."""

    absorbing: bool

    def net_observation(self, obs: th.Tensor) -> th.Tensor: ...

    def net_action(self, actions: np.ndarray) -> np.ndarray: ...


class TransitionBuffer:
    """A :class:`Transitions` on a device, sampled with index tensors drawn on that device, in network layout.

    The raw observations stay as they are (on the CPU the tensors share the data's memory) and each batch is put
    in network layout when drawn: normalised, with the absorbing flag column and the DAC absorbing transitions of
    :func:`~sb3_demodice.data.transitions.add_absorbing_states` when ``layout.absorbing`` (rows ``N..N+K-1``, one
    per terminal transition). The rows equal ``layout.network_layout(data)`` bit for bit; only the (N, A) scaled
    actions are stored anew, so training holds about one copy of the data instead of three.

    :param data: the transitions, raw (or already in network layout when ``layout`` is None)
    :param device: where the tensors live
    :param generator: the random stream of the batch indices, a ``torch.Generator`` on ``device`` (the model's
        ``rng``); ``None`` draws from torch's global generator
    :param layout: the policy whose :meth:`net_observation` and :meth:`net_action` give the network layout;
        ``None``: the data are used as they are
    """

    def __init__(
        self,
        data: Transitions,
        device: th.device | str,
        generator: th.Generator | None = None,
        layout: NetworkLayout | None = None,
    ) -> None:
        self.device = th.device(device)
        self.generator = generator
        self.layout = layout
        self.absorbing = bool(layout is not None and layout.absorbing)
        self.n_real = len(data)
        self._raw_observations = th.as_tensor(data.observations, device=self.device)
        self._raw_next_observations = th.as_tensor(data.next_observations, device=self.device)
        self._terminal = th.as_tensor(data.terminations, device=self.device)
        self._raw_source = th.as_tensor(data.source, device=self.device)
        actions = data.actions if layout is None else layout.net_action(data.actions)
        self._terminal_rows = th.as_tensor(np.flatnonzero(data.terminations) if self.absorbing else np.zeros(0, np.int64))
        self._terminal_rows = self._terminal_rows.to(self.device)
        self.size = self.n_real + len(self._terminal_rows)
        #: (size,) int64: each row's episode (an absorbing row's is that of the terminal transition it follows).
        self.episode_ids = np.r_[data.episode_ids, data.episode_ids[self._terminal_rows.cpu().numpy()]]
        real_actions = th.as_tensor(actions, device=self.device, dtype=th.float32)
        self.actions = th.cat([real_actions, real_actions.new_zeros(len(self._terminal_rows), real_actions.shape[1])])
        self.initial_observations = self._net(th.as_tensor(data.initial_observations, device=self.device))

    def __len__(self) -> int:
        return self.size

    def _net(self, obs: th.Tensor) -> th.Tensor:
        with th.no_grad():
            return obs.float() if self.layout is None else self.layout.net_observation(obs)

    def rows(self, idx: th.Tensor) -> TransitionBatch:
        """Rows ``idx`` (B,) in network layout; with absorbing states, rows >= N are the absorbing transitions."""
        if not self.absorbing:
            return TransitionBatch(
                self._net(self._raw_observations.index_select(0, idx)),
                self.actions.index_select(0, idx),
                self._net(self._raw_next_observations.index_select(0, idx)),
                self._terminal.index_select(0, idx).float(),
                self._raw_source.index_select(0, idx),
            )
        real = idx < self.n_real
        row = th.where(
            real,
            idx,
            self._terminal_rows.index_select(0, (idx - self.n_real).clamp(min=0)) if len(self._terminal_rows) else idx,
        )
        absorbed = ~real | self._terminal.index_select(0, row)  # the next state is the absorbing one
        obs = self._with_absorbing(self._net(self._raw_observations.index_select(0, row)), ~real)
        next_obs = self._with_absorbing(self._net(self._raw_next_observations.index_select(0, row)), absorbed)
        terminations = th.zeros(len(idx), device=self.device)  # nothing terminates: the absorbing state bootstraps
        return TransitionBatch(
            obs, self.actions.index_select(0, idx), next_obs, terminations, self._raw_source.index_select(0, row)
        )

    @staticmethod
    def _with_absorbing(obs: th.Tensor, absorbing: th.Tensor) -> th.Tensor:
        """Rows of network observations (B, D) replaced by the absorbing state (zeros, flag 1) where ``absorbing``."""
        state = th.zeros(obs.shape[1], device=obs.device)
        state[-1] = 1.0
        return th.where(absorbing[:, None], state, obs)

    def absorbing_rows(self) -> th.Tensor:
        """(size,) bool: which rows' observation is the absorbing state."""
        return th.arange(self.size, device=self.device) >= self.n_real

    def all_rows(self) -> TransitionBatch:
        """Every row in network layout, (size, ...) each: a full copy, built once per call (not for training steps)."""
        return self.rows(th.arange(self.size, device=self.device))

    @property
    def observations(self) -> th.Tensor:
        """Every row's network observation (size, D), computed on access (see :meth:`all_rows`)."""
        return self.all_rows().observations

    @property
    def next_observations(self) -> th.Tensor:
        """Every row's next network observation (size, D), computed on access."""
        return self.all_rows().next_observations

    @property
    def terminations(self) -> th.Tensor:
        """(size,) float 0/1, computed on access."""
        return self.all_rows().terminations

    @property
    def source(self) -> th.Tensor:
        """(size,) int8 source labels, computed on access."""
        return self.all_rows().source

    def sample_indices(self, batch_size: int) -> th.Tensor:
        """``batch_size`` row indices (B,) drawn uniformly with replacement, as :meth:`sample` draws them."""
        return th.randint(0, self.size, (batch_size,), device=self.device, generator=self.generator)

    def sample(self, batch_size: int) -> TransitionBatch:
        """Draw ``batch_size`` transitions uniformly with replacement."""
        return self.rows(self.sample_indices(batch_size))

    def sample_initial(self, batch_size: int) -> th.Tensor:
        """Draw ``batch_size`` initial observations uniformly with replacement: (B, D)."""
        idx = th.randint(0, len(self.initial_observations), (batch_size,), device=self.device, generator=self.generator)
        return self.initial_observations.index_select(0, idx)
