"""One batched gradient step of each algorithm: the standalone ``train`` step of K members at once.

Each member draws its randomness from its own ``rng`` in the order its standalone ``train`` does (:meth:`draw`),
then one forward/backward pass serves all K (:meth:`loss`): the loss is the sum of the members' losses, whose
networks are disjoint, so each member's gradient is that of its own loss. Shapes: K members, B = batch size,
D = network observation width, A = action dim, F = D + A.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar, NamedTuple, cast

import numpy as np
import torch as th
from torch.nn import functional as nnf

from sb3_demodice.batched.stacked import StackedParameters, stacked_forward
from sb3_demodice.bc import BC
from sb3_demodice.common.buffers import TransitionBuffer, is_absorbing
from sb3_demodice.common.losses import discriminator_reward
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.common.policies import _HALF_LOG_2PI, LOG_STD_MAX, LOG_STD_MIN, MEAN_MAX, MEAN_MIN
from sb3_demodice.data.transitions import SOURCE_EXPERT, SOURCE_NON_EXPERT, Transitions
from sb3_demodice.demodice import DemoDICE
from sb3_demodice.demodice.demodice import advantage, split_episodes
from sb3_demodice.iswbc import ISWBC
from sb3_demodice.valuedice import ValueDICE
from sb3_demodice.valuedice.valuedice import _log

Draws = dict[str, th.Tensor]
Records = dict[str, th.Tensor]


class BatchedUpdate:
    """The batched step of one algorithm for K member models that share data, architecture and control flow.

    :param models: the K members (already set up, with data)
    :param params: their stacked parameters
    """

    algorithm: ClassVar[type[OfflineAlgorithm]]
    #: Settings that may differ between members (they change no shape and no control flow).
    per_member: ClassVar[tuple[str, ...]] = ()
    #: Settings that must be equal (they change shapes, which batches are drawn, or the control flow).
    shared: ClassVar[tuple[str, ...]] = ("batch_size", "normalize_observations", "absorbing")

    def __init__(self, models: Sequence[OfflineAlgorithm], params: StackedParameters) -> None:
        self.models = list(models)
        self.params = params
        lead = models[0]
        self.device = lead.device
        self.batch_size = lead.batch_size
        self._position = {id(m): i for i, m in enumerate(models)}
        self.expert, self.union = member_buffers(models)
        self.actor = lead.policy.actor
        with th.no_grad():
            # log pi's parameter-free parts, once per transition: atanh(a) and the tanh Jacobian term (N, A), (N,)
            self._atanh = {id(b): _atanh(b.actions) for b in (self.expert, self.union)}
            eps = self.actor.distribution.epsilon if hasattr(self.actor, "distribution") else 0.0
            self._log_jacobian = {id(b): th.log(1 - b.actions.square() + eps).sum(dim=1) for b in (self.expert, self.union)}

    @classmethod
    def validate(cls, models: Sequence[OfflineAlgorithm]) -> None:
        """Raise a clear error where members differ in a way this step can not batch (beyond :attr:`shared`)."""

    def hyper(self, name: str) -> th.Tensor:
        """Each member's value of a setting as a (K, 1) tensor on the device."""
        return th.tensor([[float(getattr(m, name))] for m in self.models], device=self.device)

    def draw(self, model: OfflineAlgorithm) -> Draws:
        """One member's random draws of one step, from its ``rng`` in its standalone order."""
        raise NotImplementedError

    def loss(self, draws: Draws, n_updates: int) -> tuple[th.Tensor, tuple[str, ...], Records]:
        """(sum of the members' losses, the optimizers to step, per-member records (K,)) for stacked draws (K, ...)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ shared pieces

    def _indices(self, model: OfflineAlgorithm, buffer: MemberBuffers, initial: bool = False) -> th.Tensor:
        """Member ``model``'s batch indices into ``buffer`` (its own rows), as its standalone ``sample`` draws them."""
        i = self._position[id(model)]
        offsets, sizes = (buffer.initial_offsets, buffer.initial_sizes) if initial else (buffer.offsets, buffer.sizes)
        return th.randint(0, sizes[i], (self.batch_size,), device=self.device, generator=model.rng) + offsets[i]

    def _eps(self, model: OfflineAlgorithm, *shape: int) -> th.Tensor:
        return th.rand(self.batch_size, *shape, device=self.device, generator=model.rng)

    def _perm(self, model: OfflineAlgorithm) -> th.Tensor:
        return th.randperm(self.batch_size, device=self.device, generator=model.rng)

    def net(self, module: th.nn.Module, x: th.Tensor) -> th.Tensor:
        return stacked_forward(module, self.params, x)

    def member_net(self, name: str) -> th.nn.Module:
        """``policy.<name>.net`` of the lead member (``"nu"``, ``"discriminator"``): the module the stack runs."""
        net = self.models[0].policy.get_submodule(name).get_submodule("net")
        return net

    def actor_dist_params(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The squashed actor's mean and log-std for all members: obs (K, N, D) -> two (K, N, A)."""
        latent = self.net(self.actor.latent, obs)
        mean = self.net(self.actor.mu, latent).clamp(MEAN_MIN, MEAN_MAX)
        head = self.actor.log_std
        if isinstance(head, th.nn.Linear):
            log_std = self.net(head, latent)
        else:
            assert isinstance(head, th.Tensor)  # the state-independent log-std vector
            log_std = self.params.leaf(head).unsqueeze(1).expand_as(mean)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def actor_log_prob(self, buffer: MemberBuffers, idx: th.Tensor) -> th.Tensor:
        """log pi(a|s) of the squashed actor at rows ``idx`` (K, B) of ``buffer``: (K, B)."""
        mean, log_std = self.actor_dist_params(buffer.observations[idx])
        z = (self._atanh[id(buffer)][idx] - mean) * th.exp(-log_std)
        gaussian = -0.5 * z.square() - log_std - _HALF_LOG_2PI
        return gaussian.sum(dim=-1) - self._log_jacobian[id(buffer)][idx]

    def discriminator_inputs(self, buffer: MemberBuffers, idx: th.Tensor) -> th.Tensor:
        """c's input concat(s, a / action_scale) at rows ``idx`` (K, B) of ``buffer``, each member with its own
        :attr:`~sb3_demodice.common.policies.Discriminator.action_scale`: (K, B, D + A)."""
        scale = th.stack([m.policy.get_submodule("discriminator").get_buffer("action_scale") for m in self.models])
        scale = scale.unsqueeze(1)
        return th.cat([buffer.observations[idx], buffer.actions[idx] / scale], dim=-1)

    def discriminator_terms(self, draws: Draws, coef: th.Tensor | None) -> tuple[th.Tensor, ...]:
        """Eq. 13 plus the WGAN-GP penalty on r (:func:`~sb3_demodice.common.losses.discriminator_objective`).

        Returns (loss, cross entropy, penalty, accuracy) as (K,) each and the union logits (K, B).
        """
        disc = self.member_net("discriminator")
        e, u = draws["expert_idx"], draws["union_idx"]
        expert_in, union_in = self.discriminator_inputs(self.expert, e), self.discriminator_inputs(self.union, u)
        b = self.batch_size
        logits = self.net(disc, th.cat([expert_in, union_in], dim=1)).squeeze(-1)
        expert_logits, union_logits = logits[:, :b], logits[:, b:]
        penalty = th.zeros(len(self.models), device=self.device)
        if coef is not None:
            shuffled = union_in.gather(1, draws["shuffle"].unsqueeze(-1).expand_as(union_in))
            points = th.cat(
                [
                    _interpolate(expert_in, union_in, draws["disc_eps_a"]),
                    _interpolate(union_in, shuffled, draws["disc_eps_b"]),
                ],
                dim=1,
            ).requires_grad_(True)
            reward = discriminator_reward(self.net(disc, points).squeeze(-1))
            grad = th.autograd.grad(reward.sum(), points, create_graph=True)[0]
            penalty = (grad.norm(dim=-1) - 1.0).square().mean(dim=-1)
        cross_entropy = nnf.binary_cross_entropy_with_logits(
            expert_logits, th.ones_like(expert_logits), reduction="none"
        ).mean(dim=-1) + nnf.binary_cross_entropy_with_logits(
            union_logits, th.zeros_like(union_logits), reduction="none"
        ).mean(dim=-1)
        loss = cross_entropy if coef is None else cross_entropy + coef.squeeze(-1) * penalty
        accuracy = 0.5 * ((expert_logits > 0).float().mean(dim=-1) + (union_logits < 0).float().mean(dim=-1))
        return loss, cross_entropy, penalty, accuracy, union_logits

    def _draw_discriminator(self, model: OfflineAlgorithm, draws: Draws, coef: float) -> None:
        if coef > 0:
            draws["shuffle"] = self._perm(model)
            draws["disc_eps_a"] = self._eps(model, 1)
            draws["disc_eps_b"] = self._eps(model, 1)


class MemberBuffers(NamedTuple):
    """The members' transitions in one set of tensors: member i's rows are ``offsets[i]:offsets[i] + sizes[i]``.

    Members on the same data (equal fingerprints and normaliser) share their rows. Fields as
    :class:`~sb3_demodice.common.buffers.TransitionBuffer`'s, N = all rows.
    """

    observations: th.Tensor  # (N, D)
    actions: th.Tensor  # (N, A)
    next_observations: th.Tensor  # (N, D)
    terminations: th.Tensor  # (N,)
    source: th.Tensor  # (N,) int8
    initial_observations: th.Tensor  # (N0, D)
    offsets: list[int]
    sizes: list[int]
    initial_offsets: list[int]
    initial_sizes: list[int]


def member_buffers(models: Sequence[OfflineAlgorithm]) -> tuple[MemberBuffers, MemberBuffers]:
    """Each member's expert and union buffers (its ``_prepare_buffers``), gathered into two :class:`MemberBuffers`."""
    unique: dict[Any, int] = {}
    owners: list[OfflineAlgorithm] = []
    slot = []
    for model in models:
        expert, imperfect = model.expert_data, model.imperfect_data
        key = (
            expert.fingerprint() if isinstance(expert, Transitions) else id(expert),
            imperfect.fingerprint() if isinstance(imperfect, Transitions) else id(imperfect),
            model.policy.obs_mean.cpu().numpy().tobytes(),
            model.policy.obs_std.cpu().numpy().tobytes(),
        )
        if key not in unique:
            unique[key] = len(owners)
            owners.append(model)
            model._prepare_buffers()
        else:  # the same data: its buffers are the owner's (its own ``_absorbing_log_ratio`` too)
            owner = owners[unique[key]]
            model.expert_buffer, model.union_buffer = owner.expert_buffer, owner.union_buffer
            if hasattr(owner, "_absorbing_log_ratio"):
                model._absorbing_log_ratio = owner._absorbing_log_ratio  # type: ignore[attr-defined]
        slot.append(unique[key])

    def gather(buffers: list[TransitionBuffer]) -> MemberBuffers:
        sizes = [len(b) for b in buffers]
        initial_sizes = [len(b.initial_observations) for b in buffers]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int).tolist()
        initial_starts = np.concatenate([[0], np.cumsum(initial_sizes)[:-1]]).astype(int).tolist()
        rows = [b.all_rows() for b in buffers]  # one network-layout pass per buffer for all fields

        def cat(parts: list[th.Tensor]) -> th.Tensor:
            return parts[0] if len(parts) == 1 else th.cat(parts)

        return MemberBuffers(
            cat([r.observations for r in rows]), cat([r.actions for r in rows]), cat([r.next_observations for r in rows]),
            cat([r.terminations for r in rows]), cat([r.source for r in rows]),
            cat([b.initial_observations for b in buffers]), [starts[j] for j in slot], [sizes[j] for j in slot],
            [initial_starts[j] for j in slot], [initial_sizes[j] for j in slot],
        )  # fmt: skip

    return gather([m.expert_buffer for m in owners]), gather([m.union_buffer for m in owners])


