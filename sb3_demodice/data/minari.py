"""Minari datasets -> :class:`~sb3_demodice.common.buffers.Transitions`, with a cache of the flattened arrays."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from gymnasium import spaces

from sb3_demodice.data.transitions import SOURCE_UNKNOWN, DataError, Transitions

if TYPE_CHECKING:
    from minari import MinariDataset

#: Bump when the cached layout changes, so old caches are ignored.
_CACHE_VERSION = 1


def cache_dir() -> Path:
    """Where flattened transitions are cached: ``$SB3_DEMODICE_CACHE`` or ``~/.cache/sb3-demodice``."""
    return Path(os.environ.get("SB3_DEMODICE_CACHE", Path.home() / ".cache" / "sb3-demodice"))


def load_minari_dataset(dataset_id: str) -> MinariDataset:
    """Open a local Minari dataset, or raise :class:`DataError` saying how to get it."""
    import minari

    try:
        return minari.load_dataset(dataset_id)
    except FileNotFoundError:
        local = sorted(minari.list_local_datasets())
        raise DataError(
            f"Minari dataset '{dataset_id}' is not on this machine (MINARI_DATASETS_PATH="
            f"{os.environ.get('MINARI_DATASETS_PATH', '~/.minari/datasets')}). Remote datasets need "
            f"`minari download {dataset_id}` with internet access; or generate one locally with `sb3-demodice collect`. "
            f"Local datasets: {local or 'none'}."
        ) from None
    except ValueError as err:  # malformed id
        raise DataError(
            f"'{dataset_id}' is not a valid Minari dataset id ({err}); ids look like 'namespace/name-v0'."
        ) from None


def _flat_box(space: spaces.Space, what: str, dataset_id: str) -> int:
    if isinstance(space, spaces.Discrete | spaces.MultiDiscrete | spaces.MultiBinary):
        raise DataError(f"Dataset '{dataset_id}' has discrete {what} ({space}); sb3-demodice supports only Box {what}.")
    if not isinstance(space, spaces.Box):
        raise DataError(f"Dataset '{dataset_id}' has {what} space {space}; only flat Box spaces are supported.")
    return int(np.prod(space.shape))


def _cache_key(dataset: MinariDataset, episode_indices: np.ndarray) -> str:
    """Dataset id, the data files' sizes and times (a regenerated dataset misses the cache), the episode selection."""
    digest = hashlib.sha256(f"v{_CACHE_VERSION}|{dataset.id}".encode())
    for path in sorted(Path(dataset.storage.data_path).glob("*")):
        stat = path.stat()
        digest.update(f"|{path.name}:{stat.st_size}:{stat.st_mtime_ns}".encode())
    digest.update(np.ascontiguousarray(episode_indices, dtype=np.int64).tobytes())
    return digest.hexdigest()[:32]


def _flatten(dataset: MinariDataset, episode_indices: np.ndarray) -> dict[str, np.ndarray]:
    """Read the episodes into preallocated arrays: peak memory is the float32 arrays plus one episode."""
    obs_dim = _flat_box(dataset.observation_space, "observations", dataset.id)
    act_dim = _flat_box(dataset.action_space, "actions", dataset.id)
    lengths = np.array([m["total_steps"] for m in dataset.storage.get_episode_metadata(episode_indices)], dtype=np.int64)
    n, e = int(lengths.sum()), len(episode_indices)
    out = {
        "observations": np.empty((n, obs_dim), np.float32),
        "actions": np.empty((n, act_dim), np.float32),
        "next_observations": np.empty((n, obs_dim), np.float32),
        "rewards": np.empty(n, np.float32),
        "terminations": np.empty(n, bool),
        "truncations": np.empty(n, bool),
        "episode_ids": np.repeat(np.arange(e, dtype=np.int64), lengths),
        "initial_observations": np.empty((e, obs_dim), np.float32),
    }
    start = 0
    for i, episode in enumerate(dataset.iterate_episodes(episode_indices)):
        steps = len(episode.actions)
        obs = np.asarray(episode.observations, dtype=np.float32).reshape(-1, obs_dim)
        if len(obs) != steps + 1:
            raise DataError(
                f"Episode {episode.id} of '{dataset.id}' has {len(obs)} observations for {steps} actions; Minari episodes "
                f"must hold N+1 observations (the last one after the final step). Re-create the dataset with Minari's writer."
            )
        end = start + steps
        out["observations"][start:end] = obs[:-1]
        out["next_observations"][start:end] = obs[1:]
        out["actions"][start:end] = np.asarray(episode.actions, dtype=np.float32).reshape(steps, act_dim)
        out["rewards"][start:end] = episode.rewards
        out["terminations"][start:end] = episode.terminations
        out["truncations"][start:end] = episode.truncations
        out["initial_observations"][i] = obs[0]
        start = end
    return out


def minari_transitions(
    dataset: str | MinariDataset,
    episode_indices: Sequence[int] | np.ndarray | None = None,
    source: int = SOURCE_UNKNOWN,
    use_cache: bool = True,
) -> Transitions:
    """Flatten a Minari dataset (or a subset of its episodes) into transitions.

    ``next_observations`` come from ``observations[1:]`` of each episode; terminations and truncations are kept
    apart. The flattened arrays are cached on disk, keyed by dataset id, data files and episode selection, so
    a second load skips the hdf5 reads.

    :param dataset: a local Minari dataset id, or an opened ``MinariDataset``
    :param episode_indices: which episodes to take, in that order (default: all, in file order)
    :param source: the ``source`` label given to every transition (diagnostics only)
    :param use_cache: read and write the on-disk cache
    :return: the transitions, (N, obs_dim) observations
    """
    if isinstance(dataset, str):
        dataset = load_minari_dataset(dataset)
    available = np.asarray(dataset.episode_indices)
    indices = available if episode_indices is None else np.asarray(episode_indices, dtype=np.int64)
    if len(indices) == 0:
        raise DataError(f"No episodes selected from '{dataset.id}': pass at least one episode index.")
    missing = np.setdiff1d(indices, available)
    if len(missing):
        raise DataError(
            f"Dataset '{dataset.id}' has no episodes {missing[:5].tolist()} (it holds {len(available)} episodes, "
            f"ids {int(available.min())}..{int(available.max())})."
        )
    path = cache_dir() / f"{_cache_key(dataset, indices)}.npz"
    arrays: dict[str, np.ndarray] | None = None
    if use_cache and path.exists():
        try:
            with np.load(path) as cached:
                arrays = {k: cached[k] for k in cached.files}
        except (OSError, ValueError, EOFError):
            arrays = None  # a damaged cache file is rebuilt below
    if arrays is None:
        arrays = _flatten(dataset, indices)
        if use_cache:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
            np.savez(tmp, **cast(dict[str, Any], arrays))
            os.replace(tmp, path)  # atomic: a reader never sees half a file
    return Transitions(**arrays, source=np.full(len(arrays["actions"]), source, dtype=np.int8))
