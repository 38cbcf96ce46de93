"""No bad input passes silently: absurd or non-finite values, inconsistent arrays, damaged caches and files."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sb3_demodice import BC
from sb3_demodice.data.loader import from_arrays, load_transitions
from sb3_demodice.data.transitions import DataError, observation_statistics


def arrays(n: int = 20, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 3))
    return {"observations": obs, "actions": rng.uniform(-2, 2, (n, 1)), "next_observations": obs + 0.1}


def test_one_huge_observation_in_the_imperfect_data_is_refused_with_its_row() -> None:
    imperfect = arrays(50, seed=1)
    imperfect["observations"][37, 1] = 1e20
    with pytest.raises(DataError, match=r"imperfect_data: 'observations' holds values beyond \+-1e\+10 .*first row 37"):
        BC("MlpPolicy", "Pendulum-v1", arrays(), imperfect)


def test_statistics_are_float64_and_need_no_concatenated_copy() -> None:
    rng = np.random.default_rng(0)
    parts = [
        rng.normal(1e4, 1e-2, size=(70_000, 2)).astype(np.float32),
        rng.normal(1e4, 1e-2, size=(30, 2)).astype(np.float32),
    ]
    mean, std = observation_statistics(parts, chunk=4096)
    joined = np.concatenate(parts).astype(np.float64)
    np.testing.assert_allclose(mean, joined.mean(axis=0), rtol=1e-7)
    np.testing.assert_allclose(std, joined.std(axis=0), rtol=1e-4)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_rewards_are_refused(value: float) -> None:
    data = arrays()
    data["rewards"] = np.zeros(20)
    data["rewards"][4] = value
    with pytest.raises(DataError, match="'rewards' holds NaN/inf values in 1 rows .first row 4"):
        from_arrays(data)


def test_inconsistent_arrays_are_refused() -> None:
    with pytest.raises(DataError, match="'terminations' has 23 rows but 'observations' has 20"):
        from_arrays({**arrays(), "terminations": np.zeros(23, bool)})
    with pytest.raises(DataError, match="'initial_observations' has 7 rows but the data hold 1 episodes"):
        from_arrays({**arrays(), "terminations": np.zeros(20, bool), "initial_observations": np.zeros((7, 3))})
    assert from_arrays({**arrays(), "initial_observations": np.zeros((7, 3))}).n_episodes == 7  # samples of p0
    trajectories = [
        SimpleNamespace(obs=np.zeros((4, 3)), acts=np.zeros((3, 1))),
        SimpleNamespace(obs=np.zeros((1, 3)), acts=np.zeros((0, 1))),
    ]
    with pytest.raises(DataError, match="Trajectory 1 has no steps"):
        load_transitions(trajectories)


def test_an_npz_path_without_its_suffix_is_not_taken_for_a_minari_id(tmp_path: Path) -> None:
    np.savez(tmp_path / "data.npz", **arrays())
    with pytest.raises(DataError, match=r"names a file: pass an array dataset with its suffix \('.*data.npz'"):
        load_transitions(str(tmp_path / "data"))
    assert len(load_transitions(str(tmp_path / "data.npz"))) == 20


# ---------------------------------------------------------------- cache and Minari files


@pytest.fixture
def small_dataset(request: pytest.FixtureRequest) -> str:
    """A fresh 3-episode Pendulum-v1 Minari dataset of its own id, written by Minari's writer."""
    import gymnasium as gym

    from sb3_demodice.data.rollouts import rollout_episodes
    from sb3_demodice.data.storage import write_dataset

    dataset_id = f"tbad/pendulum/{request.node.name.replace('_', '')[:40]}-v0"
    write_dataset(dataset_id, rollout_episodes(gym.make("Pendulum-v1"), None, 3, seed=0), "Pendulum-v1", force=True)
    return dataset_id


def cache_file(dataset_id: str) -> Path:
    from sb3_demodice.data import minari as minari_data

    dataset = minari_data.load_minari_dataset(dataset_id)
    return minari_data.cache_dir() / f"{minari_data._cache_key(dataset, np.asarray(dataset.episode_indices))}.npz"


def test_a_damaged_cache_is_rebuilt_and_named(small_dataset: str) -> None:
    from sb3_demodice.data.minari import minari_transitions

    good = minari_transitions(small_dataset)
    path = cache_file(small_dataset)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # truncated
    with pytest.warns(UserWarning, match=f"cache file {path} is damaged"):
        assert minari_transitions(small_dataset).fingerprint() == good.fingerprint()
    other = arrays()  # a valid npz, of other content
    np.savez(path, **other)
    with pytest.warns(UserWarning, match="content check does not match"):
        assert minari_transitions(small_dataset).fingerprint() == good.fingerprint()
    assert minari_transitions(small_dataset).fingerprint() == good.fingerprint()  # rebuilt: read without a warning


