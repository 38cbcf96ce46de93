"""BC(beta): behavioural cloning on a beta-mix of expert and union negative log-likelihoods (paper, section 5)."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_demodice.bc.policies import BCPolicy, MlpPolicy
from sb3_demodice.common.losses import weighted_log_likelihood
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.data.loader import DataSource


def bc_beta_loss(expert_log_prob: th.Tensor | None, union_log_prob: th.Tensor | None, beta: float) -> th.Tensor:
    """J_BC(beta) = -beta * mean_{D^E} log pi(a|s) - (1 - beta) * mean_{D^U} log pi(a|s) (section 5).

    :param expert_log_prob: (B,) log pi on an expert batch, or None when beta = 0
    :param union_log_prob: (B,) log pi on a union batch, or None when beta = 1
    """
    terms = []
    if expert_log_prob is not None:
        terms.append(beta * weighted_log_likelihood(expert_log_prob))
    if union_log_prob is not None:
        terms.append((1 - beta) * weighted_log_likelihood(union_log_prob))
    return th.stack(terms).sum()


class BC(OfflineAlgorithm):
    """BC(beta), the paper's tuned behavioural-cloning baseline (DemoDICE, Kim et al. 2022, section 5).

    beta = 1 clones the expert demonstrations only, beta = 0 the union D^U = D^E + D^I.

    :param policy: ``"MlpPolicy"`` or a :class:`BCPolicy` subclass
    :param env: the env (id or instance)
    :param expert_data: the expert demonstrations D^E
    :param imperfect_data: the imperfect demonstrations D^I
    :param beta: weight of the expert term, in [0, 1]
    :param learning_rate: actor learning rate (float or schedule)
    :param batch_size: size of the expert batch and of the union batch
    :param kwargs: see :class:`~sb3_demodice.common.offline_algorithm.OfflineAlgorithm`
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: BCPolicy

    def __init__(
        self,
        policy: str | type[BCPolicy],
        env: GymEnv | str | None,
        expert_data: DataSource | None = None,
        imperfect_data: DataSource | None = None,
        beta: float = 0.5,
        learning_rate: float | Schedule = 3e-4,
        batch_size: int = 256,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta={beta} is outside [0, 1]: beta=1 is BC on the expert data, beta=0 BC on the union.")
        super().__init__(
            policy, env, expert_data, imperfect_data, learning_rate, batch_size, _init_setup_model=_init_setup_model, **kwargs
        )
        self.beta = beta
        if _init_setup_model:
            self._setup_model()

    def train(self, gradient_steps: int, batch_size: int) -> None:
        actor = self.policy.actor
        for _ in range(gradient_steps):
            expert_lp = union_lp = None
            if self.beta == 1:
                expert = self.expert_buffer.sample(batch_size)
                expert_lp = actor.log_prob(expert.observations, expert.actions)
            elif self.beta == 0:
                union = self.union_buffer.sample(batch_size)
                union_lp = actor.log_prob(union.observations, union.actions)
            else:  # one forward pass over both batches
                expert, union = self.expert_buffer.sample(batch_size), self.union_buffer.sample(batch_size)
                log_prob = actor.log_prob(
                    th.cat([expert.observations, union.observations]), th.cat([expert.actions, union.actions])
                )
                expert_lp, union_lp = log_prob.split(batch_size)
            loss = bc_beta_loss(expert_lp, union_lp, self.beta)
            self._optimize(loss, "actor")
            self._record("train/actor_loss", loss)
            if expert_lp is not None:
                self._record("train/expert_nll", -expert_lp.mean())
