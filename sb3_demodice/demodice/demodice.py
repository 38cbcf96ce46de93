"""DemoDICE: offline imitation from expert and imperfect demonstrations (Kim et al., ICLR 2022).

Equation numbers refer to the paper: Kim, Seo, Lee, Jeon, Kim and Kim, "DemoDICE: Offline Imitation Learning with
Supplementary Imperfect Demonstrations", ICLR 2022 (https://openreview.net/forum?id=BrPdX1bDZkQ).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_demodice.common.buffers import TransitionBatch, is_absorbing
from sb3_demodice.common.losses import (
    DiscriminatorTerms,
    discriminator_reward,
    discriminator_step,
    input_gradient_penalty,
    interpolate,
    self_normalized_weights,
    weighted_log_likelihood,
)
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.data.loader import DataSource
from sb3_demodice.data.transitions import SOURCE_EXPERT, SOURCE_NON_EXPERT, Transitions
from sb3_demodice.demodice.policies import DemoDICEPolicy, MlpPolicy


def advantage(
    reward: th.Tensor,
    nu: th.Tensor,
    next_nu: th.Tensor,
    terminations: th.Tensor,
    gamma: float | th.Tensor,
    into_absorbing: th.Tensor | None = None,
) -> th.Tensor:
    """A_nu(s, a) = r(s, a) + gamma * nu(s') - nu(s) (Eq. 11), no bootstrap after a terminal state: five (B,) -> (B,),
    or for K batched members (K, B) each with gamma (K, 1).

    With absorbing states nothing terminates and the absorbing state's nu is bootstrapped instead. ``into_absorbing``
    (B,) bool: transitions whose advantage is -inf (weight 0), see :meth:`DemoDICE._reward`.
    """
    adv = reward + gamma * (1.0 - terminations) * next_nu - nu
    return adv if into_absorbing is None else th.where(into_absorbing, -math.inf, adv)


#: Where the absorbing state's reward comes from (see :class:`DemoDICE`).
ABSORBING_REWARDS = ("exact", "discriminator")
#: The discriminator's action input (see :class:`DemoDICE`).
DISCRIMINATOR_ACTION_INPUTS = ("raw", "scaled")
#: Added to the action standard deviations of ``discriminator_action_input="scaled"``, as to the observations'.
ACTION_SCALE_EPS = 1e-3


def absorbing_log_ratio(expert_absorbing: th.Tensor, union_absorbing: th.Tensor) -> float:
    """Exact r = log d^E/d^U of the absorbing state, a single point: the log ratio of its frequencies in the two sets.

    expert_absorbing (N_E,), union_absorbing (N_U,) bool -> a float; -inf when D^E never reaches it, nan when D^U
    holds no absorbing row (nothing to set).
    """
    expert, union = expert_absorbing.float().mean().item(), union_absorbing.float().mean().item()
    if union == 0.0:
        return math.nan
    return math.log(expert / union) if expert > 0.0 else -math.inf


def nu_loss_terms(initial_nu: th.Tensor, adv: th.Tensor, alpha: float, gamma: float) -> tuple[th.Tensor, th.Tensor]:
    """The two terms of L~(nu; r), Eq. 17, on a batch; their sum is the loss. initial_nu (B0,), adv (B,) -> 2 scalars.

    (1 - gamma) * E_{p0}[nu(s0)] and (1 + alpha) * log E_{D^U}[exp(A_nu / (1 + alpha))], the expectation taken as
    logsumexp minus log B so the gradient is a softmax, bounded by 1 (the stable form of Eq. 16).
    """
    initial_term = (1.0 - gamma) * initial_nu.mean()
    log_mean_exp = th.logsumexp(adv / (1.0 + alpha), dim=0) - math.log(adv.shape[0])
    return initial_term, (1.0 + alpha) * log_mean_exp


def actor_loss(log_prob: th.Tensor, adv: th.Tensor, alpha: float) -> tuple[th.Tensor, th.Tensor]:
    """Weighted BC, Eq. 20: -sum_i w_i log pi(a_i|s_i) / sum_i w_i with w = exp(A_nu / (1 + alpha)), detached.

    log_prob (B,), adv (B,) -> (loss scalar, weights (B,) normalised to mean 1).
    """
    weights = self_normalized_weights(adv / (1.0 + alpha))
    return weighted_log_likelihood(log_prob, weights), weights


def split_episodes(scores: np.ndarray, episode_ids: np.ndarray) -> np.ndarray:
    """Which rows' episodes sit in the upper of two groups of episode-mean scores: (N,), (N,) int -> (N,) bool.

    ``scores`` are Eq. 20's exponents A_nu / (1 + alpha) (-inf for a row of weight 0, left out of its episode's
    mean); ``episode_ids`` name each row's episode. The episodes' mean scores are split in two at the threshold that
    maximises the between-group variance, each episode counted by its number of finite rows (Otsu's rule: no
    parameter, no labels). An episode with no finite row is in the lower group; with fewer than two distinct means
    there is nothing to split and every row is kept.
    """
    _, episode = np.unique(episode_ids, return_inverse=True)
    finite = np.isfinite(scores)
    counts = np.bincount(episode, weights=finite.astype(np.float64))
    sums = np.bincount(episode, weights=np.where(finite, scores, 0.0).astype(np.float64))
    scored = counts > 0
    means = np.where(scored, sums / np.maximum(counts, 1.0), -np.inf)
    order = np.argsort(means[scored])
    sorted_means, sorted_counts = means[scored][order], counts[scored][order]
    if len(sorted_means) < 2 or sorted_means[0] == sorted_means[-1]:
        return np.ones(len(scores), dtype=bool)
    below_n, below_sum = np.cumsum(sorted_counts)[:-1], np.cumsum(sorted_counts * sorted_means)[:-1]
    above_n, above_sum = sorted_counts.sum() - below_n, (sorted_counts * sorted_means).sum() - below_sum
    between = below_n * above_n * (below_sum / below_n - above_sum / above_n) ** 2
    between[sorted_means[1:] == sorted_means[:-1]] = -1.0  # a threshold must fall between two distinct means
    cut = int(np.argmax(between))
    threshold = 0.5 * (sorted_means[cut] + sorted_means[cut + 1])
    return (means > threshold)[episode]


def weight_source_sums(weights: th.Tensor, source: th.Tensor) -> th.Tensor:
    """[sum w, count] over expert-labelled then non-expert-labelled rows: weights (B,), source (B,) int8 -> (4,)."""
    expert = (source == SOURCE_EXPERT).float()
    non_expert = (source == SOURCE_NON_EXPERT).float()
    return th.stack([(weights * expert).sum(), expert.sum(), (weights * non_expert).sum(), non_expert.sum()])


def _is_count(value: object) -> bool:
    """An int (not a bool) >= 0."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and bool(value >= 0)


