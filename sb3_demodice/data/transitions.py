"""The transition container every algorithm trains from (numpy only), and DAC absorbing states."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, fields, replace

import numpy as np

#: ``source`` labels: where a transition came from. Used only for diagnostics, never for training.
SOURCE_UNKNOWN, SOURCE_NON_EXPERT, SOURCE_EXPERT = -1, 0, 1


#: Observations and actions beyond this magnitude are refused: no env reports them, and squaring them (variance,
#: losses) overflows float32, which made every normalised state 0 and the policy constant without an error.
MAX_ABS_VALUE = 1e10


class DataError(ValueError):
    """Raised when a dataset can not be used: empty, non-finite, inconsistent or not matching the env."""


@dataclass
class Transitions:
    """Flat transitions of one dataset role (expert, imperfect or their union), as float32 numpy arrays.

    :param observations: (N, obs_dim)
    :param actions: (N, act_dim), in the env's action units
    :param next_observations: (N, obs_dim)
    :param rewards: (N,) rewards as recorded (never used by the imitation losses)
    :param terminations: (N,) bool, the episode ended in a terminal state
    :param truncations: (N,) bool, the episode was cut by a time limit
    :param episode_ids: (N,) int64, one id per episode, consecutive within the container
    :param initial_observations: (E, obs_dim), the first observation of each episode
    :param source: (N,) int8 label, ``SOURCE_EXPERT``, ``SOURCE_NON_EXPERT`` or ``SOURCE_UNKNOWN``
    """

    observations: np.ndarray
    actions: np.ndarray
    next_observations: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    episode_ids: np.ndarray
    initial_observations: np.ndarray
    source: np.ndarray

    def __post_init__(self) -> None:
        self.observations = np.asarray(self.observations, dtype=np.float32)
        self.actions = np.asarray(self.actions, dtype=np.float32)
        self.next_observations = np.asarray(self.next_observations, dtype=np.float32)
        self.rewards = np.asarray(self.rewards, dtype=np.float32).reshape(-1)
        self.terminations = np.asarray(self.terminations, dtype=bool).reshape(-1)
        self.truncations = np.asarray(self.truncations, dtype=bool).reshape(-1)
        self.episode_ids = np.asarray(self.episode_ids, dtype=np.int64).reshape(-1)
        self.initial_observations = np.asarray(self.initial_observations, dtype=np.float32)
        self.source = np.asarray(self.source, dtype=np.int8).reshape(-1)
        self.validate()

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def n_episodes(self) -> int:
        return len(self.initial_observations)

    @property
    def obs_dim(self) -> int:
        return self.observations.shape[1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[1]

    def validate(self) -> None:
        """Check shapes and values; raise :class:`DataError` naming the problem and the fix."""
        n = len(self.observations)
        if n == 0:
            raise DataError("The dataset has no transitions: pass a dataset with at least one episode of length >= 1.")
        if self.observations.ndim != 2 or self.actions.ndim != 2:
            raise DataError(
                f"Expected flat observations (N, obs_dim) and actions (N, act_dim), got {self.observations.shape} "
                f"and {self.actions.shape}: flatten image or dict observations before loading."
            )
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "initial_observations" and len(value) != n:
                raise DataError(
                    f"'{f.name}' has {len(value)} rows but 'observations' has {n}: every array needs one row per transition."
                )
        if self.next_observations.shape != self.observations.shape:
            raise DataError(
                f"next_observations {self.next_observations.shape} differ from observations {self.observations.shape}."
            )
        if len(self.initial_observations) == 0 or self.initial_observations.shape[1:] != self.observations.shape[1:]:
            raise DataError(f"initial_observations must be (E>=1, {self.obs_dim}), got {self.initial_observations.shape}.")
        for name in ("observations", "actions", "next_observations", "initial_observations", "rewards"):
            _check_values(name, getattr(self, name), None if name == "rewards" else MAX_ABS_VALUE)

    def fingerprint(self) -> str:
        """A content hash of the data (16 hex digits): equal exactly when every array but ``source`` is bit-equal.

        It tells two generations of a dataset apart (e.g. a ``collect`` rerun on another machine), which ids and
        summary statistics can not; the ``source`` labels are diagnostics and left out.
        """
        digest = hashlib.sha256()
        for f in fields(self):
            if f.name != "source":
                value = np.ascontiguousarray(getattr(self, f.name))
                digest.update(f"{f.name}:{value.dtype.str}:{value.shape}|".encode())
                digest.update(value.tobytes())
        return digest.hexdigest()[:16]

    def concatenate(self, other: Transitions) -> Transitions:
        """Both containers as one, episode ids of ``other`` shifted past ours. Shapes must agree."""
        if other.obs_dim != self.obs_dim or other.action_dim != self.action_dim:
            raise DataError(
                f"Can not join datasets with (obs_dim, act_dim) = {(self.obs_dim, self.action_dim)} and "
                f"{(other.obs_dim, other.action_dim)}: they come from different environments."
            )
        offset = int(self.episode_ids.max()) + 1
        joined = {f.name: np.concatenate([getattr(self, f.name), getattr(other, f.name)]) for f in fields(self)}
        joined["episode_ids"] = np.concatenate([self.episode_ids, other.episode_ids + offset])
        return Transitions(**joined)

    def with_source(self, label: int) -> Transitions:
        """The same transitions with every ``source`` label set to ``label``."""
        return replace(self, source=np.full(len(self), label, dtype=np.int8))


def _check_values(name: str, values: np.ndarray, limit: float | None) -> None:
    """Refuse NaN/inf (and magnitudes above ``limit``) naming the first bad row; the common case reads min and max only."""
    low, high = (float(values.min()), float(values.max())) if values.size else (0.0, 0.0)
    if np.isfinite(low) and np.isfinite(high) and (limit is None or max(-low, high) <= limit):
        return
    flat = values.reshape(len(values), -1)
    bad = ~np.isfinite(flat) if limit is None else ~(np.abs(flat) <= limit)
    rows = np.flatnonzero(bad.any(axis=1))
    row = int(rows[0])
    what = "NaN/inf values" if limit is None or not np.isfinite(flat[row]).all() else f"values beyond +-{limit:g}"
    raise DataError(
        f"'{name}' holds {what} in {len(rows)} rows (first row {row}: {flat[row].tolist()}): drop or repair those "
        "transitions (a sensor fault or an unfilled value)."
    )


def observation_statistics(parts: list[np.ndarray], chunk: int = 65536) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (obs_dim,) over the rows of all ``parts`` (each (N_i, obs_dim)), accumulated in float64 a chunk of
    rows at a time: no float32 overflow, and no concatenated or float64 copy of the data.

    :raises DataError: when a statistic is not finite (never for data that passed :meth:`Transitions.validate`)
    """
    count = sum(len(part) for part in parts)
    total = sum(part[i : i + chunk].sum(axis=0, dtype=np.float64) for part in parts for i in range(0, len(part), chunk))
    mean = np.asarray(total, dtype=np.float64) / count
    squares = sum(np.square(part[i : i + chunk] - mean).sum(axis=0) for part in parts for i in range(0, len(part), chunk))
    std = np.sqrt(np.asarray(squares, dtype=np.float64) / count)
    if not (np.isfinite(mean).all() and np.isfinite(std).all()):
        raise DataError(f"Observation statistics are not finite (mean {mean.tolist()}, std {std.tolist()}): repair the data.")
    return mean.astype(np.float32), std.astype(np.float32)


