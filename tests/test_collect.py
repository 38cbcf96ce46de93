"""``collect``: real Minari datasets written locally, reused unless forced, never left half-written."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC

from sb3_demodice.cli import main
from sb3_demodice.data.collect import REFERENCE_RETURNS, check_expert, collect, expert_gate, reference_return
from sb3_demodice.data.experts import RecordedEpisode, TransitionRecorder, save_checkpoint, train_expert
from sb3_demodice.data.minari import minari_transitions
from sb3_demodice.data.rollouts import episode_returns, model_policy, rollout_batched, rollout_episodes, scripted_policy
from sb3_demodice.data.scripted import pendulum_swing_up
from sb3_demodice.data.storage import check_env, dataset_exists, dataset_id, datasets_root, env_name, write_dataset
from sb3_demodice.data.transitions import DataError

TINY = {"n_expert": 3, "n_random": 4, "n_medium": 2, "progress_bar": False}


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """The CLI trains a 300-step SAC 'expert' on Pendulum-v1 and writes all four datasets (namespace tcli)."""
    work_dir = tmp_path_factory.mktemp("sac")
    argv = ["collect", "Pendulum-v1", "--expert", "sac", "-n", "300", "--n-expert", "2", "--n-random", "3", "--n-medium", "2"]
    argv += ["--namespace", "tcli", "--work-dir", str(work_dir), "--accept-weak-expert", "--no-progress-bar"]
    return {"rc": main(argv), "work_dir": work_dir, "argv": argv}


def test_ids_and_env_checks() -> None:
    assert env_name("InvertedPendulum-v5") == "invertedpendulum"
    assert dataset_id("Hopper-v5", "replay") == "sb3demodice/hopper/replay-v0"
    with pytest.raises(DataError, match="Unknown gymnasium env"):
        check_env("NoSuchEnv-v0")
    with pytest.raises(DataError, match="continuous"):
        check_env("CartPole-v1")
    with pytest.raises(DataError, match="Unknown gymnasium env"):
        collect("NoSuchEnv-v0")


def test_missing_env_dependency_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    def make(env_id: str, **kwargs: object) -> gym.Env:
        raise gym.error.DependencyNotInstalled("Box2D is not installed")

    monkeypatch.setattr(gym, "make", make)
    with pytest.raises(DataError, match=r"sb3-demodice\[box2d\]"):
        check_env("LunarLanderContinuous-v3")


def test_scripted_lunar_lander_pilot_lands_where_random_crashes() -> None:
    pytest.importorskip("Box2D")
    policy = scripted_policy("LunarLanderContinuous-v3")
    actions = policy(np.zeros((3, 8), dtype=np.float32))
    assert actions.shape == (3, 2) and actions.dtype == np.float32 and np.abs(actions).max() <= 1.0
    pilot = episode_returns(rollout_batched("LunarLanderContinuous-v3", policy, 3, seed=0))
    random = episode_returns(rollout_batched("LunarLanderContinuous-v3", None, 3, seed=0))
    assert pilot.min() > 200 > 0 > random.max()  # gymnasium's reward_threshold is 200
    with pytest.raises(DataError, match="No scripted expert"):
        scripted_policy("Hopper-v5")


def test_rollout_batched_is_rollout_episodes_in_parallel() -> None:
    batched = rollout_batched("Pendulum-v1", scripted_policy("Pendulum-v1"), 5, seed=7, n_envs=3)
    single = rollout_episodes(gym.make("Pendulum-v1"), pendulum_swing_up, 5, seed=7)
    for a, b in zip(batched, single, strict=True):
        assert a.seed == b.seed and len(a.observations) == len(a.actions) + 1 == 201
        np.testing.assert_allclose(a.observations, b.observations, rtol=1e-5)


def test_rollout_batched_sampled_actions_depend_on_the_seed_alone() -> None:
    """SB3's sampled actions draw from torch's global generator: the same rollout after other draws (an expert just
    trained, or loaded) records the same actions, and the caller's generator goes on as if nothing ran."""
    model = SAC("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}, seed=0)
    sampled = model_policy(model, deterministic=False)
    first = rollout_batched("Pendulum-v1", sampled, 2, seed=3, n_envs=2)
    th.manual_seed(123)
    expected_next = th.rand(4)
    th.manual_seed(123)
    again = rollout_batched("Pendulum-v1", sampled, 2, seed=3, n_envs=2)
    np.testing.assert_array_equal(th.rand(4).numpy(), expected_next.numpy())
    other = rollout_batched("Pendulum-v1", sampled, 2, seed=4, n_envs=2)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a.actions, b.actions)
    assert not np.allclose(first[0].actions[:5], other[0].actions[:5])


