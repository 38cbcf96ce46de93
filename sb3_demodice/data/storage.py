"""Local Minari datasets: where they live, their ids, an atomic writer, and the env check every writer and task uses."""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from sb3_demodice.data.minari import minari_transitions
from sb3_demodice.data.transitions import DataError
from sb3_demodice.files import process_alive

if TYPE_CHECKING:
    from minari import MinariDataset
    from minari.data_collector import EpisodeBuffer


def datasets_root() -> Path:
    """The local Minari datasets folder (``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``)."""
    from minari.storage.datasets_root_dir import get_dataset_path

    try:
        return Path(get_dataset_path())  # Minari creates it
    except OSError as err:
        raise DataError(
            f"Can not write to the Minari datasets folder (MINARI_DATASETS_PATH) {err.filename} ({err.strerror or err}): "
            "choose a writable folder."
        ) from None


def dataset_exists(dataset_id: str) -> bool:
    """Whether a complete dataset with this id is stored locally."""
    return (datasets_root() / dataset_id / "data").is_dir()


@contextlib.contextmanager
def _datasets_path(path: Path) -> Iterator[None]:
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


#: The package's home, the ``code_permalink`` of the datasets it writes (with the version appended).
PACKAGE_URL = "https://pypi.org/project/sb3-demodice/"
#: The ``author`` of the datasets the package writes.
AUTHOR = "sb3-demodice developers"


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (``flock``) for the block; released when the process dies, so never stale."""
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _remove_leftovers(root: Path) -> None:
    """Delete the ``.tmp-<pid>-*`` and ``.old-<pid>-*`` folders of writers that are gone (killed mid-write)."""
    for folder in [*root.glob(".tmp-*"), *root.glob(".old-*")]:
        parts = folder.name.split("-")  # [".tmp", pid, hex]; older writers named no pid
        if not (len(parts) == 3 and parts[1].isdigit() and process_alive(int(parts[1]))):
            shutil.rmtree(folder, ignore_errors=True)


def write_dataset(
    dataset_id: str,
    episodes: list[EpisodeBuffer],
    env_id: str,
    ref_min_score: float | None = None,
    ref_max_score: float | None = None,
    force: bool = False,
    metadata: dict[str, Any] | None = None,
    **kwargs: Any,
) -> MinariDataset:
    """Store episodes as a Minari dataset with Minari's own writer, atomically.

    The dataset is written under a hidden temporary folder of the datasets root and renamed into place only when
    complete, so an interrupted or failed write (disk full, Ctrl-C) leaves no half-written dataset; concurrent
    writers of one id take turns at the swap and the reopen, and the temporary folders of killed writers are removed.

    :param dataset_id: e.g. ``"sb3demodice/pendulum/expert-v0"``
    :param episodes: from :func:`~sb3_demodice.data.rollouts.rollout_episodes`
    :param env_id: the gymnasium id the episodes were recorded in
    :param ref_min_score: the random policy's mean return (for normalized scores)
    :param ref_max_score: the expert's mean return
    :param force: replace an existing dataset of the same id
    :param metadata: extra JSON-serialisable keys stored in the dataset's metadata (provenance)
    :param kwargs: passed to ``minari.create_dataset_from_buffers`` (``algorithm_name``, ``description``, ...);
        ``author``, ``code_permalink`` (:data:`PACKAGE_URL` and the version) and ``eval_env`` (``env_id``) have defaults
    """
    import importlib.metadata

    import minari

    with contextlib.suppress(importlib.metadata.PackageNotFoundError):
        kwargs.setdefault("code_permalink", f"{PACKAGE_URL}{importlib.metadata.version('sb3-demodice')}/")
    kwargs.setdefault("code_permalink", PACKAGE_URL)
    kwargs.setdefault("author", AUTHOR)
    kwargs.setdefault("eval_env", env_id)

    root = datasets_root()
    final = root / dataset_id
    if final.exists() and not force:
        raise DataError(f"Dataset '{dataset_id}' already exists at {final}: pass force=True (--force) to replace it.")
    if not episodes:
        raise DataError(f"No episodes to write for '{dataset_id}'.")
    _remove_leftovers(root)
    tmp_root = root / f".tmp-{os.getpid()}-{uuid.uuid4().hex}"
    try:
        with _datasets_path(tmp_root):
            dataset = minari.create_dataset_from_buffers(
                dataset_id, episodes, env=env_id, ref_min_score=ref_min_score, ref_max_score=ref_max_score, **kwargs
            )
            if metadata:
                dataset.storage.update_metadata(metadata)
        namespace = minari.dataset.minari_dataset.parse_dataset_id(dataset_id)[0]
        trash = root / f".old-{os.getpid()}-{uuid.uuid4().hex}"
        with _locked(root / ".write.lock"):  # writers of one id take turns to swap: none finds the other's half-swap
            if namespace is not None and namespace not in minari.namespace.list_local_namespaces():
                minari.namespace.create_namespace(namespace)
            final.parent.mkdir(parents=True, exist_ok=True)
            if final.exists():
                final.rename(trash)
            (tmp_root / dataset_id).rename(final)
            # opened inside the turn: a writer of the same id could otherwise swap ``final`` out between the rename and the
            # open, and the open would find no folder
            dataset = minari.load_dataset(dataset_id)
        shutil.rmtree(trash, ignore_errors=True)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    return dataset


def check_namespace(namespace: str) -> None:
    """Refuse a dataset namespace that is not a plain name (a path, ``..``, spaces): it would write elsewhere."""
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", namespace):
        raise DataError(
            f"--namespace {namespace!r} is not a plain name: use letters, digits, '-' and '_' (e.g. 'sb3demodice')."
        )


def check_writable(folder: Path, what: str) -> None:
    """Create ``folder`` if needed and write a probe file in it, or raise :class:`DataError` before any work is done."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-check-"):
            pass
    except OSError as err:
        raise DataError(f"Can not write to {what} {folder} ({err.strerror or err}): choose a writable folder.") from None


def env_name(env_id: str) -> str:
    """The env part of Minari dataset ids, as Minari names it: ``"InvertedPendulum-v5"`` -> ``"invertedpendulum"``."""
    return env_id.split("/")[-1].split("-v")[0].lower()


def dataset_id(env_id: str, kind: str, namespace: str = "sb3demodice") -> str:
    """The local dataset id of one kind: ``dataset_id("Hopper-v5", "expert")`` -> ``"sb3demodice/hopper/expert-v0"``."""
    return f"{namespace}/{env_name(env_id)}/{kind}-v0"


def check_env(env_id: str) -> gym.Env:
    """Make the env, or raise :class:`DataError` for an unknown id or a non-Box action space."""
    try:
        env = gym.make(env_id)
    except gym.error.DependencyNotInstalled as err:
        raise DataError(
            f"'{env_id}' needs a package that is not installed ({err}); for the Box2D envs install "
            "sb3-demodice's extra: pip install 'sb3-demodice[box2d]'."
        ) from None
    except gym.error.Error as err:
        raise DataError(f"Unknown gymnasium env '{env_id}' ({err}); pass a registered id such as 'Pendulum-v1'.") from None
    if not isinstance(env.action_space, gym.spaces.Box):
        raise DataError(f"'{env_id}' has {env.action_space} actions; sb3-demodice needs a continuous (Box) action space.")
    return env


def stored_returns(dataset_id: str) -> np.ndarray:
    """(E,) undiscounted return of each episode of a local dataset."""
    data = minari_transitions(dataset_id)
    return np.bincount(data.episode_ids, weights=data.rewards)
