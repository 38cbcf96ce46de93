"""One entry point that turns any supported dataset form into :class:`~sb3_demodice.common.buffers.Transitions`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_demodice.data.minari import minari_transitions
from sb3_demodice.data.transitions import SOURCE_UNKNOWN, DataError, Transitions, concatenate

#: Everything ``expert_data`` / ``imperfect_data`` accept.
DataSource = str | Path | Transitions | ReplayBuffer | Mapping[str, Any] | Sequence[Any]


def _episode_starts(episode_ids: np.ndarray) -> np.ndarray:
    return np.flatnonzero(np.r_[True, episode_ids[1:] != episode_ids[:-1]])


def _rows(x: Any) -> np.ndarray:
    """float32 (len, features) view of an array-like."""
    x = np.asarray(x, dtype=np.float32)
    return x.reshape(len(x), -1) if len(x) else x


def from_arrays(arrays: Mapping[str, Any], source: int = SOURCE_UNKNOWN) -> Transitions:
    """Transitions from a dict of arrays (or an opened ``.npz``).

    Required keys: ``observations`` (N, obs_dim), ``actions`` (N, act_dim), ``next_observations`` (N, obs_dim).
    Optional: ``rewards``, ``terminations`` (or ``dones``), ``truncations``, ``episode_ids``, ``initial_observations``,
    ``source``. Without ``episode_ids`` an episode ends at each termination or truncation; without
    ``initial_observations`` the first observation of each episode is used; with episodes given (``episode_ids``,
    ``terminations`` or ``truncations``) it needs one row per episode, else its rows are samples of p0.
    """
    missing = [k for k in ("observations", "actions", "next_observations") if k not in arrays]
    if missing:
        raise DataError(f"Array dataset lacks {missing}; it needs 'observations', 'actions' and 'next_observations'.")
    obs = _rows(arrays["observations"])
    n = len(obs)
    if n == 0:
        raise DataError("The array dataset has no transitions: pass at least one (observation, action, next_observation).")
    for key in ("actions", "next_observations", "rewards", "terminations", "dones", "truncations", "episode_ids", "source"):
        if key in arrays and len(np.asarray(arrays[key])) != n:
            raise DataError(
                f"'{key}' has {len(np.asarray(arrays[key]))} rows but 'observations' has {n}: every array needs one row "
                "per transition (cut or repair the longer one)."
            )
    terminations = np.asarray(arrays.get("terminations", arrays.get("dones", np.zeros(n))), dtype=bool).reshape(-1)
    truncations = np.asarray(arrays.get("truncations", np.zeros(n)), dtype=bool).reshape(-1)
    if "episode_ids" in arrays:
        episode_ids = np.asarray(arrays["episode_ids"], dtype=np.int64).reshape(-1)
    else:
        episode_ids = np.r_[0, np.cumsum((terminations | truncations)[:-1])]
    starts = _episode_starts(episode_ids)
    if "initial_observations" in arrays:
        initial = np.asarray(arrays["initial_observations"], dtype=np.float32).reshape(-1, obs.shape[1])
        structured = any(key in arrays for key in ("episode_ids", "terminations", "dones", "truncations"))
        if structured and len(initial) != len(starts):
            raise DataError(
                f"'initial_observations' has {len(initial)} rows but the data hold {len(starts)} episodes (by episode_ids, "
                "or by terminations/truncations): give one initial observation per episode, in episode order."
            )
    else:
        initial = obs[starts]
    return Transitions(
        observations=obs,
        actions=_rows(arrays["actions"]),
        next_observations=_rows(arrays["next_observations"]),
        rewards=np.asarray(arrays.get("rewards", np.zeros(n)), dtype=np.float32),
        terminations=terminations,
        truncations=truncations,
        episode_ids=episode_ids,
        initial_observations=initial,
        source=np.asarray(arrays.get("source", np.full(n, source)), dtype=np.int8),
    )


def from_replay_buffer(buffer: ReplayBuffer, source: int = SOURCE_UNKNOWN) -> Transitions:
    """Transitions from an SB3 ``ReplayBuffer`` (Box spaces, any ``n_envs``); timeouts become truncations."""
    if buffer.optimize_memory_usage:
        raise DataError("ReplayBuffer(optimize_memory_usage=True) does not keep next_observations; use the default buffer.")
    size = buffer.buffer_size if buffer.full else buffer.pos
    if size == 0:
        raise DataError("The ReplayBuffer is empty: add transitions before passing it as a dataset.")
    parts = []
    for env in range(buffer.n_envs):
        dones = buffer.dones[:size, env].astype(bool)
        timeouts = buffer.timeouts[:size, env].astype(bool)
        parts.append(
            from_arrays(
                {
                    "observations": buffer.observations[:size, env].reshape(size, -1),
                    "actions": buffer.actions[:size, env].reshape(size, -1),
                    "next_observations": buffer.next_observations[:size, env].reshape(size, -1),
                    "rewards": buffer.rewards[:size, env],
                    "terminations": dones & ~timeouts,
                    "truncations": timeouts,
                },
                source,
            )
        )
    return concatenate(parts)


def from_trajectories(trajectories: Sequence[Any], source: int = SOURCE_UNKNOWN) -> Transitions:
    """Transitions from imitation-style trajectories (duck typed: ``.obs`` (N+1, ...), ``.acts`` (N, ...), ``.terminal``)."""
    if len(trajectories) == 0:
        raise DataError("The trajectory list is empty: pass at least one trajectory.")
    parts = []
    for i, traj in enumerate(trajectories):
        obs = np.asarray(traj.obs, dtype=np.float32)
        acts = np.asarray(traj.acts, dtype=np.float32)
        steps = len(acts)
        if steps == 0:
            raise DataError(f"Trajectory {i} has no steps ({len(obs)} observation, 0 actions): drop it from the list.")
        if len(obs) != steps + 1:
            raise DataError(f"Trajectory {i} has {len(obs)} observations for {steps} actions; it needs N+1 observations.")
        obs = obs.reshape(steps + 1, -1)
        terminal = np.zeros(steps, bool)
        terminal[-1] = bool(getattr(traj, "terminal", False))
        rews = getattr(traj, "rews", None)
        parts.append(
            from_arrays(
                {
                    "observations": obs[:-1],
                    "actions": acts.reshape(steps, -1),
                    "next_observations": obs[1:],
                    "rewards": np.zeros(steps) if rews is None else rews,
                    "terminations": terminal,
                    "truncations": ~terminal & (np.arange(steps) == steps - 1),
                    "episode_ids": np.zeros(steps, np.int64),
                },
                source,
            )
        )
    return concatenate(parts)


def load_transitions(
    data: DataSource, episode_indices: Sequence[int] | None = None, source: int = SOURCE_UNKNOWN
) -> Transitions:
    """Turn any supported dataset form into :class:`Transitions`.

    :param data: a Minari dataset id or ``MinariDataset``; a path to an ``.npz``; a dict of arrays (see
        :func:`from_arrays`); an SB3 ``ReplayBuffer``; a list of imitation-style trajectories; or ``Transitions``.
    :param episode_indices: for Minari datasets, which episodes to take
    :param source: the ``source`` label for transitions that carry none (diagnostics only)
    """
    if isinstance(data, Transitions):
        return data
    if isinstance(data, Path) or (isinstance(data, str) and data.endswith(".npz")):
        path = Path(data)
        if not path.exists():
            raise DataError(f"No such file: '{path}'.")
        with np.load(path) as arrays:
            return from_arrays(dict(arrays), source)
    if isinstance(data, str) or type(data).__name__ == "MinariDataset":
        return minari_transitions(data, episode_indices, source)
    if episode_indices is not None:
        raise DataError("episode_indices applies only to Minari datasets.")
    if isinstance(data, ReplayBuffer):
        return from_replay_buffer(data, source)
    if isinstance(data, Mapping):
        return from_arrays(data, source)
    if isinstance(data, Sequence) and len(data) > 0 and hasattr(data[0], "obs") and hasattr(data[0], "acts"):
        return from_trajectories(data, source)
    if isinstance(data, Sequence) and len(data) == 0:
        raise DataError("The dataset is an empty sequence: pass at least one trajectory.")
    raise DataError(
        f"Can not read a dataset from {type(data).__name__}: pass a Minari id or MinariDataset, an .npz path, a dict of "
        "arrays, an SB3 ReplayBuffer, imitation-style trajectories (.obs/.acts/.terminal) or Transitions."
    )
