"""The paper's tasks from real local Minari datasets, the embedded Pendulum data and the normalized score."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from sb3_demodice.data import embedded
from sb3_demodice.data.collect import collect
from sb3_demodice.data.minari import minari_transitions
from sb3_demodice.data.rollouts import rollout_episodes
from sb3_demodice.data.storage import write_dataset
from sb3_demodice.data.tasks import D4RL_REF_SCORES, TASKS, make_task, normalized_score, reference_scores
from sb3_demodice.data.transitions import SOURCE_EXPERT, SOURCE_NON_EXPERT, DataError, Transitions

SMALL = {"n_imperfect_expert": 4, "n_non_expert": 3}


@pytest.fixture(scope="module")
def suite() -> str:
    """A small local suite (namespace ttask): 8 expert, 10 random, 10 medium and 6 replay-like Pendulum episodes."""
    collect("Pendulum-v1", namespace="ttask", n_expert=8, n_random=10, n_medium=10, progress_bar=False)
    # a scripted expert has no training run: stand in a replay dataset of random episodes
    write_dataset("ttask/pendulum/replay-v0", rollout_episodes(gym.make("Pendulum-v1"), None, 6, seed=5), "Pendulum-v1")
    return "ttask"


def _rows(data: Transitions) -> set[bytes]:
    return {row.tobytes() for row in np.concatenate([data.observations, data.actions], axis=1)}


@pytest.mark.parametrize("name", ["M1", "I2"])
def test_task_round_trip_is_disjoint_and_labelled(suite: str, name: str) -> None:
    expert_data, imperfect_data = make_task(name, "Pendulum-v1", seed=3, n_expert=2, namespace=suite, **SMALL)
    assert expert_data.n_episodes == 2 and len(expert_data) == 400
    assert imperfect_data.n_episodes == 4 + 3 and len(imperfect_data) == 7 * 200
    assert (expert_data.source == SOURCE_EXPERT).all()
    assert (imperfect_data.source == SOURCE_EXPERT).sum() == 800 and (imperfect_data.source == SOURCE_NON_EXPERT).sum() == 600
    assert not _rows(expert_data) & _rows(imperfect_data)  # D^E and the expert part of D^I share no transition


def test_file_order_without_seed_and_seeds_differ(suite: str) -> None:
    expert_data, _ = make_task("M1", "Pendulum-v1", seed=None, namespace=suite, **SMALL)
    first = minari_transitions(f"{suite}/pendulum/expert-v0", [0])
    np.testing.assert_array_equal(expert_data.observations, first.observations)
    a, _ = make_task("M1", "Pendulum-v1", seed=0, namespace=suite, **SMALL)
    b, _ = make_task("M1", "Pendulum-v1", seed=1, namespace=suite, **SMALL)
    c, _ = make_task("M1", "Pendulum-v1", seed=1, namespace=suite, **SMALL)
    assert not np.array_equal(a.observations, b.observations) and np.array_equal(b.observations, c.observations)


def test_replay_task_and_fraction_mixtures(suite: str) -> None:
    expert_data, imperfect_data = make_task("RB", "Pendulum-v1", namespace=suite)
    assert expert_data.n_episodes == 1 and imperfect_data.n_episodes == 6  # the whole replay, no expert episodes
    assert (imperfect_data.source == SOURCE_NON_EXPERT).all()
    _, mixed = make_task("M3", "Pendulum-v1", namespace=suite, n_imperfect_expert=2, non_expert_fraction=0.75)
    assert (mixed.source == SOURCE_NON_EXPERT).mean() == pytest.approx(0.75)
    with pytest.raises(DataError, match="transitions"):
        make_task("M3", "Pendulum-v1", namespace=suite, n_imperfect_expert=4, non_expert_fraction=0.9)


def test_dataset_ids_are_parameters(pendulum_datasets: dict[str, str]) -> None:
    """Works on any Minari ids (e.g. mujoco/hopper/expert-v0 + random-v0 once downloaded), no env id needed."""
    expert_data, imperfect_data = make_task(
        "M2",
        expert_dataset=pendulum_datasets["expert"],
        random_dataset=pendulum_datasets["random"],
        n_imperfect_expert=11,
        n_non_expert=30,
    )
    assert expert_data.n_episodes == 1 and imperfect_data.n_episodes == 11 + 30  # 12 expert episodes: 1 + 11
    with pytest.raises(DataError, match="12 episodes, 31 are needed: ask for fewer") as error, pytest.warns(UserWarning):
        make_task("M2", expert_dataset=pendulum_datasets["expert"], random_dataset=pendulum_datasets["random"])  # 30:30
    assert "collect" not in str(error.value)  # a dataset given by id is not collect's to regenerate


@pytest.fixture(scope="module")
def official_ids(minari_root: Path) -> dict[str, str]:
    """Stand-ins of Minari's mujoco/halfcheetah/expert-v0 and random-v0 under their official ids, 1000 episodes each
    (1M steps of 1000-step episodes), with 2-step episodes so they are cheap to write."""
    from minari.data_collector import EpisodeBuffer

    env = gym.make("HalfCheetah-v5")
    ids = {"expert": "mujoco/halfcheetah/expert-v0", "random": "mujoco/halfcheetah/random-v0"}
    for kind, dataset in ids.items():
        rng = np.random.default_rng(len(kind))
        episodes = [
            EpisodeBuffer(
                id=i,
                observations=rng.normal(size=(3, 17)),
                actions=rng.uniform(-1, 1, size=(2, 6)).astype(np.float32),
                rewards=[1.0 if kind == "expert" else 0.0] * 2,
                terminations=[False, False],
                truncations=[False, True],
                infos={},
            )
            for i in range(1000)
        ]
        write_dataset(dataset, episodes, env.spec.id, -280.0, 10656.0)
    return ids


def test_remote_ids_build_m1_to_m3_keeping_the_paper_ratio(official_ids: dict[str, str]) -> None:
    """Minari's own ids, no env id: M1 and M2 take the paper's counts; M3 asks for 1600 of the 1000 random episodes,
    so D^I keeps the paper's 400:1600 with 250 expert and 1000 random episodes, and says so."""
    datasets = {"expert_dataset": official_ids["expert"], "random_dataset": official_ids["random"]}
    for name, n_random in (("M1", 100), ("M2", 400)):
        expert_data, imperfect_data = make_task(name, **datasets)
        assert expert_data.n_episodes == 1 and (expert_data.rewards == 1.0).all()
        assert len(imperfect_data) == 2 * (400 + n_random) and (imperfect_data.source == SOURCE_EXPERT).sum() == 2 * 400
    with pytest.warns(UserWarning, match=r"random-v0 holds 1000 episodes, fewer than the 1600 task M3 takes: .*ratio"):
        expert_data, imperfect_data = make_task("M3", **datasets)
    assert (imperfect_data.source == SOURCE_EXPERT).sum() == 2 * 250
    assert (imperfect_data.source == SOURCE_NON_EXPERT).sum() == 2 * 1000
    assert (imperfect_data.rewards[imperfect_data.source == SOURCE_NON_EXPERT] == 0.0).all()
    assert reference_scores(official_ids["expert"]) == (-280.0, 10656.0)


