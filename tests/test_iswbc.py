"""ISW-BC: weights c / (1 - c) from a known discriminator, reduction to BC(beta=0), and expert-heavy weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_demodice.bc import BC
from sb3_demodice.bc.bc import bc_beta_loss
from sb3_demodice.data.transitions import SOURCE_EXPERT
from sb3_demodice.iswbc import ISWBC
from sb3_demodice.iswbc.iswbc import importance_weights

SMALL = {"seed": 0, "batch_size": 64, "policy_kwargs": {"net_arch": [32]}}


def make(datasets: dict[str, str], **kwargs) -> ISWBC:
    return ISWBC("MlpPolicy", "Pendulum-v1", datasets["expert"], datasets["random"], **{**SMALL, **kwargs})


def test_importance_weights_are_c_over_one_minus_c_and_thresholded():
    c = th.tensor([0.05, 0.2, 0.5, 0.8, 0.9])
    logits = th.log(c / (1 - c))
    weights = importance_weights(logits)
    np.testing.assert_allclose(weights.numpy(), (c / (1 - c)).numpy(), rtol=0.03)
    # exactly c / (1 - c) with Eq. 14's smoothing eps = 1e-3: 1 / (1 / (c + eps) - 1 + eps)
    np.testing.assert_allclose(weights.numpy(), (1 / (1 / (c + 1e-3) - 1 + 1e-3)).numpy(), rtol=1e-5)
    np.testing.assert_array_equal(importance_weights(logits, threshold=1.0).numpy() > 0, [False, False, True, True, True])


def test_training_clones_with_the_weights_of_a_known_discriminator(pendulum_datasets, monkeypatch):
    # c(s, a) = sigmoid(2 * a): a bias-free linear discriminator on the scaled action, frozen by a zero learning rate
    model = make(pendulum_datasets, policy_kwargs={"net_arch": {"pi": [32], "disc": []}}, discriminator_learning_rate=0.0)
    with th.no_grad():
        weight = model.policy.discriminator.net[0].weight
        weight.zero_()
        weight[0, -1] = 2.0
    seen = []
    actor_loss = model._actor_loss
    monkeypatch.setattr(
        model, "_actor_loss", lambda union, weights: seen.append((union, weights)) or actor_loss(union, weights)
    )
    model.learn(3)
    assert len(seen) == 3
    for union, weights in seen:
        c = th.sigmoid(2 * union.actions[:, 0])
        th.testing.assert_close(weights, c / (1 - c), rtol=1e-2, atol=0.0)


def test_with_weights_frozen_to_one_it_is_bc_with_beta_zero(pendulum_datasets):
    iswbc = make(pendulum_datasets).learn(0)
    bc = BC("MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"], beta=0.0, **SMALL).learn(0)
    bc.policy.actor.load_state_dict(iswbc.policy.actor.state_dict())
    union = iswbc.union_buffer.sample(64)
    loss = iswbc._actor_loss(union, th.ones(64))
    expected = bc_beta_loss(None, bc.policy.actor.log_prob(union.observations, union.actions), beta=0.0)
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
    loss.backward()
    expected.backward()
    for ours, theirs in zip(iswbc.policy.actor.parameters(), bc.policy.actor.parameters(), strict=True):
        th.testing.assert_close(ours.grad, theirs.grad)


def test_expert_transitions_get_larger_weights_than_random_ones(pendulum_datasets):
    model = make(pendulum_datasets, discriminator_learning_rate=1e-3).learn(300)
    buffer = model.union_buffer
    with th.no_grad():
        weights = importance_weights(model.policy.discriminator(buffer.observations, buffer.actions))
    expert = buffer.source == SOURCE_EXPERT
    assert weights[expert].mean() > 2 * weights[~expert].mean()
