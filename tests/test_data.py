"""The data layer: every source form -> Transitions, Minari N+1 rule, cache, absorbing states, clear errors."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import gymnasium as gym
import minari
import numpy as np
import pytest
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_demodice import DataError, load_transitions
from sb3_demodice.common.buffers import TransitionBuffer
from sb3_demodice.data import minari as minari_data
from sb3_demodice.data.loader import from_arrays
from sb3_demodice.data.transitions import SOURCE_EXPERT, Transitions, add_absorbing_states


def test_minari_next_observations_come_from_the_following_step(pendulum_datasets):
    dataset = minari.load_dataset(pendulum_datasets["random"])
    data = load_transitions(pendulum_datasets["random"], source=SOURCE_EXPERT)
    first = next(dataset.iterate_episodes([0]))
    assert len(data) == dataset.total_steps == 30 * 200
    assert data.n_episodes == 30
    np.testing.assert_array_equal(data.observations[:200], first.observations[:-1])
    np.testing.assert_array_equal(data.next_observations[:200], first.observations[1:])
    np.testing.assert_array_equal(data.initial_observations[0], first.observations[0])
    # Pendulum never terminates: every episode ends in exactly one truncation
    assert data.truncations.sum() == 30 and not data.terminations.any()
    assert (data.source == SOURCE_EXPERT).all()


def test_minari_episode_subset_in_the_order_asked(pendulum_datasets):
    data = load_transitions(pendulum_datasets["expert"], episode_indices=[3, 1])
    dataset = minari.load_dataset(pendulum_datasets["expert"])
    np.testing.assert_array_equal(data.initial_observations[0], dataset[3].observations[0])
    np.testing.assert_array_equal(data.initial_observations[1], dataset[1].observations[0])
    assert np.unique(data.episode_ids).tolist() == [0, 1]


def test_minari_cache_makes_the_second_load_skip_hdf5(pendulum_datasets, monkeypatch):
    first = load_transitions(pendulum_datasets["expert"], episode_indices=[0, 2])

    def fail(*args, **kwargs):
        raise AssertionError("the cache should have been used")

    monkeypatch.setattr(minari_data, "_flatten", fail)
    second = load_transitions(pendulum_datasets["expert"], episode_indices=[0, 2])
    np.testing.assert_array_equal(first.observations, second.observations)
    with pytest.raises(AssertionError, match="cache"):  # another selection is another key
        load_transitions(pendulum_datasets["expert"], episode_indices=[0, 3])


def test_cache_follows_the_override_then_the_datasets_folder(monkeypatch, tmp_path):
    monkeypatch.setenv("SB3_DEMODICE_CACHE", str(tmp_path / "override"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    assert minari_data.cache_dir() == tmp_path / "override"
    monkeypatch.delenv("SB3_DEMODICE_CACHE")
    assert minari_data.cache_dir() == tmp_path / "datasets" / ".sb3-demodice-cache"
    (tmp_path / "datasets" / ".sb3-demodice-cache").mkdir(parents=True)
    assert minari.list_local_datasets() == {}  # hidden: Minari does not take it for a dataset namespace
    monkeypatch.delenv("MINARI_DATASETS_PATH")
    assert minari_data.cache_dir().parts[-2:] == (".cache", "sb3-demodice")


def test_minari_terminations_and_truncations_kept_apart(minari_root):
    from sb3_demodice.data.rollouts import rollout_episodes
    from sb3_demodice.data.storage import write_dataset

    env = gym.make("InvertedPendulum-v5", max_episode_steps=30)
    write_dataset("test/invpend/random-v0", rollout_episodes(env, None, 6, seed=0), "InvertedPendulum-v5")
    data = load_transitions("test/invpend/random-v0")
    ends = data.terminations | data.truncations
    assert data.terminations.any()  # random actions drop the pole
    assert ends.sum() == data.n_episodes == 6
    assert not (data.terminations & data.truncations).any()


def test_minari_n_plus_one_rule_is_checked(pendulum_datasets, monkeypatch):
    dataset = minari.load_dataset(pendulum_datasets["expert"])
    good = next(dataset.iterate_episodes([0]))
    broken = SimpleNamespace(id=0, observations=good.observations[:-1], actions=good.actions, rewards=good.rewards,
                             terminations=good.terminations, truncations=good.truncations)  # fmt: skip
    monkeypatch.setattr(type(dataset), "iterate_episodes", lambda self, idx=None: iter([broken]))
    with pytest.raises(DataError, match="N\\+1 observations"):
        minari_data.minari_transitions(dataset, [0], use_cache=False)


def test_unknown_minari_id_says_how_to_get_it(pendulum_datasets):
    with pytest.raises(DataError, match="minari download mujoco/hopper/expert-v0.*sb3-demodice collect"):
        load_transitions("mujoco/hopper/expert-v0")
    with pytest.raises(DataError, match="no episodes \\[999\\]"):
        load_transitions(pendulum_datasets["expert"], episode_indices=[999])


def _pendulum_replay_buffer(n_steps: int) -> ReplayBuffer:
    env = gym.make("Pendulum-v1", max_episode_steps=50)
    buffer = ReplayBuffer(1000, env.observation_space, env.action_space, handle_timeout_termination=True)
    obs, _ = env.reset(seed=0)
    for _ in range(n_steps):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, next_obs, action, reward, np.array([terminated or truncated]), [{"TimeLimit.truncated": truncated}])
        obs = env.reset()[0] if terminated or truncated else next_obs
    return buffer


def test_replay_buffer_source():
    data = load_transitions(_pendulum_replay_buffer(120))
    assert len(data) == 120
    assert data.truncations.sum() == 2 and not data.terminations.any()
    assert data.n_episodes == 3  # two complete episodes of 50 and one of 20 steps
    np.testing.assert_array_equal(data.next_observations[:49], data.observations[1:50])


def test_imitation_style_trajectories_source():
    rng = np.random.default_rng(0)
    trajs = [
        SimpleNamespace(obs=rng.normal(size=(n + 1, 3)), acts=rng.normal(size=(n, 1)), terminal=t)
        for n, t in ((4, True), (6, False))
    ]
    data = load_transitions(trajs)
    assert len(data) == 10 and data.n_episodes == 2
    assert data.terminations.tolist() == [False] * 3 + [True] + [False] * 6
    assert data.truncations.tolist() == [False] * 9 + [True]
    np.testing.assert_allclose(data.next_observations[4:], trajs[1].obs[1:], rtol=1e-6)


def test_npz_and_dict_sources(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {
        "observations": rng.normal(size=(8, 3)),
        "actions": rng.normal(size=(8, 1)),
        "next_observations": rng.normal(size=(8, 3)),
        "terminations": np.r_[np.zeros(3), 1, np.zeros(4)],
    }
    np.savez(tmp_path / "data.npz", **arrays)
    data = load_transitions(str(tmp_path / "data.npz"))
    assert data.episode_ids.tolist() == [0] * 4 + [1] * 4
    np.testing.assert_allclose(data.initial_observations, arrays["observations"][[0, 4]], rtol=1e-6)
    assert len(load_transitions(arrays)) == 8


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"observations": np.zeros((0, 3)), "actions": np.zeros((0, 1)), "next_observations": np.zeros((0, 3))},
            "no transitions",
        ),
        ({"actions": np.array([[np.nan]] + [[0.0]] * 7)}, "'actions' holds NaN/inf values in 1 rows \\(first row 0"),
        ({"next_observations": np.full((8, 3), np.inf)}, "'next_observations' holds NaN/inf values in 8 rows"),
        ({"actions": np.zeros((7, 1))}, "'actions' has 7 rows"),
    ],
)
def test_bad_arrays_are_named(change, message):
    arrays = {"observations": np.zeros((8, 3)), "actions": np.zeros((8, 1)), "next_observations": np.zeros((8, 3))}
    with pytest.raises(DataError, match=message):
        from_arrays({**arrays, **change})


def test_unsupported_source_and_empty_list():
    with pytest.raises(DataError, match="Can not read a dataset from int"):
        load_transitions(3)
    with pytest.raises(DataError, match="empty"):
        load_transitions([])
    with pytest.raises(DataError, match="lacks \\['next_observations'\\]"):
        load_transitions({"observations": np.zeros((2, 3)), "actions": np.zeros((2, 1))})


def _two_episodes() -> Transitions:
    obs = np.arange(12, dtype=np.float32).reshape(6, 2) + 1
    return from_arrays({"observations": obs, "actions": np.ones((6, 1)), "next_observations": obs + 0.5,
                        "terminations": [0, 0, 1, 0, 0, 0], "truncations": [0, 0, 0, 0, 0, 1]})  # fmt: skip


def test_absorbing_states_follow_every_terminal_transition():
    raw = _two_episodes()
    with pytest.raises(DataError, match="absorbing flag"):
        add_absorbing_states(raw)  # its last column is a feature, not the flag

    def with_flag(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x, np.zeros((len(x), 1), np.float32)], axis=1)

    flagged = replace(raw, observations=with_flag(raw.observations), next_observations=with_flag(raw.next_observations),
                      initial_observations=with_flag(raw.initial_observations))  # fmt: skip
    data = add_absorbing_states(flagged)
    assert data.observations.shape == (7, 3)  # one absorbing -> absorbing step for the one terminal step
    np.testing.assert_array_equal(data.observations[:6, -1], 0)
    np.testing.assert_array_equal(data.next_observations[2], [0, 0, 1])  # the terminal step leads to the absorbing state
    np.testing.assert_array_equal(data.observations[6], [0, 0, 1])
    np.testing.assert_array_equal(data.next_observations[6], [0, 0, 1])
    np.testing.assert_array_equal(data.actions[6], [0])
    np.testing.assert_array_equal(data.next_observations[5], [11.5, 12.5, 0])  # a truncation is not absorbed
    assert not data.terminations.any()
    np.testing.assert_array_equal(data.initial_observations[:, -1], 0)


def test_transition_buffer_samples_on_device_with_the_global_seed():
    import torch as th

    buffer = TransitionBuffer(_two_episodes(), "cpu")
    th.manual_seed(0)
    first = buffer.sample(5)
    th.manual_seed(0)
    second = buffer.sample(5)
    assert first.observations.shape == (5, 2) and first.observations.dtype == th.float32
    assert th.equal(first.observations, second.observations)
    assert buffer.sample_initial(4).shape == (4, 2)


def test_fingerprint_tells_regenerated_data_apart_and_ignores_source_labels(pendulum_datasets):
    data = load_transitions(pendulum_datasets["expert"])
    again = load_transitions(pendulum_datasets["expert"])
    assert len(data.fingerprint()) == 16 and data.fingerprint() == again.fingerprint()
    assert data.with_source(SOURCE_EXPERT).fingerprint() == data.fingerprint()
    again.actions[3, 0] = np.nextafter(again.actions[3, 0], np.float32(np.inf))  # one float's last bit
    assert again.fingerprint() != data.fingerprint()