def test_collect_scripted_reuses_and_force_replaces() -> None:
    report = collect("Pendulum-v1", namespace="tscripted", **TINY)
    assert set(report.datasets) == {"random", "expert", "medium"}  # a scripted expert has no training replay
    assert report.ref_max_score > report.ref_min_score + 500
    expert = minari.load_dataset("tscripted/pendulum/expert-v0")
    meta = expert.storage.metadata
    assert (meta["ref_min_score"], meta["ref_max_score"]) == (report.ref_min_score, report.ref_max_score)
    assert meta["sb3demodice"]["seed"] == 0 and "minari" in meta["sb3demodice"]["versions"]
    assert expert.total_episodes == 3 and expert.env_spec.id == "Pendulum-v1"
    medium_return = report.datasets["medium"].mean_return
    assert report.ref_min_score < medium_return < report.ref_max_score

    again = collect("Pendulum-v1", namespace="tscripted", **TINY)
    assert all(d.reused for d in again.datasets.values())
    assert (again.ref_min_score, again.ref_max_score) == (report.ref_min_score, report.ref_max_score)
    assert again.datasets["expert"].mean_return == pytest.approx(report.datasets["expert"].mean_return)
    forced = collect("Pendulum-v1", namespace="tscripted", force=True, **{**TINY, "n_expert": 5})
    assert not any(d.reused for d in forced.datasets.values())
    assert minari.load_dataset("tscripted/pendulum/expert-v0").total_episodes == 5


def test_cli_sac_writes_replay_of_the_whole_training_run(sac_run: dict[str, object]) -> None:
    assert sac_run["rc"] == 0
    replay = minari.load_dataset("tcli/pendulum/replay-v0")
    assert replay.total_steps == 300
    data = minari_transitions("tcli/pendulum/replay-v0")
    assert data.truncations.sum() == data.n_episodes and not data.terminations.any()  # Pendulum only truncates
    assert "sb3-demodice collect Pendulum-v1" in replay.storage.metadata["sb3demodice"]["command"]
    work_dir = Path(str(sac_run["work_dir"]))
    assert (work_dir / "expert.zip").exists() and not (work_dir / "checkpoint.json").exists()
    assert main([*sac_run["argv"], "--force"]) == 0  # the saved expert is reused, not retrained
    assert minari.load_dataset("tcli/pendulum/replay-v0").total_steps == 300


def test_weak_expert_is_refused_before_writing(sac_run: dict[str, object]) -> None:
    """The gate: a 300-step SAC 'expert' misses Pendulum-v1's reference return; the error says what, and the fixes."""
    argv = ["collect", "Pendulum-v1", "--expert", "sac", "-n", "300", "--work-dir", str(sac_run["work_dir"])]
    argv += ["--namespace", "tweak", "--n-expert", "2", "--n-random", "3", "--n-medium", "2", "--no-progress-bar"]
    with pytest.raises(DataError) as error:
        collect("Pendulum-v1", expert="sac", total_timesteps=300, work_dir=sac_run["work_dir"], namespace="tweak", **TINY)
    message = str(error.value)
    assert "reached a mean return of -1" in message and "below the -200 expected" in message
    assert "sb3-demodice collect Pendulum-v1 -n 600" in message and "--accept-weak-expert" in message
    assert not any(dataset_exists(f"tweak/pendulum/{kind}-v0") for kind in ("random", "expert", "medium", "replay"))
    assert main(argv) == 2
    model = str(Path(str(sac_run["work_dir"])) / "expert.zip")
    with pytest.raises(DataError, match="stronger --expert-model"):
        collect("Pendulum-v1", expert="sac", expert_model=model, namespace="tweak", **TINY)
    assert not any(dataset_exists(f"tweak/pendulum/{kind}-v0") for kind in ("random", "expert", "medium"))


