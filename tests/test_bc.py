"""BC(beta): the loss is the paper's formula, and BC on clean expert data imitates the expert."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

from sb3_demodice import BC
from sb3_demodice.bc.bc import bc_beta_loss
from sb3_demodice.common.policies import ACTION_EPS, SquashedGaussianActor
from sb3_demodice.data.scripted import pendulum_swing_up


def test_bc_beta_loss_is_the_formula_of_section_5():
    expert_lp = th.tensor([-1.0, -2.0, -3.0])
    union_lp = th.tensor([-4.0, 0.5])
    for beta in (0.0, 0.25, 1.0):
        expected = -beta * (-2.0) - (1 - beta) * (-1.75)
        assert bc_beta_loss(expert_lp, union_lp, beta).item() == pytest.approx(expected)
    assert bc_beta_loss(expert_lp, None, 1.0).item() == pytest.approx(2.0)
    assert bc_beta_loss(None, union_lp, 0.0).item() == pytest.approx(1.75)


def test_actor_log_prob_equals_sb3_squashed_gaussian():
    th.manual_seed(0)
    actor = SquashedGaussianActor(3, 2, [8], th.nn.ReLU, state_dependent_std=True)
    obs, actions = th.randn(5, 3), th.rand(5, 2) * 1.8 - 0.9
    mean, log_std = actor.dist_params(obs)
    reference = SquashedDiagGaussianDistribution(2).proba_distribution(mean, log_std).log_prob(actions)
    th.testing.assert_close(actor.log_prob(obs, actions), reference, rtol=1e-5, atol=1e-5)


def test_beta_outside_unit_interval_is_refused(pendulum_datasets):
    for beta in (-0.1, 1.5):
        with pytest.raises(ValueError, match=f"beta={beta} is outside \\[0, 1\\]"):
            BC("MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"], beta=beta)


def test_dataset_actions_are_scaled_and_clipped_inside_the_open_box(pendulum_datasets):
    model = BC(
        "MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"], policy_kwargs={"net_arch": [8]}
    )
    model.learn(1)
    raw = model.expert_data.actions
    assert np.isclose(np.abs(raw).max(), 2.0)  # the scripted expert saturates the [-2, 2] torque
    stored = model.expert_buffer.actions.numpy()
    assert np.abs(stored).max() == pytest.approx(1 - ACTION_EPS)
    np.testing.assert_allclose(stored, np.clip(raw / 2.0, -1 + ACTION_EPS, 1 - ACTION_EPS), atol=1e-6)


def test_bc_on_clean_expert_data_imitates_the_expert(pendulum_datasets):
    th.manual_seed(0)
    model = BC("MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["expert"], beta=1.0,
               learning_rate=1e-3, batch_size=128, policy_kwargs={"net_arch": [64, 64]}, seed=0)  # fmt: skip
    model.learn(1)
    obs = th.as_tensor(model.expert_buffer.observations[:512])
    actions = model.expert_buffer.actions[:512]
    nll_before = -model.policy.actor.log_prob(obs, actions).mean().item()
    model.learn(1500, reset_num_timesteps=False)
    nll_after = -model.policy.actor.log_prob(obs, actions).mean().item()
    assert nll_after < nll_before - 0.5, (nll_before, nll_after)

    # fresh states from the env, labelled by the scripted expert: BC's error is far below a random policy's
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(1)
    states = []
    for seed in range(3):
        o, _ = env.reset(seed=1000 + seed)
        for _ in range(200):
            states.append(o)
            o = env.step(pendulum_swing_up(o))[0]
    states = np.asarray(states, np.float32)
    expert_actions = np.stack([pendulum_swing_up(s) for s in states])
    bc_error = np.abs(model.predict(states, deterministic=True)[0] - expert_actions).mean()
    random_error = np.abs(rng.uniform(-2, 2, size=expert_actions.shape) - expert_actions).mean()
    assert bc_error < 0.25 * random_error, (bc_error, random_error)


def test_one_forward_pass_update_equals_two_separate_passes(pendulum_datasets):
    """BC(0 < beta < 1) runs one actor pass over [expert; union]: the gradient is that of two separate passes."""
    model = BC("MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"], beta=0.25,
               batch_size=16, policy_kwargs={"net_arch": [8]}, seed=0)  # fmt: skip
    model.learn(1)
    actor = model.policy.actor
    model.rng.manual_seed(1)
    expert, union = model.expert_buffer.sample(16), model.union_buffer.sample(16)
    separate = bc_beta_loss(
        actor.log_prob(expert.observations, expert.actions), actor.log_prob(union.observations, union.actions), 0.25
    )
    expected = th.autograd.grad(separate, list(actor.parameters()))
    before = [p.detach().clone() for p in actor.parameters()]
    optimizer = th.optim.SGD(actor.parameters(), lr=1.0)
    model.actor_optimizer = optimizer
    model.rng.manual_seed(1)
    model.train(1, 16)  # the same two batches, drawn from the same state of the model's rng
    for p, p0, g in zip(actor.parameters(), before, expected, strict=True):
        th.testing.assert_close(p0 - p.detach(), g, rtol=1e-5, atol=1e-6)
