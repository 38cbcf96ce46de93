"""ISW-BC: importance-weighted behavioural cloning (Li et al., "Imitation Learning from Imperfection", NeurIPS 2023).

A discriminator c(s, a) separates D^E from D^U (DemoDICE's Eq. 13 with its gradient penalty); each union transition is
cloned with the weight w = c / (1 - c), an estimate of d^E / d^U. This is DemoDICE with nu = 0 and alpha = 0, except
that the weights are used as they are (E_{D^U}[d^E / d^U] = 1) instead of being self-normalised per batch (Eq. 20).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_demodice.common.buffers import TransitionBatch
from sb3_demodice.common.losses import (
    discriminator_reward,
    discriminator_step,
    weighted_log_likelihood,
)
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.data.loader import DataSource
from sb3_demodice.iswbc.policies import ISWBCPolicy, MlpPolicy


def importance_weights(union_logits: th.Tensor, threshold: float = 0.0) -> th.Tensor:
    """w = c / (1 - c) ~ d^E / d^U (Li et al. 2023), detached; weights below ``threshold`` become 0: (B,) -> (B,).

    Computed as exp(r) with r of Eq. 14, the same smoothed log-ratio DemoDICE uses, so w stays within about [1e-3, 1e6].
    """
    weights = th.exp(discriminator_reward(union_logits.detach()))
    return th.where(weights >= threshold, weights, th.zeros_like(weights))


def iswbc_actor_loss(log_prob: th.Tensor, weights: th.Tensor) -> th.Tensor:
    """-E_{D^U}[w(s, a) log pi(a|s)] (Li et al. 2023): log_prob (B,), weights (B,) -> scalar."""
    return weighted_log_likelihood(log_prob, weights)


class ISWBC(OfflineAlgorithm):
    """ISW-BC (Li et al., "Imitation Learning from Imperfection: Theoretical Justifications and Algorithms",
    NeurIPS 2023, https://arxiv.org/abs/2301.11687), beyond the DemoDICE paper.

    Each step trains, from the same pre-update parameters, the discriminator by Eq. 13 with a WGAN-GP penalty (the
    shared :func:`~sb3_demodice.common.losses.discriminator_step`) and the actor by BC on a union batch weighted
    with the discriminator's current c / (1 - c).

    :param policy: ``"MlpPolicy"`` or an :class:`ISWBCPolicy` subclass
    :param env: the env (id or instance)
    :param expert_data: the expert demonstrations D^E
    :param imperfect_data: the imperfect demonstrations D^I
    :param learning_rate: actor learning rate (float or schedule)
    :param discriminator_learning_rate: c's learning rate (float or schedule)
    :param batch_size: size of the expert batch and of the union batch
    :param discriminator_gradient_penalty: coefficient of the WGAN-GP penalty on r (DemoDICE paper 10)
    :param weight_threshold: union transitions with w below it are not cloned (0 keeps all)
    :param kwargs: see :class:`~sb3_demodice.common.offline_algorithm.OfflineAlgorithm`
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: ISWBCPolicy
    optimizer_names: ClassVar[tuple[str, ...]] = ("actor", "discriminator")
    discriminator_optimizer: th.optim.Optimizer
    discriminator_lr_schedule: Schedule

    def __init__(
        self,
        policy: str | type[ISWBCPolicy],
        env: GymEnv | str | None,
        expert_data: DataSource | None = None,
        imperfect_data: DataSource | None = None,
        learning_rate: float | Schedule = 3e-4,
        discriminator_learning_rate: float | Schedule = 3e-4,
        batch_size: int = 256,
        discriminator_gradient_penalty: float = 10.0,
        weight_threshold: float = 0.0,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        if discriminator_gradient_penalty < 0 or weight_threshold < 0:
            raise ValueError("discriminator_gradient_penalty and weight_threshold must be >= 0.")
        super().__init__(
            policy, env, expert_data, imperfect_data, learning_rate, batch_size, _init_setup_model=_init_setup_model, **kwargs
        )
        self.discriminator_learning_rate = discriminator_learning_rate
        self.discriminator_gradient_penalty = discriminator_gradient_penalty
        self.weight_threshold = weight_threshold
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self.discriminator_optimizer, self.discriminator_lr_schedule = self._make_optimizer(
            self.policy.discriminator.parameters(), self.discriminator_learning_rate
        )

    def _importance_weights(self, union_logits: th.Tensor) -> th.Tensor:
        return importance_weights(union_logits, self.weight_threshold)

    def _actor_loss(self, union: TransitionBatch, weights: th.Tensor) -> th.Tensor:
        """Weighted BC on a union batch with weights (B,)."""
        return iswbc_actor_loss(self.policy.actor.log_prob(union.observations, union.actions), weights)

    def train(self, gradient_steps: int, batch_size: int) -> None:
        for _ in range(gradient_steps):
            expert = self.expert_buffer.sample(batch_size)
            union = self.union_buffer.sample(batch_size)
            disc = discriminator_step(self.policy.discriminator, expert, union, self.discriminator_gradient_penalty, self.rng)
            weights = self._importance_weights(disc.union_logits)
            actor_loss = self._actor_loss(union, weights)
            # the networks are disjoint and the weights detached: one backward pass serves both
            self._optimize(disc.loss + actor_loss, "discriminator", "actor")
            self._record("train/actor_loss", actor_loss)
            for key, value in disc.figures().items():
                self._record(key, value)
            self._record("train/w_mean", weights.mean())
            self._record("train/w_max", weights.max())
