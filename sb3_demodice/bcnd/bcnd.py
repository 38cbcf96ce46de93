"""BCND: behavioural cloning from noisy demonstrations (Sasaki & Yamashina, ICLR 2021), as in DemoDICE's appendix E.1.

All demonstrations D = D^E + D^I are shuffled into K disjoint shards D^k. In each of M iterations every policy pi_k is
re-initialised and trained for L steps on D^k by weighted BC with weights R(s, a); after the iteration
R(s, a) = (1/K) sum_k pi_k(a|s) on every (s, a) in D and eta = K / E_s[sum_k pi_k(mu_k(s)|s)], and Adam's learning
rate for the next iteration is zeta * eta. The first iteration uses R = 1 and eta = 1, i.e. plain BC.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import update_learning_rate

from sb3_demodice.bcnd.policies import BCNDPolicy, GaussianPolicy, MlpPolicy
from sb3_demodice.common.losses import weighted_log_likelihood
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.data.loader import DataSource
from sb3_demodice.data.transitions import Transitions

SelfBCND = TypeVar("SelfBCND", bound="BCND")

#: L = PAPER_EPOCHS * |D^k| / N: each policy sees its shard about 500 times per iteration (appendix E.1).
PAPER_EPOCHS = 500
#: Rows per forward pass when the weights are recomputed over the whole dataset.
WEIGHT_CHUNK = 65536


def ensemble_weights(log_probs: th.Tensor) -> th.Tensor:
    """R(s, a) = (1/K) sum_k pi_k(a|s) (appendix E.1): log pi_k(a|s) as (K, N) -> (N,)."""
    return th.exp(th.logsumexp(log_probs, dim=0) - math.log(len(log_probs)))


def ensemble_eta(log_probs_at_mean: th.Tensor) -> th.Tensor:
    """eta = K / E_s[sum_k pi_k(mu_k(s)|s)] (appendix E.1): log pi_k(mu_k(s)|s) as (K, N) -> scalar."""
    return len(log_probs_at_mean) / log_probs_at_mean.exp().sum(dim=0).mean()


def bcnd_loss(log_prob: th.Tensor, weights: th.Tensor) -> th.Tensor:
    """-(1/N) sum_n R(s_n, a_n) log pi_k(a_n|s_n), the negated ascent direction of Algorithm 1: two (N,) -> scalar."""
    return weighted_log_likelihood(log_prob, weights)


class BCND(OfflineAlgorithm):
    """BCND, the DemoDICE paper's baseline for noisy demonstrations (Sasaki & Yamashina 2021; Kim et al. 2022, E.1).

    One timestep is one gradient step of one policy: an iteration is K * L timesteps (:attr:`iteration_timesteps`),
    and ``learn`` stops after M iterations. ``predict`` uses the ensemble (mean of the K means, see
    :class:`~sb3_demodice.bcnd.policies.GaussianEnsemble`). At the end of each iteration ``train/bcnd_iteration`` and
    ``train/eta`` are logged; to report the best of the M iterates as the paper does, pass
    ``EvalCallback(eval_env, eval_freq=model.iteration_timesteps)``, which evaluates the ensemble right after each
    iteration, and take the best of its evaluations. A model continued with ``reset_num_timesteps=False``, in memory or
    after ``save``/``load``, keeps its shards and the current iteration's R (both saved), so it trains as a straight run.

    :param policy: ``"MlpPolicy"`` or a :class:`BCNDPolicy` subclass
    :param env: the env (id or instance)
    :param expert_data: the expert demonstrations D^E (BCND treats them as noisy, like D^I)
    :param imperfect_data: the imperfect demonstrations D^I
    :param n_policies: K, the number of policies and of disjoint shards
    :param n_iterations: M, the number of outer iterations
    :param policy_steps: L, gradient steps per policy per iteration; None gives the paper's 500 * |D^k| / N
    :param batch_size: N, the minibatch size
    :param learning_rate: zeta, the shared learning rate (float or schedule); Adam runs at zeta * eta
    :param kwargs: see :class:`~sb3_demodice.common.offline_algorithm.OfflineAlgorithm`
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: BCNDPolicy

    def __init__(
        self,
        policy: str | type[BCNDPolicy],
        env: GymEnv | str | None,
        expert_data: DataSource | None = None,
        imperfect_data: DataSource | None = None,
        n_policies: int = 5,
        n_iterations: int = 5,
        policy_steps: int | None = None,
        batch_size: int = 128,
        learning_rate: float | Schedule = 1e-4,
        policy_kwargs: dict[str, Any] | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        if n_policies < 1 or n_iterations < 1 or (policy_steps is not None and policy_steps < 1):
            raise ValueError(f"n_policies={n_policies}, n_iterations={n_iterations}, policy_steps={policy_steps}: need >= 1.")
        policy_kwargs = {**(policy_kwargs or {}), "n_policies": n_policies}
        super().__init__(
            policy, env, expert_data, imperfect_data, learning_rate, batch_size, policy_kwargs=policy_kwargs,
            _init_setup_model=_init_setup_model, **kwargs,
        )  # fmt: skip
        self.n_policies = n_policies
        self.n_iterations = n_iterations
        self.policy_steps = policy_steps
        self.eta = 1.0
        self._shard_seed: int | None = None
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        if self._shard_seed is None:  # a loaded model keeps its own: the K shards stay the same for the whole run
            self._shard_seed = int(th.randint(0, 2**62, (), device=self.device, generator=self.rng))
        self._weights = th.ones(0, device=self.device)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_weights", "_shards"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # R of the current iteration, so a run resumed mid-iteration weights as the straight run does
        state_dicts, variables = super()._get_torch_save_params()
        return state_dicts, [*variables, "_weights"]

    @property
    def steps_per_policy(self) -> int:
        """L: ``policy_steps``, or 500 * |D^k| / N from the loaded data."""
        if self.policy_steps is not None:
            return self.policy_steps
        expert, imperfect = self._loaded_data()
        shard = (len(expert) + len(imperfect)) / self.n_policies
        return max(1, round(PAPER_EPOCHS * shard / self.batch_size))

    @property
    def iteration_timesteps(self) -> int:
        """K * L, the timesteps of one outer iteration."""
        return self.n_policies * self.steps_per_policy

    def _prepare_buffers(self) -> None:
        super()._prepare_buffers()
        if len(self.union_buffer) < self.n_policies:
            raise ValueError(f"BCND needs at least n_policies={self.n_policies} transitions, got {len(self.union_buffer)}.")
        assert self._shard_seed is not None  # drawn in _setup_model
        shuffle = th.Generator(device=self.device).manual_seed(self._shard_seed)
        self._shards = th.randperm(len(self.union_buffer), device=self.device, generator=shuffle).chunk(self.n_policies)
        if self.num_timesteps < self.iteration_timesteps:
            self._weights = th.ones(len(self.union_buffer), device=self.device)
            self.eta = 1.0
        elif len(self._weights) != len(self.union_buffer):  # not continued in memory or from a save
            self._update_weights()

    @th.no_grad()
    def _update_weights(self) -> None:
        """R(s, a) on every transition of D and eta, from the current ensemble."""
        buffer, ensemble = self.union_buffer, self.policy.actor
        log_probs, log_peaks = [], []
        for rows in th.arange(len(buffer), device=self.device).split(WEIGHT_CHUNK):
            batch = buffer.rows(rows)
            obs, actions = batch.observations, batch.actions
            log_probs.append(ensemble.log_probs(obs, actions))
            log_peaks.append(ensemble.log_probs_at_mean(obs))
        self._weights = ensemble_weights(th.cat(log_probs, dim=1))
        self.eta = float(ensemble_eta(th.cat(log_peaks, dim=1)))

    def _restart(self, member: GaussianPolicy) -> None:
        """Re-initialise pi_k and forget its Adam moments (one Adam holds all K; a member without grads is skipped)."""
        member.reset_parameters(self.rng)
        for parameter in member.parameters():
            self.actor_optimizer.state.pop(parameter, None)

    def train(self, gradient_steps: int, batch_size: int) -> None:
        members, n_steps = self.policy.actor.policies, self.steps_per_policy
        zeta = self.actor_lr_schedule(self._current_progress_remaining)
        for step in range(self.num_timesteps, self.num_timesteps + gradient_steps):
            iteration, within = divmod(step, self.n_policies * n_steps)
            k, position = divmod(within, n_steps)
            member = members[k]
            if position == 0:
                self._restart(member)
            shard = self._shards[k]
            idx = shard[th.randint(0, len(shard), (batch_size,), device=self.device, generator=self.rng)]
            batch = self.union_buffer.rows(idx)
            obs, actions = batch.observations, batch.actions
            loss = bcnd_loss(member.log_prob(obs, actions), self._weights[idx])
            update_learning_rate(self.actor_optimizer, zeta * self.eta)
            self.logger.record("train/actor_learning_rate", zeta * self.eta)
            self._optimize(loss, "actor")
            self._record("train/actor_loss", loss)
            if within == self.n_policies * n_steps - 1:
                self._update_weights()
                self.logger.record("train/bcnd_iteration", iteration + 1)
                self.logger.record("train/eta", self.eta)

    def learn(
        self: SelfBCND,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1000,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBCND:
        """Train for ``total_timesteps`` gradient steps, at most up to the end of the M-th iteration."""
        if isinstance(self.expert_data, Transitions) and isinstance(self.imperfect_data, Transitions):
            remaining = self.n_iterations * self.iteration_timesteps - (0 if reset_num_timesteps else self.num_timesteps)
            if total_timesteps > remaining:
                warnings.warn(
                    f"BCND stops after n_iterations={self.n_iterations} iterations of {self.iteration_timesteps} "
                    f"timesteps: training {max(remaining, 0)} timesteps instead of {total_timesteps}.",
                    stacklevel=2,
                )
                total_timesteps = max(remaining, 0)
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
