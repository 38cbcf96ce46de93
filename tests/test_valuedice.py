"""Offline ValueDICE: the objective's terms against closed forms, and learning on a tiny task."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_demodice.valuedice import ValueDICE
from sb3_demodice.valuedice.valuedice import log_mean_exp_mixture, orthogonal_regularization, value_dice_loss


def tiny_task(n_episodes: int, expert: bool, seed: int, length: int = 20) -> dict[str, np.ndarray]:
    """Pendulum-shaped transitions on random states: the expert acts 1.2 sin(theta) (inside the box), others at random."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-np.pi, np.pi, (n_episodes, length + 1))
    obs = np.stack([np.cos(theta), np.sin(theta), rng.uniform(-1, 1, theta.shape)], axis=-1)
    actions = 1.2 * np.sin(theta[:, :-1, None]) if expert else rng.uniform(-2, 2, (n_episodes, length, 1))
    truncations = np.zeros((n_episodes, length), dtype=bool)
    truncations[:, -1] = True
    return {
        "observations": obs[:, :-1].reshape(-1, 3),
        "actions": actions.reshape(-1, 1),
        "next_observations": obs[:, 1:].reshape(-1, 3),
        "truncations": truncations.reshape(-1),
    }


def tiny_model(**kwargs) -> ValueDICE:
    model = ValueDICE(
        "MlpPolicy", "Pendulum-v1", tiny_task(10, True, 0), tiny_task(20, False, 1), seed=0,
        policy_kwargs={"net_arch": [32]}, batch_size=64, **kwargs,
    )  # fmt: skip
    return model.learn(0)  # builds the on-device buffers


def test_log_mean_exp_equals_its_closed_form_and_its_gradient_is_the_official_softmax():
    expert_diff = th.tensor([0.0, 1.0, 2.0], requires_grad=True)
    replay_diff = th.tensor([-1.0, 3.0], requires_grad=True)
    value = log_mean_exp_mixture(expert_diff, replay_diff, 0.1)
    mix = 0.9 / 3 * (1 + math.e + math.e**2) + 0.1 / 2 * (math.exp(-1) + math.exp(3))
    assert value.item() == pytest.approx(math.log(mix), rel=1e-6)
    value.backward()
    # the official code's stop-gradient weighted softmax of the diffs
    weights = th.tensor([0.9 / 3] * 3 + [0.1 / 2] * 2) * th.cat([expert_diff, replay_diff]).detach().exp()
    th.testing.assert_close(th.cat([expert_diff.grad, replay_diff.grad]), weights / weights.sum())
    # without replay regularisation only the expert batch counts
    assert log_mean_exp_mixture(expert_diff, replay_diff, 0.0).item() == pytest.approx(math.log((1 + math.e + math.e**2) / 3))


def test_value_dice_loss_is_log_mean_exp_minus_the_linear_term():
    initial_nu, expert_diff, replay_diff = th.tensor([1.0, 2.0]), th.tensor([0.5, -0.5]), th.tensor([2.0, 0.0, 1.0])
    loss = value_dice_loss(initial_nu, expert_diff, replay_diff, replay_regularization=0.2, gamma=0.9)
    linear = 0.8 * 0.1 * 1.5 + 0.2 * 1.0
    assert loss.item() == pytest.approx(log_mean_exp_mixture(expert_diff, replay_diff, 0.2).item() - linear, rel=1e-6)


def test_orthogonal_regularization_vanishes_on_orthogonal_layers_only():
    layers = nn.Sequential(nn.Linear(8, 4), nn.ReLU(), nn.Linear(4, 4))
    for layer in (layers[0], layers[2]):
        nn.init.orthogonal_(layer.weight)
    assert orthogonal_regularization(layers).item() == pytest.approx(0.0, abs=1e-10)
    with th.no_grad():
        layers[2].weight.copy_(th.ones(4, 4))
    assert orthogonal_regularization(layers).item() == pytest.approx(12 * 16.0)  # 12 off-diagonal entries of 4


def test_policy_actions_are_zero_at_absorbing_states():
    model = tiny_model()
    flagged = th.zeros(3, model.policy.net_obs_dim)
    flagged[1:, -1] = 1.0
    actions = model._policy_actions(flagged)
    assert th.all(actions[1:] == 0) and th.all(actions[0] != 0)


@pytest.mark.parametrize("penalty", [0.0, 10.0])
def test_nu_descends_its_loss_with_the_actor_fixed(penalty):
    model = tiny_model(learning_rate=0.0, nu_gradient_penalty=penalty)
    th.manual_seed(0)
    expert, replay = model.expert_buffer.sample(512), model.union_buffer.sample(512)

    def nu_loss() -> float:
        model.rng.manual_seed(7)  # the same actor samples and interpolations each time
        objective, gradient_penalty = model._objective(expert, replay)
        return (objective + penalty * gradient_penalty).item()

    before = nu_loss()
    actor_before = [p.clone() for p in model.policy.actor.parameters()]
    model.learn(300, reset_num_timesteps=False)
    assert all(th.equal(a, b) for a, b in zip(actor_before, model.policy.actor.parameters(), strict=True))
    assert nu_loss() < before - 0.3


def test_the_actor_learns_the_expert_actions():
    model = tiny_model(learning_rate=3e-3)
    obs, actions = model.expert_buffer.observations, model.expert_buffer.actions

    def fit() -> tuple[float, float]:
        with th.no_grad():
            log_likelihood = model.policy.actor.log_prob(obs, actions).mean().item()
            return log_likelihood, (model.policy.actor(obs, deterministic=True) - actions).abs().mean().item()

    ll_before, error_before = fit()
    model.learn(800, reset_num_timesteps=False)
    ll_after, error_after = fit()
    assert ll_after > ll_before + 0.5
    assert error_after < 0.5 * error_before


def test_one_backward_pass_gives_nu_its_loss_gradient_and_the_actor_that_of_minus_the_objective(monkeypatch):
    model = tiny_model()
    actor, nu = model.policy.actor, model.policy.nu
    th.manual_seed(0)
    expert, replay = model.expert_buffer.sample(64), model.union_buffer.sample(64)
    model.rng.manual_seed(3)
    loss, penalty = model._objective(expert, replay)
    nu_grads = th.autograd.grad(loss + 10.0 * penalty, list(nu.parameters()), retain_graph=True)
    actor_grads = th.autograd.grad(-loss + 1e-4 * orthogonal_regularization(actor.latent), list(actor.parameters()))
    monkeypatch.setattr(model.expert_buffer, "sample", lambda batch_size: expert)
    monkeypatch.setattr(model.union_buffer, "sample", lambda batch_size: replay)
    model.rng.manual_seed(3)
    model.train(gradient_steps=1, batch_size=64)
    for parameter, expected in zip([*nu.parameters(), *actor.parameters()], [*nu_grads, *actor_grads], strict=True):
        th.testing.assert_close(parameter.grad, expected, rtol=1e-5, atol=1e-7)