def test_an_unwritable_cache_does_not_stop_a_load(small_dataset: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_demodice.data.minari import minari_transitions

    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("SB3_DEMODICE_CACHE", str(blocker / "cache"))
    with pytest.warns(UserWarning, match="Could not write the cache"):
        assert len(minari_transitions(small_dataset)) == 600


def test_stale_temporary_cache_files_are_removed(small_dataset: str) -> None:
    from sb3_demodice.data.minari import cache_dir, minari_transitions

    cache_dir().mkdir(parents=True, exist_ok=True)
    stale = cache_dir() / "0123abcd.999999999.tmp.npz"  # no such process
    stale.write_bytes(b"half a file")
    minari_transitions(small_dataset, [0, 2])  # a new key: the cache is written
    assert not stale.exists()


def test_corrupt_minari_files_name_the_dataset_the_file_and_the_fix(small_dataset: str) -> None:
    import json

    from sb3_demodice.data.minari import minari_transitions
    from sb3_demodice.data.storage import datasets_root

    folder = datasets_root() / small_dataset / "data"
    metadata = json.loads((folder / "metadata.json").read_text())
    space = json.loads(metadata["observation_space"])
    metadata["observation_space"] = json.dumps({**space, "shape": [4], "low": [-1.0] * 4, "high": [1.0] * 4})
    (folder / "metadata.json").write_text(json.dumps(metadata))
    with pytest.raises(DataError, match=f"'{small_dataset}' is damaged: .*metadata.json.*observation_space has 4 dim.*Delete"):
        minari_transitions(small_dataset, use_cache=False)
    (folder / "metadata.json").write_text("{garbled")
    with pytest.raises(DataError, match=f"'{small_dataset}' is damaged: .*metadata.json.*JSONDecodeError.*collect"):
        minari_transitions(small_dataset, use_cache=False)


def test_a_truncated_hdf5_file_names_the_dataset_the_file_and_the_fix(small_dataset: str) -> None:
    from sb3_demodice.data.minari import minari_transitions
    from sb3_demodice.data.storage import datasets_root

    hdf5 = datasets_root() / small_dataset / "data" / "main_data.hdf5"
    hdf5.write_bytes(hdf5.read_bytes()[: hdf5.stat().st_size // 2])
    with pytest.raises(DataError, match=f"'{small_dataset}' is damaged: .*main_data.hdf5.*truncated.*Delete"):
        minari_transitions(small_dataset, use_cache=False)


# ---------------------------------------------------------------- collect


def test_collect_into_an_unwritable_root_fails_before_any_work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_demodice.data import collect as collect_module

    def no_work(*args: object, **kwargs: object) -> None:
        raise AssertionError("rollouts ran before the write check")

    monkeypatch.setattr(collect_module, "rollout_batched", no_work)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(blocker / "datasets"))
    with pytest.raises(DataError, match="Can not write to the Minari datasets folder .*a-file/datasets"):
        collect_module.collect("Pendulum-v1", expert="scripted", progress_bar=False)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    with pytest.raises(DataError, match="Can not write to the expert's work dir"):
        collect_module.collect("Pendulum-v1", expert="sac", work_dir=blocker / "work", progress_bar=False)


@pytest.mark.parametrize("namespace", ["../elsewhere", "a/b", "", "with space", "/abs"])
def test_collect_refuses_a_namespace_that_is_not_a_plain_name(namespace: str) -> None:
    from sb3_demodice.data.collect import collect

    with pytest.raises(DataError, match="is not a plain name"):
        collect("Pendulum-v1", expert="scripted", namespace=namespace, progress_bar=False)


# ---------------------------------------------------------------- leftovers and concurrent writers


def test_leftovers_of_killed_dataset_writers_are_removed(small_dataset: str) -> None:
    import gymnasium as gym

    from sb3_demodice.data.rollouts import rollout_episodes
    from sb3_demodice.data.storage import datasets_root, write_dataset

    root = datasets_root()
    stale = [root / ".tmp-999999999-0a1b", root / ".old-999999999-0a1b", root / f".tmp-{'0' * 32}"]
    live = root / f".tmp-{os.getpid()}-0a1b"  # this process: a write in progress
    for folder in [*stale, live]:
        (folder / "data").mkdir(parents=True)
    write_dataset(small_dataset, rollout_episodes(gym.make("Pendulum-v1"), None, 1, seed=1), "Pendulum-v1", force=True)
    assert not any(folder.exists() for folder in stale) and live.is_dir()
    shutil.rmtree(live)


CONCURRENT_WRITER = """
import gymnasium as gym
from sb3_demodice.data.rollouts import rollout_episodes
from sb3_demodice.data.storage import write_dataset
episodes = rollout_episodes(gym.make("Pendulum-v1"), None, 2, seed=0)
for _ in range(4):
    write_dataset("tconc/pendulum/same-v0", episodes, "Pendulum-v1", force=True)
"""


@pytest.mark.slow
def test_concurrent_forced_writes_of_one_id_neither_crash_nor_leak(tmp_path: Path) -> None:
    import subprocess

    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "datasets"), "PYTHONPATH": str(Path(__file__).parents[1])}
    writers = [
        subprocess.Popen([sys.executable, "-c", CONCURRENT_WRITER], env=env, stderr=subprocess.PIPE, text=True)
        for _ in range(3)
    ]
    for writer in writers:
        assert writer.wait(timeout=600) == 0, writer.stderr.read() if writer.stderr else ""
    assert sorted(p.name for p in (tmp_path / "datasets").iterdir() if p.name.startswith(".")) == [".write.lock"]
    assert (tmp_path / "datasets" / "tconc" / "pendulum" / "same-v0" / "data" / "main_data.hdf5").is_file()