class DemoDICE(OfflineAlgorithm):
    """DemoDICE (Kim et al., "DemoDICE: Offline Imitation Learning with Supplementary Imperfect Demonstrations",
    ICLR 2022; official code https://github.com/KAIST-AILab/imitation-dice).

    Each step trains, from the same pre-update parameters and three independent batches (initial states, expert,
    union): the discriminator c by Eq. 13 with a gradient penalty; nu by the stable convex objective Eq. 17 on the
    reward r of Eq. 14 (no gradient into c) plus a zero-centred gradient penalty on nu; the actor by weighted BC,
    Eq. 20. Defaults are the paper's (Table 1); the official code's values are reachable by arguments
    (``batch_size=512, discriminator_gradient_penalty=0.1, alpha=0.0, absorbing=False, learning_rate=3e-4``).
    As in the official code, Eq. 17 is estimated with the sampled s' of each transition inside the exponential:
    exact for deterministic transitions, biased (Jensen) under stochastic ones.

    The absorbing state (``absorbing=True``, the default) is one point, so ``absorbing_reward="exact"`` (default) takes
    its r as the exact log ratio of its frequencies in D^E and D^U instead of reading it off c: c and nu are smooth
    and the absorbing point (zeros, flag 1) sits at the normalised data mean, next to the expert's states, so they
    rate it like an expert state and falling becomes a jump back to expert value (measured in docs/findings.md).
    When D^E never
    terminates this r is -inf, its value too, and the weight of every transition into the absorbing state is 0, as at
    the optimum of Eq. 17 (d^*(absorbing) = 0 forces zero flow into it). ``absorbing_reward="discriminator"`` is the
    official code's c everywhere.

    ``pretrain_discriminator_steps=0`` (default) trains c jointly with nu and the actor: the paper's results come
    from the official code, which trains jointly, and the paper gives no pretraining length to copy. With
    ``pretrain_discriminator_steps=K`` the first K updates of the model (counted by ``_n_updates``, across ``learn``
    calls and ``save``/``load``) train only c, which is then frozen: the paper's "pretrained" r (section 3.2), so nu
    minimises one fixed convex objective. These K updates are part of ``learn()``'s ``total_timesteps``: one
    timestep is one gradient step, whatever it trains.

    :param policy: ``"MlpPolicy"`` or a :class:`DemoDICEPolicy` subclass
    :param env: the env (id or instance)
    :param expert_data: the expert demonstrations D^E
    :param imperfect_data: the imperfect demonstrations D^I
    :param alpha: weight of KL(d || d^U) in Eq. 5 (paper 0.05; official code 0.0 at HEAD)
    :param gamma: discount factor
    :param learning_rate: the actor's learning rate, float or schedule (paper 3e-5; official code 3e-4)
    :param critic_learning_rate: nu's learning rate, float or schedule
    :param discriminator_learning_rate: c's learning rate, float or schedule
    :param batch_size: size of each of the initial-state, expert and union batches (paper 256; official code 512)
    :param discriminator_gradient_penalty: coefficient of the WGAN-GP penalty on r (paper 10; official code 0.1)
    :param nu_gradient_penalty: coefficient of the squared gradient norm of nu (paper and official code 1e-4)
    :param pretrain_discriminator_steps: train c alone for this many first updates, then freeze it (0: joint)
    :param absorbing_reward: ``"exact"`` (the absorbing state's r from frequencies) or ``"discriminator"`` (from c)
    :param discriminator_action_input: ``"raw"`` (the paper: c sees concat(s, a)) or ``"scaled"`` (a departure, an
        option: c sees each action dimension divided by its standard deviation in D^I, so actions weigh in c and in
        its gradient penalty as much as the normalised states do)
    :param expert_bc_coef: weight of a BC term on D^E added to Eq. 20's actor loss, ``-coef * mean log pi(a|s)`` over
        the expert batch the step already draws (0, the default, is the paper; a departure, an option)
    :param episode_split_every: 0 (the default) is the paper's Eq. 20 on every union row. N > 0, a departure, an
        option: at the first actor update and every N updates after it, Eq. 20's score A_nu / (1 + alpha) is read on
        every union row with the current c and nu, and :func:`split_episodes` sorts D^U's episodes into two groups by
        their mean score (no labels); until the next split the actor's weights are 0 on the rows of the lower group's
        episodes (a batch with no row of the upper group of nonzero weight keeps Eq. 20's weights). c and nu train as
        in the paper.
        Each split is one pass over D^U (records ``train/split_episodes_kept``, the share of D^U's episodes kept)
    :param episode_split_warmup: with ``episode_split_every`` = N, the actor updates W before the first split (a
        departure of that option, an option itself). 0, the default, splits at the first actor update, with an untrained
        c and nu; W > 0 keeps Eq. 20's weights on every row for the first W actor updates and splits at W, W + N,
        W + 2N, ...
    :param kwargs: see :class:`~sb3_demodice.common.offline_algorithm.OfflineAlgorithm` (``absorbing``,
        ``normalize_observations``, ``policy_kwargs``, ...); absorbing states are on by default
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: DemoDICEPolicy
    optimizer_names: ClassVar[tuple[str, ...]] = ("actor", "nu", "discriminator")
    nu_optimizer: th.optim.Optimizer
    nu_lr_schedule: Schedule
    discriminator_optimizer: th.optim.Optimizer
    discriminator_lr_schedule: Schedule
    absorbing_default: ClassVar[bool] = True

    def __init__(
        self,
        policy: str | type[DemoDICEPolicy],
        env: GymEnv | str | None,
        expert_data: DataSource | None = None,
        imperfect_data: DataSource | None = None,
        alpha: float = 0.05,
        gamma: float = 0.99,
        learning_rate: float | Schedule = 3e-5,
        critic_learning_rate: float | Schedule = 3e-4,
        discriminator_learning_rate: float | Schedule = 3e-4,
        batch_size: int = 256,
        discriminator_gradient_penalty: float = 10.0,
        nu_gradient_penalty: float = 1e-4,
        pretrain_discriminator_steps: int = 0,
        absorbing_reward: str = "exact",
        discriminator_action_input: str = "raw",
        expert_bc_coef: float = 0.0,
        episode_split_every: int = 0,
        episode_split_warmup: int = 0,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        if alpha < 0 or not 0.0 <= gamma < 1.0:
            raise ValueError(f"Need alpha >= 0 and 0 <= gamma < 1, got alpha={alpha}, gamma={gamma}.")
        if discriminator_gradient_penalty < 0 or nu_gradient_penalty < 0 or pretrain_discriminator_steps < 0:
            raise ValueError("Gradient penalty coefficients and pretrain_discriminator_steps must be >= 0.")
        if not expert_bc_coef >= 0:
            raise ValueError(f"expert_bc_coef must be >= 0 (0: the paper's actor loss), got {expert_bc_coef}.")
        if not _is_count(episode_split_every):
            raise ValueError(
                "episode_split_every must be an int >= 0 (0: the paper's actor weights on every row), "
                f"got {episode_split_every!r}."
            )
        if not _is_count(episode_split_warmup) or (episode_split_warmup and not episode_split_every):
            raise ValueError(
                "episode_split_warmup must be an int >= 0, and above 0 only with episode_split_every > 0 (it delays the "
                f"first split), got episode_split_warmup={episode_split_warmup!r}, "
                f"episode_split_every={episode_split_every!r}."
            )
        if absorbing_reward not in ABSORBING_REWARDS:
            raise ValueError(f"absorbing_reward must be one of {ABSORBING_REWARDS}, got {absorbing_reward!r}.")
        if discriminator_action_input not in DISCRIMINATOR_ACTION_INPUTS:
            raise ValueError(
                f"discriminator_action_input must be one of {DISCRIMINATOR_ACTION_INPUTS}, got {discriminator_action_input!r}."
            )
        super().__init__(
            policy, env, expert_data, imperfect_data, learning_rate, batch_size, _init_setup_model=_init_setup_model, **kwargs
        )
        self.alpha = alpha
        self.gamma = gamma
        self.critic_learning_rate = critic_learning_rate
        self.discriminator_learning_rate = discriminator_learning_rate
        self.discriminator_gradient_penalty = discriminator_gradient_penalty
        self.nu_gradient_penalty = nu_gradient_penalty
        self.pretrain_discriminator_steps = pretrain_discriminator_steps
        self.absorbing_reward = absorbing_reward
        self.discriminator_action_input = discriminator_action_input
        self.expert_bc_coef = expert_bc_coef
        self.episode_split_every = int(episode_split_every)
        self.episode_split_warmup = int(episode_split_warmup)
        self._kept_rows: th.Tensor | None = None
        self._absorbing_log_ratio = math.nan
        self._weight_sums: th.Tensor | None = None
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self.nu_optimizer, self.nu_lr_schedule = self._make_optimizer(self.policy.nu.parameters(), self.critic_learning_rate)
        self.discriminator_optimizer, self.discriminator_lr_schedule = self._make_optimizer(
            self.policy.discriminator.parameters(), self.discriminator_learning_rate
        )
        self._weight_sums = None
        if self.discriminator_action_input == "scaled" and isinstance(self.imperfect_data, Transitions):
            scale = self.policy.net_action(self.imperfect_data.actions).astype(np.float64).std(axis=0) + ACTION_SCALE_EPS
            self.policy.discriminator.action_scale.copy_(th.as_tensor(scale, dtype=th.float32))

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_weight_sums", "_absorbing_log_ratio", "_kept_rows"]

    def _prepare_buffers(self) -> None:
        super()._prepare_buffers()
        self._kept_rows = None
        self._absorbing_log_ratio = math.nan
        if self.absorbing and self.absorbing_reward == "exact":
            self._absorbing_log_ratio = absorbing_log_ratio(
                self.expert_buffer.absorbing_rows(), self.union_buffer.absorbing_rows()
            )

    def _reward(self, union: TransitionBatch, union_logits: th.Tensor) -> tuple[th.Tensor, th.Tensor | None]:
        """Eq. 14 on the union batch (detached), with the exact absorbing reward where it applies.

        Returns (reward (B,), mask (B,) of the transitions into the absorbing state whose advantage is -inf, or None).
        """
        reward = discriminator_reward(union_logits)
        if math.isnan(self._absorbing_log_ratio):
            return reward, None
        if self._absorbing_log_ratio == -math.inf:
            return reward, is_absorbing(union.next_observations)
        return th.where(is_absorbing(union.observations), self._absorbing_log_ratio, reward), None

    def union_scores(self, chunk: int = 65_536) -> th.Tensor:
        """Eq. 20's exponent A_nu / (1 + alpha) on every union buffer row, with the current c and nu: (size,), on the
        model's device, -inf where the weight is 0 (see :meth:`_reward`). One pass over D^U, ``chunk`` rows at a time."""
        buffer, scores = self.union_buffer, []
        with th.no_grad():
            for start in range(0, len(buffer), chunk):
                batch = buffer.rows(th.arange(start, min(start + chunk, len(buffer)), device=self.device))
                reward, into_absorbing = self._reward(batch, self.policy.discriminator(batch.observations, batch.actions))
                nu, next_nu = self.policy.nu(batch.observations), self.policy.nu(batch.next_observations)
                scores.append(advantage(reward, nu, next_nu, batch.terminations, self.gamma, into_absorbing))
        return th.cat(scores) / (1.0 + self.alpha)

    def _split(self) -> None:
        """Sort D^U's episodes by :func:`split_episodes` on :meth:`union_scores`; the actor weighs the kept rows only."""
        kept = split_episodes(self.union_scores().cpu().numpy(), self.union_buffer.episode_ids)
        self._kept_rows = th.as_tensor(kept, device=self.device)
        _, first = np.unique(self.union_buffer.episode_ids, return_index=True)
        self._record("train/split_episodes_kept", th.tensor(float(kept[first].mean())))

    # ------------------------------------------------------------------ losses on batches

    def _discriminator_terms(self, expert: TransitionBatch, union: TransitionBatch) -> DiscriminatorTerms:
        """Eq. 13 with its gradient penalty on one expert and one union batch; records the discriminator's figures."""
        terms = discriminator_step(self.policy.discriminator, expert, union, self.discriminator_gradient_penalty, self.rng)
        for key, value in terms.figures().items():
            self._record(key, value)
        return terms

    def _nu_loss(
        self, expert: TransitionBatch, union: TransitionBatch, reward: th.Tensor, into_absorbing: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """Eq. 17 plus the gradient penalty on nu; returns (loss, advantage (B,) with nu's graph).

        ``into_absorbing`` (B,) bool: see :func:`advantage`.
        """
        b = union.observations.shape[0]
        nu = self.policy.nu
        points = union.observations
        if self.nu_gradient_penalty > 0:
            # Penalty at union states and expert/union interpolations of s and s'; nu(s) is read off the same pass.
            interpolations = [
                interpolate(expert.observations, union.observations, self.rng),
                interpolate(expert.next_observations, union.next_observations, self.rng),
            ]
            points = th.cat([points, *interpolations]).requires_grad_(True)
        nu_points = nu(points)
        initial_and_next = nu(th.cat([self.union_buffer.sample_initial(b), union.next_observations]))
        adv = advantage(reward, nu_points[:b], initial_and_next[b:], union.terminations, self.gamma, into_absorbing)
        initial_term, log_mean_exp_term = nu_loss_terms(initial_and_next[:b], adv, self.alpha, self.gamma)
        loss = initial_term + log_mean_exp_term
        self._record("train/nu_loss", loss)
        self._record("train/nu_initial_term", initial_term)
        self._record("train/nu_log_mean_exp_term", log_mean_exp_term)
        if self.nu_gradient_penalty > 0:
            grad_penalty = input_gradient_penalty(nu_points, points, target=0.0, squared_norm=True)
            self._record("train/nu_grad_penalty", grad_penalty)
            loss = loss + self.nu_gradient_penalty * grad_penalty
        return loss, adv

    def _actor_loss(
        self, expert: TransitionBatch, union: TransitionBatch, adv: th.Tensor, kept: th.Tensor | None = None
    ) -> th.Tensor:
        """Eq. 20 on the union batch, plus ``expert_bc_coef`` times BC's loss on the expert batch; records the loss and
        the weights' figures (and ``train/expert_nll``, -mean log pi on the expert batch, when the BC term is on).

        ``kept`` (B,) bool: with ``episode_split_every``, the batch rows of kept episodes; the others weigh 0. A batch
        with no kept row of nonzero weight (only rows into the absorbing state kept, or none) keeps Eq. 20's weights."""
        log_prob = self.policy.actor.log_prob(union.observations, union.actions)
        adv = adv.detach()
        if kept is not None:  # no device sync
            usable = kept & th.isfinite(adv)
            adv = th.where(usable | ~usable.any(), adv, -math.inf)
        loss, weights = actor_loss(log_prob, adv, self.alpha)
        if self.expert_bc_coef > 0:
            expert_nll = -self.policy.actor.log_prob(expert.observations, expert.actions).mean()
            self._record("train/expert_nll", expert_nll)
            loss = loss + self.expert_bc_coef * expert_nll
        probs = weights / weights.shape[0]
        self._record("train/actor_loss", loss)
        self._record("train/w_max", weights.max())
        # Entropy of the batch's weight distribution over log B: 1 is uniform weights, 0 one transition.
        self._record("train/w_entropy", -(probs * th.log(probs.clamp_min(1e-30))).sum() / math.log(weights.shape[0]))
        sums = weight_source_sums(weights, union.source)
        self._weight_sums = sums if self._weight_sums is None else self._weight_sums + sums
        return loss

    # ------------------------------------------------------------------ training

    def train(self, gradient_steps: int, batch_size: int) -> None:
        for _ in range(gradient_steps):
            expert = self.expert_buffer.sample(batch_size)
            union_idx = self.union_buffer.sample_indices(batch_size)
            union = self.union_buffer.rows(union_idx)
            if self._n_updates < self.pretrain_discriminator_steps:
                self._optimize(self._discriminator_terms(expert, union).loss, "discriminator")
                continue
            losses: list[th.Tensor] = []
            names: tuple[str, ...] = ()
            if self.pretrain_discriminator_steps == 0:
                disc = self._discriminator_terms(expert, union)
                union_logits, losses, names = disc.union_logits.detach(), [disc.loss], ("discriminator",)
            else:  # pretrained, now frozen
                with th.no_grad():
                    union_logits = self.policy.discriminator(union.observations, union.actions)
            reward, into_absorbing = self._reward(union, union_logits)  # Eq. 14, detached: no gradient into c
            nu_loss, adv = self._nu_loss(expert, union, reward, into_absorbing)
            kept = None
            if self.episode_split_every:
                since = self._n_updates - self.pretrain_discriminator_steps - self.episode_split_warmup
                if since >= 0 and (self._kept_rows is None or since % self.episode_split_every == 0):
                    self._split()
                if self._kept_rows is not None:  # None in the warm-up: Eq. 20 on every row
                    kept = self._kept_rows[union_idx]
            losses += [nu_loss, self._actor_loss(expert, union, adv, kept)]
            self._optimize(th.stack(losses).sum(), *names, "nu", "actor")

    def _dump_logs(self) -> None:
        """Add ``train/w_expert_ratio``: mean weight on expert-labelled over non-expert-labelled union transitions.

        Pooled over the log interval from on-device sums; left out when either label was never sampled.
        """
        if self._weight_sums is not None:
            expert_sum, expert_n, other_sum, other_n = self._weight_sums.tolist()
            if expert_n > 0 and other_n > 0 and other_sum > 0:
                self.logger.record("train/w_expert_ratio", (expert_sum * other_n) / (other_sum * expert_n))
            self._weight_sums = None
        super()._dump_logs()
