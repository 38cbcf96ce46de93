"""The SAC hand-off: the offline actor's actions and score before fine-tuning; learn() runs; what cannot be handed off."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecNormalize

from sb3_demodice import BC, BCND, DemoDICE, load_transitions
from sb3_demodice.finetune import to_sac

SMALL = {"policy_kwargs": {"net_arch": [32]}, "batch_size": 32, "seed": 0}
SAC_SMALL = {"batch_size": 32, "buffer_size": 10_000, "seed": 0}


def score(model, seed: int = 3) -> tuple[float, float]:
    env = make_vec_env("Pendulum-v1")
    env.seed(seed)
    return evaluate_policy(model, env, n_eval_episodes=2, deterministic=True)


@pytest.mark.parametrize(
    ("algo", "kwargs"),
    [(BC, {}), (DemoDICE, {"policy_kwargs": {"net_arch": [32], "state_dependent_std": True}})],
    ids=["BC-log-std-vector", "DemoDICE-absorbing-log-std-head"],
)
def test_sac_acts_as_the_offline_actor(algo, kwargs, pendulum_datasets) -> None:
    model = algo("MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"], **{**SMALL, **kwargs})
    model.learn(100)
    sac = to_sac(model, "Pendulum-v1", **SAC_SMALL)
    obs = (3 * np.random.default_rng(0).normal(size=(500, 3))).astype(np.float32)
    np.testing.assert_array_equal(sac.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    # the exploration noise is the offline actor's too: same pre-tanh mean and log-std
    with th.no_grad():
        obs_t = th.as_tensor(obs)
        sac_mean, sac_log_std, _ = sac.actor.get_action_dist_params(obs_t)
        mean, log_std = model.policy.actor.dist_params(model.policy.net_observation(obs_t))
    th.testing.assert_close(sac_mean, mean, atol=1e-6, rtol=0)
    th.testing.assert_close(sac_log_std, log_std)
    assert score(sac) == score(model)


def test_learn_runs_after_the_hand_off_with_a_warmed_up_critic(pendulum_datasets, tmp_path: Path) -> None:
    model = BC("MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"], **SMALL).learn(100)
    data = load_transitions(pendulum_datasets["random"])
    sac = to_sac(model, "Pendulum-v1", offline_data=data, critic_warmup_steps=20, **SAC_SMALL)
    assert sac.replay_buffer.size() == len(data) and sac.learning_starts == 0
    critic_before = th.cat([p.flatten() for p in sac.critic.parameters()]).clone()
    actor_before = th.cat([p.flatten() for p in sac.actor.parameters()]).clone()
    sac.learn(1000)
    assert sac.num_timesteps == 1000 and sac.replay_buffer.size() == len(data) + 1000
    assert not th.equal(th.cat([p.flatten() for p in sac.actor.parameters()]), actor_before)
    assert not th.equal(th.cat([p.flatten() for p in sac.critic.parameters()]), critic_before)
    # the normaliser is part of the SAC model: a saved and reloaded SAC acts the same
    sac.save(tmp_path / "sac.zip")
    obs = np.random.default_rng(0).normal(size=(10, 3)).astype(np.float32)
    loaded = SAC.load(tmp_path / "sac.zip")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], sac.predict(obs, deterministic=True)[0])


def test_the_critic_warm_up_trains_only_the_critic(pendulum_datasets) -> None:
    model = BC("MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"], **SMALL)
    obs = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    cold = to_sac(model, "Pendulum-v1", offline_data=pendulum_datasets["random"], **SAC_SMALL)
    warm = to_sac(model, "Pendulum-v1", offline_data=pendulum_datasets["random"], critic_warmup_steps=30, **SAC_SMALL)
    np.testing.assert_array_equal(warm.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert not th.equal(cold.critic.qf0[0].weight, warm.critic.qf0[0].weight)
    th.testing.assert_close(warm.log_ent_coef, cold.log_ent_coef)


def test_what_cannot_be_handed_off_is_refused(pendulum_datasets) -> None:
    data = (pendulum_datasets["expert"], pendulum_datasets["random"])
    with pytest.raises(ValueError, match="no exact hand-off"):
        to_sac(BCND("MlpPolicy", "Pendulum-v1", *data, n_policies=2, **SMALL), "Pendulum-v1")
    model = BC("MlpPolicy", "Pendulum-v1", *data, **SMALL)
    with pytest.raises(ValueError, match="normalised twice"):
        to_sac(model, VecNormalize(make_vec_env("Pendulum-v1")))
    with pytest.raises(ValueError, match="critic_warmup_steps needs offline_data"):
        to_sac(model, "Pendulum-v1", critic_warmup_steps=10)
    with pytest.raises(ValueError, match="differs from the offline actor"):
        to_sac(model, "Pendulum-v1", policy_kwargs={"net_arch": [64]})