def test_expert_no_better_than_random_is_refused() -> None:
    random = np.array([-1300.0, -1200.0, -1250.0])
    with pytest.raises(DataError, match="not clearly better than random"):
        check_expert("Pendulum-v1", np.array([-1240.0, -1260.0]), random, accept_weak=False)
    check_expert("Pendulum-v1", np.array([-150.0, -160.0]), random, accept_weak=False)


def test_reference_returns_name_their_source() -> None:
    assert reference_return("HalfCheetah-v5")[0] == 5000.0
    assert reference_return("Hopper-v5") == (3800.0, "gymnasium's reward_threshold")  # not listed: the env's own
    assert reference_return("MountainCarContinuous-v0")[0] == 90.0
    assert all(source for _, source in REFERENCE_RETURNS.values())
    expert_gate("InvertedPendulum-v5", np.full(10, 1000.0), "train longer", accept_weak=False)
    with pytest.raises(DataError, match=r"reached a mean return of 900.0 \(10 deterministic episodes\), below the 950"):
        expert_gate("InvertedPendulum-v5", np.full(10, 900.0), "train longer", accept_weak=False)
    expert_gate("InvertedPendulum-v5", np.full(10, 900.0), "train longer", accept_weak=True)  # accepted: a warning


def test_expert_actions_are_sampled_by_default_and_the_metadata_say_so(sac_run: dict[str, object]) -> None:
    """The sampled expert's recorded actions differ from the policy's mean; --expert-actions deterministic are the mean."""
    model = SAC.load(Path(str(sac_run["work_dir"])) / "expert.zip", device="cpu")
    expert = minari_transitions("tcli/pendulum/expert-v0")
    mean_actions = model.predict(expert.observations, deterministic=True)[0]
    assert np.abs(expert.actions - mean_actions).max() > 0.05
    meta = minari.load_dataset("tcli/pendulum/expert-v0").storage.metadata
    assert meta["sb3demodice"]["expert_actions"] == "sampled" and meta["algorithm_name"] == "SB3 SAC (sampled actions)"
    assert "sampled actions of the SB3 SAC expert" in meta["description"]
    evaluation = meta["sb3demodice"]["expert_evaluation"]
    assert set(evaluation) == {"sampled", "deterministic", "episodes", "reference_return"}

    argv = [*sac_run["argv"], "--namespace", "tdet", "--expert-actions", "deterministic"]
    assert main(argv) == 0  # the same trained expert, reused
    deterministic = minari_transitions("tdet/pendulum/expert-v0")
    np.testing.assert_allclose(
        deterministic.actions, model.predict(deterministic.observations, deterministic=True)[0], atol=1e-5
    )
    meta = minari.load_dataset("tdet/pendulum/expert-v0").storage.metadata
    assert meta["sb3demodice"]["expert_actions"] == "deterministic"
    assert meta["algorithm_name"] == "SB3 SAC (deterministic actions)"


def test_every_dataset_carries_minari_metadata(sac_run: dict[str, object]) -> None:
    names = {}
    for kind in ("random", "expert", "medium", "replay"):
        dataset = minari.load_dataset(f"tcli/pendulum/{kind}-v0")
        meta = dataset.storage.metadata
        assert meta["author"] == {"sb3-demodice developers"}
        assert meta["code_permalink"].startswith("https://pypi.org/project/sb3-demodice/")
        assert json.loads(meta["eval_env_spec"])["id"] == "Pendulum-v1"
        assert meta["ref_min_score"] < meta["ref_max_score"]
        assert meta["description"].startswith(f"Pendulum-v1 {kind} data: ")
        names[kind] = meta["algorithm_name"]
    assert names["random"] == "uniform random policy" and names["replay"] == "SB3 SAC training run"
    assert "scripted" not in " ".join(names.values())
    assert names["medium"].startswith("SB3 SAC ") and names["medium"].endswith("(sampled actions)")


def test_recording_splits_terminations_and_resumes(tmp_path: Path) -> None:
    """InvertedPendulum terminates: the recording keeps N+1 observations per episode and resumes from a checkpoint."""
    model = SAC("MlpPolicy", "InvertedPendulum-v5", learning_starts=1000, buffer_size=400, seed=0, device="cpu")
    recorder = TransitionRecorder()
    model.learn(150, callback=recorder)
    save_checkpoint(model, tmp_path, recorder)  # as if the run had been interrupted at step 150
    trained = train_expert("InvertedPendulum-v5", "sac", 300, tmp_path, 0, {}, checkpoint_freq=100, progress_bar=False)
    assert trained.model.num_timesteps == 300
    assert sum(len(ep.actions) for ep in trained.recording) == 300
    assert all(len(ep.observations) == len(ep.actions) + 1 for ep in trained.recording)
    assert sum(ep.terminated for ep in trained.recording) >= len(trained.recording) - 2  # random actions fall fast
    assert [p.name for p in trained.snapshots][-1] == "step_300.zip"