def concatenate(parts: list[Transitions]) -> Transitions:
    """Join several containers into one (see :meth:`Transitions.concatenate`)."""
    result = parts[0]
    for part in parts[1:]:
        result = result.concatenate(part)
    return result


def add_absorbing_states(data: Transitions) -> Transitions:
    """DAC-style absorbing states: an absorbing -> absorbing step after every terminal one.

    ``data`` already carries the absorbing flag as its last observation column, 0 on every real state (the network
    layout of :meth:`~sb3_demodice.common.policies.OfflinePolicy.net_observation`). A terminal transition's next state
    becomes the absorbing state (zeros, flag 1), and one absorbing -> absorbing transition with a zero action is
    appended for each terminal transition, so nu learns the value of being absorbed. Applies after every terminal
    transition, whatever the episode's length. Input (N, D) -> output (N + n_terminal, D).
    """
    n, width = data.observations.shape
    if not (data.observations[:, -1] == 0).all() or not (data.initial_observations[:, -1] == 0).all():
        raise DataError("add_absorbing_states needs observations whose last column is the absorbing flag, 0 on real states.")
    terminal = np.flatnonzero(data.terminations)
    k = len(terminal)
    absorbing = np.zeros((1, width), dtype=np.float32)
    absorbing[0, -1] = 1.0
    obs = np.concatenate([data.observations, np.repeat(absorbing, k, axis=0)])
    next_obs = np.concatenate([data.next_observations, np.repeat(absorbing, k, axis=0)])
    next_obs[terminal] = absorbing
    terminations = np.zeros(n + k, dtype=bool)  # nothing terminates any more: the absorbing state bootstraps
    return Transitions(
        observations=obs,
        actions=np.concatenate([data.actions, np.zeros((k, data.action_dim), dtype=np.float32)]),
        next_observations=next_obs,
        rewards=np.concatenate([data.rewards, np.zeros(k, dtype=np.float32)]),
        terminations=terminations,
        truncations=np.concatenate([data.truncations, np.zeros(k, dtype=bool)]),
        episode_ids=np.concatenate([data.episode_ids, data.episode_ids[terminal]]),
        initial_observations=data.initial_observations,
        source=np.concatenate([data.source, data.source[terminal]]),
    )