def test_clear_errors(suite: str) -> None:
    with pytest.raises(DataError, match="Unknown task 'M4'"):
        make_task("M4", "Pendulum-v1")
    with pytest.raises(DataError, match="Unknown gymnasium env"):
        make_task("M1", "NoSuchEnv-v3")
    with pytest.raises(DataError, match="continuous"):
        make_task("M1", "CartPole-v1")
    with pytest.raises(DataError, match=r"minari download mujoco/hopper/expert-v0.*sb3-demodice collect"):
        make_task("M1", expert_dataset="mujoco/hopper/expert-v0", random_dataset="mujoco/hopper/simple-v0")
    with pytest.raises(DataError, match="sb3-demodice collect"):
        make_task("M1", "Reacher-v5", namespace="nowhere")
    with pytest.raises(DataError, match="10 episodes, 11 are needed"):
        make_task("I3", "Pendulum-v1", namespace=suite, n_imperfect_expert=4, n_non_expert=11)
    with pytest.warns(UserWarning, match="holds 10 episodes, fewer than the 1600 task I3 takes: D\\^I takes all 10"):
        _, imperfect_data = make_task("I3", "Pendulum-v1", namespace=suite, n_imperfect_expert=4)
    assert (imperfect_data.source == SOURCE_NON_EXPERT).sum() == 10 * 200
    with pytest.raises(DataError, match="empty D\\^I"):
        make_task("RB", "Pendulum-v1", namespace=suite, n_non_expert=0)
    assert set(TASKS) == {"M1", "M2", "M3", "I1", "I2", "I3", "RB"}


