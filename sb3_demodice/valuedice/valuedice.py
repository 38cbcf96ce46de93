"""Offline ValueDICE: all demonstrations D^E + D^I take the replay buffer's place (DemoDICE paper, section 5).

ValueDICE (Kostrikov et al., 2020, https://arxiv.org/abs/1912.05032) solves max_pi min_nu J with

    J = log E_mix[exp(nu(s, a) - gamma nu(s', pi(s')))] - (1 - a) (1 - gamma) E_{s0}[nu(s0, pi(s0))]
        - a E_replay[nu(s, a) - gamma nu(s', pi(s'))],

where mix = (1 - a) D^E + a replay and a is the replay regularisation. Initial states s0 are expert states.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from torch import nn

from sb3_demodice.common.buffers import TransitionBatch
from sb3_demodice.common.losses import gradient_penalty, interpolate
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.data.loader import DataSource
from sb3_demodice.valuedice.policies import MlpPolicy, ValueDICEPolicy


def _log(x: float) -> float:
    """log x, -inf at 0 (a mixture weight of 0 drops its batch from the logsumexp)."""
    return math.log(x) if x > 0 else -math.inf


def log_mean_exp_mixture(expert_diff: th.Tensor, replay_diff: th.Tensor, replay_regularization: float) -> th.Tensor:
    """log E_mix[exp(diff)] with mix = (1 - a) * expert batch + a * replay batch: (B_E,), (B_R,) -> scalar.

    The non-linear term of ValueDICE's replay-regularised objective, computed as one logsumexp so it is finite;
    its gradient is the official code's stop-gradient softmax times diff.
    """
    log_expert = _log((1 - replay_regularization) / len(expert_diff))
    log_replay = _log(replay_regularization / len(replay_diff))
    return th.logsumexp(th.cat([expert_diff + log_expert, replay_diff + log_replay]), dim=0)


def linear_term(initial_nu: th.Tensor, replay_diff: th.Tensor, replay_regularization: float, gamma: float) -> th.Tensor:
    """(1 - a) (1 - gamma) E_{s0}[nu(s0, pi(s0))] + a E_replay[diff]: (B,), (B_R,) -> scalar (ValueDICE's linear term)."""
    return (1 - replay_regularization) * (1 - gamma) * initial_nu.mean() + replay_regularization * replay_diff.mean()


def value_dice_loss(
    initial_nu: th.Tensor, expert_diff: th.Tensor, replay_diff: th.Tensor, replay_regularization: float, gamma: float
) -> th.Tensor:
    """ValueDICE's J (module docstring): nu minimises it, the actor maximises it. diff = nu(s, a) - gamma nu(s', pi(s'))."""
    return log_mean_exp_mixture(expert_diff, replay_diff, replay_regularization) - linear_term(
        initial_nu, replay_diff, replay_regularization, gamma
    )


def orthogonal_regularization(module: nn.Module) -> th.Tensor:
    """sum over Linear layers of ||W W^T * (1 - I)||^2: the off-diagonal Gram entries of each weight (official code)."""
    terms = []
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            gram = layer.weight @ layer.weight.T
            terms.append((gram * (1 - th.eye(len(gram), device=gram.device))).square().sum())
    return th.stack(terms).sum()


def bellman_diff(values: th.Tensor, terminations: th.Tensor, gamma: float) -> th.Tensor:
    """diff = nu(s, a) - gamma nu(s', pi(s')), no bootstrap after a terminal state: (B, 2), (B,) -> (B,)."""
    return values[:, 0] - gamma * (1 - terminations) * values[:, 1]


def _pairs(batch: TransitionBatch, next_actions: th.Tensor) -> th.Tensor:
    """concat(s, a) and concat(s', pi(s')) of a batch, stacked: (B, 2, D + A)."""
    return th.stack(
        [th.cat([batch.observations, batch.actions], dim=1), th.cat([batch.next_observations, next_actions], dim=1)], dim=1
    )


class ValueDICE(OfflineAlgorithm):
    """Offline ValueDICE, the DemoDICE paper's baseline (Kostrikov et al. 2020; Kim et al. 2022, section 5).

    The replay buffer of the online algorithm is the union D^U = D^E + D^I; the expert batch is D^E. Terminal
    transitions lead to DAC absorbing states by default (ValueDICE bootstraps through s'); the policy's action at an
    absorbing state is replaced by the zero action the data carry there. nu minimises J + the penalty and the actor
    maximises J - the orthogonal regularisation, both from the same pre-update objective in one backward pass.

    :param policy: ``"MlpPolicy"`` or a :class:`ValueDICEPolicy` subclass
    :param env: the env (id or instance)
    :param expert_data: the expert demonstrations D^E
    :param imperfect_data: the imperfect demonstrations D^I
    :param learning_rate: actor learning rate (official 1e-5)
    :param nu_learning_rate: nu learning rate (official 1e-3)
    :param batch_size: size of the expert batch and of the replay (union) batch
    :param gamma: discount factor
    :param replay_regularization: weight a of the replay batch in the mixed distributions (official 0.1)
    :param nu_gradient_penalty: coefficient of the WGAN-GP penalty (centred at 1) on nu at expert/replay interpolations
    :param actor_orthogonal_regularization: coefficient of the orthogonal regularisation of the actor's layers
    :param normalize_observations: statistics source; the official code normalises with the expert's
    :param kwargs: see :class:`~sb3_demodice.common.offline_algorithm.OfflineAlgorithm`
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: ValueDICEPolicy
    optimizer_names: ClassVar[tuple[str, ...]] = ("actor", "nu")
    nu_optimizer: th.optim.Optimizer
    nu_lr_schedule: Schedule
    absorbing_default = True

    def __init__(
        self,
        policy: str | type[ValueDICEPolicy],
        env: GymEnv | str | None,
        expert_data: DataSource | None = None,
        imperfect_data: DataSource | None = None,
        learning_rate: float | Schedule = 1e-5,
        nu_learning_rate: float | Schedule = 1e-3,
        batch_size: int = 256,
        gamma: float = 0.99,
        replay_regularization: float = 0.1,
        nu_gradient_penalty: float = 10.0,
        actor_orthogonal_regularization: float = 1e-4,
        normalize_observations: str | None = "expert",
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        if not 0.0 <= replay_regularization <= 1.0:
            raise ValueError(f"replay_regularization={replay_regularization} is outside [0, 1].")
        super().__init__(
            policy, env, expert_data, imperfect_data, learning_rate, batch_size,
            normalize_observations=normalize_observations, _init_setup_model=_init_setup_model, **kwargs,
        )  # fmt: skip
        self.nu_learning_rate = nu_learning_rate
        self.gamma = gamma
        self.replay_regularization = replay_regularization
        self.nu_gradient_penalty = nu_gradient_penalty
        self.actor_orthogonal_regularization = actor_orthogonal_regularization
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self.nu_optimizer, self.nu_lr_schedule = self._make_optimizer(self.policy.nu.parameters(), self.nu_learning_rate)

    def _policy_actions(self, observations: th.Tensor) -> th.Tensor:
        """Reparameterised samples of pi(s), tanh(mean + std * eps): (B, D) -> (B, A) in (-1, 1).

        eps ~ N(0, 1) from the model's ``rng``. Zero at absorbing states, as the data's absorbing transitions. Sampled
        from the actor's parameters directly, not through a torch distribution, so a NaN reaches the loss check
        instead of the distribution's validation.
        """
        mean, log_std = self.policy.actor.dist_params(observations)
        noise = th.randn(mean.shape, device=mean.device, generator=self.rng)
        actions = th.tanh(mean + log_std.exp() * noise)
        if self.policy.absorbing:
            actions = actions * (1 - observations[:, -1:])
        return actions

    def _objective(self, expert: TransitionBatch, replay: TransitionBatch) -> tuple[th.Tensor, th.Tensor]:
        """J on one expert and one replay (union) batch of the same size B, and nu's gradient penalty: two scalars."""
        b = len(expert.observations)
        # one actor pass for pi(s0), pi(s'_E), pi(s'_R); the initial states are the expert states
        states = th.cat([expert.observations, expert.next_observations, replay.next_observations])
        initial_actions, expert_next, replay_next = self._policy_actions(states).split(b)
        expert_pairs, replay_pairs = _pairs(expert, expert_next), _pairs(replay, replay_next)
        # one nu pass for nu(s0, pi(s0)) and both batches' nu(s, a), nu(s', pi(s'))
        inputs = [th.cat([expert.observations, initial_actions], 1), expert_pairs.flatten(0, 1), replay_pairs.flatten(0, 1)]
        values = self.policy.nu.net(th.cat(inputs)).squeeze(-1)
        initial_nu, expert_values, replay_values = values[:b], values[b : 3 * b].view(b, 2), values[3 * b :].view(b, 2)
        expert_diff = bellman_diff(expert_values, expert.terminations, self.gamma)
        replay_diff = bellman_diff(replay_values, replay.terminations, self.gamma)
        loss = value_dice_loss(initial_nu, expert_diff, replay_diff, self.replay_regularization, self.gamma)
        # one interpolation coefficient per row for (s, a) and (s', pi(s')), as the official code
        points = interpolate(expert_pairs, replay_pairs, self.rng).flatten(0, 1)
        return loss, gradient_penalty(self.policy.nu.net, points, target=1.0)

    def train(self, gradient_steps: int, batch_size: int) -> None:
        actor = self.policy.actor
        for _ in range(gradient_steps):
            loss, penalty = self._objective(self.expert_buffer.sample(batch_size), self.union_buffer.sample(batch_size))
            nu_loss = loss + self.nu_gradient_penalty * penalty
            orthogonality = self.actor_orthogonal_regularization * orthogonal_regularization(actor.latent)
            # One backward pass of the same pre-update objective: nu descends on +loss (the penalty's inputs are
            # detached, so it reaches nu only); the actor ascends on loss - orthogonality.
            self._optimize(nu_loss - orthogonality, "nu", "actor", ascend=("actor",))
            self._record("train/value_dice_loss", loss)
            self._record("train/nu_loss", nu_loss)
            self._record("train/actor_loss", orthogonality - loss)
            self._record("train/nu_gradient_penalty", penalty)