def _atanh(x: th.Tensor) -> th.Tensor:
    return 0.5 * (x.log1p() - (-x).log1p())


def _interpolate(a: th.Tensor, b: th.Tensor, eps: th.Tensor) -> th.Tensor:
    """eps * a + (1 - eps) * b with per-member, per-row eps (K, B, 1...) (:func:`~sb3_demodice.common.losses.interpolate`)."""
    return eps * a + (1 - eps) * b


def _all_or_none_positive(models: Sequence[OfflineAlgorithm], name: str, changes: str = "the random draws") -> bool:
    positive = {getattr(m, name) > 0 for m in models}
    if len(positive) != 1:
        raise ValueError(f"Members differ in whether {name} is 0, which changes {changes} of a step: batch them separately.")
    return positive.pop()


# ---------------------------------------------------------------------------------------------------- DemoDICE


#: What ``expert_bc_coef`` being 0 or not changes in a DemoDICE step (its members must agree on it).
BC_TERM_CHANGES = "the actor loss's terms and records"


class BatchedDemoDICE(BatchedUpdate):
    """:meth:`DemoDICE.train` for K members."""

    algorithm = DemoDICE
    per_member = (
        "alpha", "gamma", "learning_rate", "critic_learning_rate", "discriminator_learning_rate",
        "discriminator_gradient_penalty", "nu_gradient_penalty", "expert_bc_coef",
    )  # fmt: skip
    shared = (
        *BatchedUpdate.shared, "pretrain_discriminator_steps", "absorbing_reward",
        "episode_split_every", "episode_split_warmup",
    )  # fmt: skip

    @classmethod
    def validate(cls, models: Sequence[OfflineAlgorithm]) -> None:
        _all_or_none_positive(models, "discriminator_gradient_penalty")
        _all_or_none_positive(models, "nu_gradient_penalty")
        _all_or_none_positive(models, "expert_bc_coef", changes=BC_TERM_CHANGES)

    def __init__(self, models: Sequence[DemoDICE], params: StackedParameters) -> None:
        super().__init__(models, params)
        self.disc_penalty = _all_or_none_positive(models, "discriminator_gradient_penalty")
        self.nu_penalty = _all_or_none_positive(models, "nu_gradient_penalty")
        self.alpha, self.gamma = self.hyper("alpha"), self.hyper("gamma")
        self.disc_coef = self.hyper("discriminator_gradient_penalty") if self.disc_penalty else None
        self.nu_coef = self.hyper("nu_gradient_penalty")
        self.expert_bc = _all_or_none_positive(models, "expert_bc_coef", changes=BC_TERM_CHANGES)
        self.expert_bc_coef = self.hyper("expert_bc_coef").squeeze(-1)
        # the exact absorbing reward of each member's data (nan: no absorbing row; -inf: D^E never reaches it)
        ratios = [m._absorbing_log_ratio for m in models]
        self.ratio_set = th.tensor([[math.isfinite(r)] for r in ratios], device=self.device)
        self.ratio = th.tensor([[r if math.isfinite(r) else 0.0] for r in ratios], device=self.device)
        self.ratio_into = th.tensor([[r == -math.inf] for r in ratios], device=self.device)
        self.any_ratio, self.any_into = bool(self.ratio_set.any()), bool(self.ratio_into.any())
        self.pretrain = models[0].pretrain_discriminator_steps
        self.weight_sums = th.zeros(len(models), 4, device=self.device)
        self.split_every, self.split_warmup = models[0].episode_split_every, models[0].episode_split_warmup
        self.kept: th.Tensor | None = None  # (K, N): member i's kept rows, from each model's own ``_kept_rows``
        if self.split_every and all(m._kept_rows is not None for m in models):
            self._gather_kept()

    def draw(self, model: DemoDICE) -> Draws:  # type: ignore[override]
        draws = {"expert_idx": self._indices(model, self.expert), "union_idx": self._indices(model, self.union)}
        if model._n_updates < self.pretrain or self.pretrain == 0:
            self._draw_discriminator(model, draws, model.discriminator_gradient_penalty)
        if model._n_updates < self.pretrain:
            return draws
        if self.nu_penalty:
            draws["nu_eps_a"], draws["nu_eps_b"] = self._eps(model, 1), self._eps(model, 1)
        draws["initial_idx"] = self._indices(model, self.union, initial=True)
        return draws

    def loss(self, draws: Draws, n_updates: int) -> tuple[th.Tensor, tuple[str, ...], Records]:
        records: Records = {}
        if n_updates < self.pretrain or self.pretrain == 0:
            disc_loss, cross_entropy, penalty, accuracy, union_logits = self.discriminator_terms(draws, self.disc_coef)
            records["train/discriminator_loss"] = cross_entropy
            records["train/discriminator_grad_penalty"] = penalty
            records["train/discriminator_accuracy"] = accuracy
            if n_updates < self.pretrain:
                return disc_loss.sum(), ("discriminator",), records
            names: tuple[str, ...] = ("discriminator",)
            union_logits, losses = union_logits.detach(), [disc_loss]
        else:
            u = draws["union_idx"]
            with th.no_grad():
                disc = self.member_net("discriminator")
                union_logits = self.net(disc, self.discriminator_inputs(self.union, u)).squeeze(-1)
            losses, names = [], ()
        nu_loss, adv = self._nu_loss(draws, union_logits, records)
        since = n_updates - self.pretrain - self.split_warmup  # the split's schedule (DemoDICE.train)
        if self.split_every and since >= 0 and (self.kept is None or since % self.split_every == 0):
            self._split(records)
        losses += [nu_loss, self._actor_loss(draws, adv, records)]
        return th.stack(losses).sum(), (*names, "nu", "actor"), records

    def _reward(
        self, union_logits: th.Tensor, union_obs: th.Tensor, union_next: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """Eq. 14 with each member's exact absorbing reward (:meth:`DemoDICE._reward`): (K, B) logits, (K, B, D) s and
        s' -> (reward (K, B), the transitions into the absorbing state whose advantage is -inf (K, B), or None)."""
        reward = discriminator_reward(union_logits)  # detached
        into_absorbing = None
        if self.any_into:
            into_absorbing = is_absorbing_rows(union_next) & self.ratio_into
        if self.any_ratio:
            reward = th.where(is_absorbing_rows(union_obs) & self.ratio_set, self.ratio, reward)
        return reward, into_absorbing

    def _split(self, records: Records, chunk: int = 65_536) -> None:
        """:meth:`DemoDICE._split` for every member: Eq. 20's score on each member's union rows with its c and nu
        (``chunk`` rows of each member at a time), :func:`split_episodes` on them; sets each model's ``_kept_rows``."""
        disc, nu = self.member_net("discriminator"), self.member_net("nu")
        offsets = th.tensor(self.union.offsets, device=self.device)[:, None]
        sizes = th.tensor(self.union.sizes, device=self.device)[:, None]
        parts = []
        with th.no_grad():
            for start in range(0, max(self.union.sizes), chunk):
                j = th.arange(start, min(start + chunk, max(self.union.sizes)), device=self.device)
                idx = offsets + th.minimum(j[None], sizes - 1)  # (K, c); a shorter member repeats its last row
                obs, next_obs = self.union.observations[idx], self.union.next_observations[idx]
                logits = self.net(disc, self.discriminator_inputs(self.union, idx)).squeeze(-1)
                reward, into_absorbing = self._reward(logits, obs, next_obs)
                nu_s, nu_next = self.net(nu, obs).squeeze(-1), self.net(nu, next_obs).squeeze(-1)
                adv = advantage(reward, nu_s, nu_next, self.union.terminations[idx], self.gamma, into_absorbing)
                parts.append(adv / (1.0 + self.alpha))
        scores = th.cat(parts, dim=1).cpu().numpy()
        shares = []
        for i, model in enumerate(cast(list[DemoDICE], self.models)):
            episode_ids = model.union_buffer.episode_ids
            kept = split_episodes(scores[i, : self.union.sizes[i]], episode_ids)
            model._kept_rows = th.as_tensor(kept, device=self.device)
            _, first = np.unique(episode_ids, return_index=True)
            shares.append(float(kept[first].mean()))
        self._gather_kept()
        records["train/split_episodes_kept"] = th.tensor(shares, device=self.device)

    def _gather_kept(self) -> None:
        """The members' ``_kept_rows`` in the stacked buffer's row space: (K, N) bool."""
        kept = th.zeros(len(self.models), len(self.union.observations), dtype=th.bool, device=self.device)
        for i, model in enumerate(cast(list[DemoDICE], self.models)):
            assert model._kept_rows is not None
            kept[i, self.union.offsets[i] : self.union.offsets[i] + self.union.sizes[i]] = model._kept_rows
        self.kept = kept

    def _nu_loss(self, draws: Draws, union_logits: th.Tensor, records: Records) -> tuple[th.Tensor, th.Tensor]:
        e, u, b = draws["expert_idx"], draws["union_idx"], self.batch_size
        nu = self.member_net("nu")
        union_obs, union_next = self.union.observations[u], self.union.next_observations[u]
        reward, into_absorbing = self._reward(union_logits, union_obs, union_next)  # Eq. 14, detached
        points = union_obs
        if self.nu_penalty:
            interpolations = [
                _interpolate(self.expert.observations[e], union_obs, draws["nu_eps_a"]),
                _interpolate(self.expert.next_observations[e], union_next, draws["nu_eps_b"]),
            ]
            points = th.cat([points, *interpolations], dim=1).requires_grad_(True)
        nu_points = self.net(nu, points).squeeze(-1)
        initial = self.union.initial_observations[draws["initial_idx"]]
        initial_and_next = self.net(nu, th.cat([initial, union_next], dim=1)).squeeze(-1)
        next_nu, terminations = initial_and_next[:, b:], self.union.terminations[u]
        adv = advantage(reward, nu_points[:, :b], next_nu, terminations, self.gamma, into_absorbing)
        initial_term = (1.0 - self.gamma.squeeze(-1)) * initial_and_next[:, :b].mean(dim=-1)
        log_mean_exp = (1.0 + self.alpha.squeeze(-1)) * (th.logsumexp(adv / (1.0 + self.alpha), dim=-1) - math.log(b))
        loss = initial_term + log_mean_exp
        records["train/nu_loss"] = loss
        records["train/nu_initial_term"] = initial_term
        records["train/nu_log_mean_exp_term"] = log_mean_exp
        if self.nu_penalty:
            grad = th.autograd.grad(nu_points.sum(), points, create_graph=True)[0]
            penalty = grad.square().sum(dim=-1).mean(dim=-1)
            records["train/nu_grad_penalty"] = penalty
            loss = loss + self.nu_coef.squeeze(-1) * penalty
        return loss, adv

    def _actor_loss(self, draws: Draws, adv: th.Tensor, records: Records) -> th.Tensor:
        u, b = draws["union_idx"], self.batch_size
        log_prob = self.actor_log_prob(self.union, u)
        adv = adv.detach()
        if self.kept is not None:  # the lower group's rows weigh 0, unless no kept row of the batch has a weight
            usable = self.kept.gather(1, u) & th.isfinite(adv)
            adv = th.where(usable | ~usable.any(dim=-1, keepdim=True), adv, -math.inf)
        weights = th.softmax(adv / (1.0 + self.alpha), dim=-1) * b
        loss = -(weights * log_prob).mean(dim=-1)
        if self.expert_bc:
            expert_nll = -self.actor_log_prob(self.expert, draws["expert_idx"]).mean(dim=-1)
            records["train/expert_nll"] = expert_nll
            loss = loss + self.expert_bc_coef * expert_nll
        probs = weights / b
        records["train/actor_loss"] = loss
        records["train/w_max"] = weights.max(dim=-1).values
        records["train/w_entropy"] = -(probs * th.log(probs.clamp_min(1e-30))).sum(dim=-1) / math.log(b)
        source = self.union.source[u]
        expert, non_expert = (source == SOURCE_EXPERT).float(), (source == SOURCE_NON_EXPERT).float()
        sums = th.stack([(weights * expert).sum(-1), expert.sum(-1), (weights * non_expert).sum(-1), non_expert.sum(-1)], -1)
        self.weight_sums += sums
        return loss

    def member_extras(self, i: int) -> dict[str, float]:
        """``train/w_expert_ratio`` of member i over the log interval (as :meth:`DemoDICE._dump_logs`)."""
        expert_sum, expert_n, other_sum, other_n = self.weight_sums[i].tolist()
        if expert_n > 0 and other_n > 0 and other_sum > 0:
            return {"train/w_expert_ratio": (expert_sum * other_n) / (other_sum * expert_n)}
        return {}

    def reset_extras(self) -> None:
        self.weight_sums.zero_()


def is_absorbing_rows(observations: th.Tensor) -> th.Tensor:
    """:func:`~sb3_demodice.common.buffers.is_absorbing` for (K, B, D) -> (K, B)."""
    return is_absorbing(observations.flatten(0, 1)).view(observations.shape[:-1])


# ---------------------------------------------------------------------------------------------------- BC(beta)


class BatchedBC(BatchedUpdate):
    """:meth:`BC.train` for K members; beta may differ, but must be 0 for all, 1 for all or inside (0, 1) for all."""

    algorithm = BC
    per_member = ("beta", "learning_rate")

    @classmethod
    def validate(cls, models: Sequence[OfflineAlgorithm]) -> None:
        if len({_beta_kind(m.beta) for m in models}) != 1:  # type: ignore[attr-defined]
            raise ValueError(
                "Members mix beta = 0, beta = 1 and 0 < beta < 1, which draw different batches: batch them apart."
            )

    def __init__(self, models: Sequence[BC], params: StackedParameters) -> None:
        super().__init__(models, params)
        self.kind = _beta_kind(models[0].beta)
        self.beta = self.hyper("beta").squeeze(-1)

    def draw(self, model: BC) -> Draws:  # type: ignore[override]
        draws = {}
        if self.kind != 0:
            draws["expert_idx"] = self._indices(model, self.expert)
        if self.kind != 1:
            draws["union_idx"] = self._indices(model, self.union)
        return draws

    def loss(self, draws: Draws, n_updates: int) -> tuple[th.Tensor, tuple[str, ...], Records]:
        records: Records = {}
        if self.kind == 0.5:
            e, u = draws["expert_idx"], draws["union_idx"]
            obs = th.cat([self.expert.observations[e], self.union.observations[u]], dim=1)
            mean, log_std = self.actor_dist_params(obs)
            atanh = th.cat([self._atanh[id(self.expert)][e], self._atanh[id(self.union)][u]], dim=1)
            jacobian = th.cat([self._log_jacobian[id(self.expert)][e], self._log_jacobian[id(self.union)][u]], dim=1)
            z = (atanh - mean) * th.exp(-log_std)
            log_prob = (-0.5 * z.square() - log_std - _HALF_LOG_2PI).sum(dim=-1) - jacobian
            expert_lp, union_lp = log_prob.split(self.batch_size, dim=1)
            loss = self.beta * -expert_lp.mean(dim=-1) + (1 - self.beta) * -union_lp.mean(dim=-1)
        elif self.kind == 1:
            expert_lp = self.actor_log_prob(self.expert, draws["expert_idx"])
            loss = self.beta * -expert_lp.mean(dim=-1)
        else:
            expert_lp = None
            loss = (1 - self.beta) * -self.actor_log_prob(self.union, draws["union_idx"]).mean(dim=-1)
        records["train/actor_loss"] = loss
        if expert_lp is not None:
            records["train/expert_nll"] = -expert_lp.mean(dim=-1)
        return loss.sum(), ("actor",), records


def _beta_kind(beta: float) -> float:
    """0 (union batch only), 1 (expert batch only) or 0.5 (both batches)."""
    return 0.0 if beta == 0 else 1.0 if beta == 1 else 0.5


# ---------------------------------------------------------------------------------------------------- ISW-BC


class BatchedISWBC(BatchedUpdate):
    """:meth:`ISWBC.train` for K members."""

    algorithm = ISWBC
    per_member = ("learning_rate", "discriminator_learning_rate", "discriminator_gradient_penalty", "weight_threshold")

    @classmethod
    def validate(cls, models: Sequence[OfflineAlgorithm]) -> None:
        _all_or_none_positive(models, "discriminator_gradient_penalty")

    def __init__(self, models: Sequence[ISWBC], params: StackedParameters) -> None:
        super().__init__(models, params)
        self.disc_penalty = _all_or_none_positive(models, "discriminator_gradient_penalty")
        self.disc_coef = self.hyper("discriminator_gradient_penalty") if self.disc_penalty else None
        self.threshold = self.hyper("weight_threshold")

    def draw(self, model: ISWBC) -> Draws:  # type: ignore[override]
        draws = {"expert_idx": self._indices(model, self.expert), "union_idx": self._indices(model, self.union)}
        self._draw_discriminator(model, draws, model.discriminator_gradient_penalty)
        return draws

    def loss(self, draws: Draws, n_updates: int) -> tuple[th.Tensor, tuple[str, ...], Records]:
        disc_loss, cross_entropy, penalty, accuracy, union_logits = self.discriminator_terms(draws, self.disc_coef)
        weights = th.exp(discriminator_reward(union_logits.detach()))
        weights = th.where(weights >= self.threshold, weights, th.zeros_like(weights))
        actor_loss = -(weights * self.actor_log_prob(self.union, draws["union_idx"])).mean(dim=-1)
        records = {
            "train/actor_loss": actor_loss,
            "train/discriminator_loss": cross_entropy,
            "train/discriminator_grad_penalty": penalty,
            "train/discriminator_accuracy": accuracy,
            "train/w_mean": weights.mean(dim=-1),
            "train/w_max": weights.max(dim=-1).values,
        }
        return (disc_loss + actor_loss).sum(), ("discriminator", "actor"), records


# ---------------------------------------------------------------------------------------------------- ValueDICE


class BatchedValueDICE(BatchedUpdate):
    """:meth:`ValueDICE.train` for K members (the actor's gradient is negated after the one backward pass)."""

    algorithm = ValueDICE
    per_member = (
        "learning_rate", "nu_learning_rate", "gamma", "replay_regularization", "nu_gradient_penalty",
        "actor_orthogonal_regularization",
    )  # fmt: skip
    negate = ("actor",)

    def __init__(self, models: Sequence[ValueDICE], params: StackedParameters) -> None:
        super().__init__(models, params)
        self.gamma = self.hyper("gamma")
        a = [m.replay_regularization for m in models]
        b = self.batch_size
        self.a = th.tensor(a, device=self.device)
        # the mixture's log weights, -inf where a = 0 or 1 (that batch drops out of the logsumexp)
        self.log_expert = th.tensor([[_log((1 - x) / b)] for x in a], device=self.device)
        self.log_replay = th.tensor([[_log(x / b)] for x in a], device=self.device)
        self.nu_coef = self.hyper("nu_gradient_penalty").squeeze(-1)
        self.orth_coef = self.hyper("actor_orthogonal_regularization").squeeze(-1)

    def draw(self, model: ValueDICE) -> Draws:  # type: ignore[override]
        draws = {"expert_idx": self._indices(model, self.expert), "union_idx": self._indices(model, self.union)}
        draws["noise"] = th.randn(3 * self.batch_size, model.policy.action_dim, device=self.device, generator=model.rng)
        draws["eps"] = self._eps(model, 1, 1)
        return draws

    def loss(self, draws: Draws, n_updates: int) -> tuple[th.Tensor, tuple[str, ...], Records]:
        e, u, b = draws["expert_idx"], draws["union_idx"], self.batch_size
        ex, un = self.expert, self.union
        e_obs, e_next, u_obs, u_next = ex.observations[e], ex.next_observations[e], un.observations[u], un.next_observations[u]
        states = th.cat([e_obs, e_next, u_next], dim=1)
        mean, log_std = self.actor_dist_params(states)
        actions = th.tanh(mean + log_std.exp() * draws["noise"])
        if self.models[0].policy.absorbing:
            actions = actions * (1 - states[..., -1:])
        initial_actions, expert_next, replay_next = actions.split(b, dim=1)
        expert_pairs = th.stack([th.cat([e_obs, ex.actions[e]], -1), th.cat([e_next, expert_next], -1)], dim=2)
        replay_pairs = th.stack([th.cat([u_obs, un.actions[u]], -1), th.cat([u_next, replay_next], -1)], dim=2)
        inputs = [th.cat([e_obs, initial_actions], -1), expert_pairs.flatten(1, 2), replay_pairs.flatten(1, 2)]
        nu = self.member_net("nu")
        values = self.net(nu, th.cat(inputs, dim=1)).squeeze(-1)
        k = len(self.models)
        initial_nu, expert_values, replay_values = (
            values[:, :b],
            values[:, b : 3 * b].view(k, b, 2),
            values[:, 3 * b :].view(k, b, 2),
        )
        expert_diff = expert_values[..., 0] - self.gamma * (1 - ex.terminations[e]) * expert_values[..., 1]
        replay_diff = replay_values[..., 0] - self.gamma * (1 - un.terminations[u]) * replay_values[..., 1]
        log_mean_exp = th.logsumexp(th.cat([expert_diff + self.log_expert, replay_diff + self.log_replay], dim=-1), dim=-1)
        gamma = self.gamma.squeeze(-1)
        linear = (1 - self.a) * (1 - gamma) * initial_nu.mean(dim=-1) + self.a * replay_diff.mean(dim=-1)
        loss = log_mean_exp - linear
        points = _interpolate(expert_pairs, replay_pairs, draws["eps"]).flatten(1, 2).detach().requires_grad_(True)
        grad = th.autograd.grad(self.net(nu, points).sum(), points, create_graph=True)[0]
        penalty = (grad.norm(dim=-1) - 1.0).square().mean(dim=-1)
        nu_loss = loss + self.nu_coef * penalty
        orthogonality = self.orth_coef * self._orthogonality()
        records = {
            "train/value_dice_loss": loss,
            "train/nu_loss": nu_loss,
            "train/actor_loss": orthogonality - loss,
            "train/nu_gradient_penalty": penalty,
        }
        return (nu_loss - orthogonality).sum(), ("nu", "actor"), records

    def _orthogonality(self) -> th.Tensor:
        """:func:`~sb3_demodice.valuedice.valuedice.orthogonal_regularization` of each member's actor latent: (K,)."""
        terms = []
        for layer in self.actor.latent:
            if isinstance(layer, th.nn.Linear):
                weight = self.params.leaf(layer.weight)
                gram = th.bmm(weight, weight.transpose(1, 2))
                off_diagonal = 1 - th.eye(gram.shape[-1], device=gram.device)
                terms.append((gram * off_diagonal).square().sum(dim=(1, 2)))
        return th.stack(terms).sum(dim=0)


#: The batched step of each algorithm (subclasses use their base's).
UPDATES: dict[type[OfflineAlgorithm], type[BatchedUpdate]] = {
    DemoDICE: BatchedDemoDICE,
    BC: BatchedBC,
    ISWBC: BatchedISWBC,
    ValueDICE: BatchedValueDICE,
}


def update_class(algorithm: type[OfflineAlgorithm]) -> type[BatchedUpdate]:
    """The :class:`BatchedUpdate` of an algorithm class, or a clear error."""
    for cls in algorithm.__mro__:
        if cls in UPDATES:
            return UPDATES[cls]
    raise TypeError(
        f"{algorithm.__name__} has no batched update; batched training supports {', '.join(c.__name__ for c in UPDATES)}."
    )