def test_clean_task_without_non_expert_episodes(suite: str) -> None:
    """n_non_expert=0 gives a D^I of expert episodes only (a clean control for any algorithm)."""
    expert_data, imperfect_data = make_task("M1", "Pendulum-v1", seed=0, namespace=suite, n_imperfect_expert=4, n_non_expert=0)
    assert imperfect_data.n_episodes == 4 and (imperfect_data.source == SOURCE_EXPERT).all()
    assert expert_data.n_episodes == 1


def test_normalized_score(suite: str) -> None:
    for name, (low, high) in D4RL_REF_SCORES.items():
        env_id = {"halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5"}.get(name, f"{name.capitalize()}-v5")
        np.testing.assert_allclose(normalized_score(env_id, [low, high, (low + high) / 2]), [0.0, 100.0, 50.0])
    assert normalized_score("Hopper-v5", 3234.3) == pytest.approx(100.0)
    low, high = reference_scores(f"{suite}/pendulum/medium-v0")
    assert low < -800 and high > -300  # random and scripted expert means of the suite
    assert normalized_score(f"{suite}/pendulum/expert-v0", high) == pytest.approx(100.0)
    with pytest.raises(DataError, match="ref_min_score"):
        reference_scores(f"{suite}/pendulum/replay-v0")  # written without reference scores
    with pytest.raises(DataError, match="No reference returns for 'Swimmer-v5'.*embedded=True"):
        normalized_score("Swimmer-v5", 0.0)


def test_reference_source_is_explicit(suite: str) -> None:
    """Local and embedded references are other rollouts: each is used only when asked for, never as a fallback."""
    local = reference_scores("Pendulum-v1", namespace=suite)
    embedded_refs = reference_scores("Pendulum-v1", embedded=True)
    assert local == reference_scores(f"{suite}/pendulum/expert-v0")
    assert embedded_refs != local
    assert normalized_score("Pendulum-v1", embedded_refs[1], embedded=True) == pytest.approx(100.0)
    with pytest.raises(DataError, match="sb3-demodice collect Pendulum-v1"):
        reference_scores("Pendulum-v1", namespace="nowhere")


def test_embedded_pendulum_m3() -> None:
    """The shipped data: the paper's M3 at a quarter of the counts, no Minari dataset needed."""
    expert_data, imperfect_data = make_task("M3", "Pendulum-v1", embedded=True)
    assert expert_data.n_episodes == 1 and imperfect_data.n_episodes == 100 + 400
    assert (imperfect_data.source == SOURCE_NON_EXPERT).sum() == 400 * 200
    low, high = reference_scores("Pendulum-v1", embedded=True)
    assert low < -1000 and high > -200


def test_export_round_trip(suite: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    embedded.export_datasets([f"{suite}/pendulum/expert-v0"], tmp_path / "pendulum")
    monkeypatch.setattr(embedded, "EMBEDDED_DIR", tmp_path)
    loaded = embedded.load_embedded("pendulum", "expert")
    stored = minari_transitions(f"{suite}/pendulum/expert-v0")
    for field in ("observations", "actions", "next_observations", "rewards", "episode_ids", "initial_observations"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(stored, field))
    assert (
        embedded.embedded_metadata("pendulum", "expert")["ref_max_score"] == reference_scores(f"{suite}/pendulum/expert-v0")[1]
    )