def test_recording_loads_each_array_once(tmp_path: Path) -> None:
    """Episodes of a loaded recording are views of one array per field, not each of a fresh copy of the whole file
    (a 200k-step recording of 4000 episodes once took 20 GB that way)."""
    recorder = TransitionRecorder()
    for i in range(30):
        recorder.episodes.append(
            RecordedEpisode([np.full(3, i, np.float32)] * 3, [np.zeros(1, np.float32)] * 2, [1.0, 2.0], bool(i % 2))
        )
    recorder.save(tmp_path / "rec.npz")
    loaded = TransitionRecorder.load(tmp_path / "rec.npz")

    def root(array: np.ndarray) -> np.ndarray:
        while array.base is not None and isinstance(array.base, np.ndarray):
            array = array.base
        return array

    assert len({id(root(ep.observations[0])) for ep in loaded}) == 1
    assert [ep.observations[1][0] for ep in loaded] == list(range(30)) and loaded[1].terminated and not loaded[0].terminated


def test_longer_budget_trains_the_finished_expert_on(tmp_path: Path) -> None:
    """A finished expert asked for more steps goes on from its own weights, with its replay refilled from the recording."""
    first = train_expert("Pendulum-v1", "sac", 300, tmp_path, 0, {"learning_starts": 100}, 1000, progress_bar=False)
    recorded = TransitionRecorder.load(tmp_path / "recording.npz")
    trained = train_expert("Pendulum-v1", "sac", 500, tmp_path, 0, {"learning_starts": 100}, 250, progress_bar=False)
    assert trained.model.num_timesteps == 500 and trained.seconds > 0
    assert trained.model.replay_buffer.buffer_size == 500 and trained.model.replay_buffer.full
    buffer_obs = trained.model.replay_buffer.observations[:, 0]
    np.testing.assert_array_equal(buffer_obs[:300], np.concatenate([ep.observations[:-1] for ep in recorded]))
    assert sum(len(ep.actions) for ep in trained.recording) == 500
    np.testing.assert_array_equal(trained.recording[0].actions, recorded[0].actions)  # the first 300 steps are kept
    assert [p.name for p in trained.snapshots] == ["step_300.zip", "step_500.zip"]  # no extra snapshot at step 301
    assert first.model.num_timesteps == 300
    assert train_expert("Pendulum-v1", "sac", 400, tmp_path, 0, {}, 1000, progress_bar=False).seconds == 0.0  # reused


def test_interrupted_write_leaves_no_dataset(monkeypatch: pytest.MonkeyPatch) -> None:
    from minari.dataset.minari_storage import MinariStorage

    for storage in MinariStorage.__subclasses__():  # hdf5 and arrow: whichever the writer picks fails midway

        def disk_full(self: MinariStorage, episodes: list, real_update=storage.update_episodes) -> None:
            real_update(self, episodes[:1])
            raise OSError(28, "No space left on device")

        monkeypatch.setattr(storage, "update_episodes", disk_full)
    episodes = rollout_episodes(gym.make("Pendulum-v1"), None, 3, seed=0)
    with pytest.raises(OSError, match="No space left"):
        write_dataset("tfull/pendulum/expert-v0", episodes, "Pendulum-v1")
    assert not dataset_exists("tfull/pendulum/expert-v0")
    assert "tfull/pendulum/expert-v0" not in minari.list_local_datasets()
    assert not list(datasets_root().glob(".tmp-*"))


def test_rollouts_report_progress_when_asked(capsys) -> None:
    from sb3_demodice.data.rollouts import rollout_batched

    rollout_batched("Pendulum-v1", None, 3, seed=0, n_envs=2)
    assert capsys.readouterr().err == ""
    rollout_batched("Pendulum-v1", None, 3, seed=0, n_envs=2, progress="random episodes")
    err = capsys.readouterr().err
    assert "random episodes" in err and "3/3" in err and "steps=600" in err
