"""BCND policy: an ensemble of K plain (unsquashed) Gaussian policies, each a mean MLP and a state-independent log-std.

BCND's policies are N(mu_k(s), sigma_k^2) (Sasaki & Yamashina 2021; DemoDICE paper, appendix E.1). They act on the
action box scaled to [-1, 1]; the density is the plain Gaussian's, not renormalised to the box (the mass outside is
what the env's clipping maps onto the bounds), so pi_k(mu_k(s)|s) is the Gaussian's peak and eta stays as in the paper.
Where expert actions sit on the bounds the Gaussian mean averages them with the other actions (the measured cost of
this choice is in docs/design.md).
"""

from __future__ import annotations

import math
from typing import Any, cast

import torch as th
from gymnasium import spaces
from torch import nn

from sb3_demodice.common.policies import LOG_STD_MAX, LOG_STD_MIN, OfflinePolicy, mlp


class GaussianPolicy(nn.Module):
    """pi_k(a|s) = N(mu_k(s), diag(sigma_k^2)) with a learned log-std vector: obs (B, D) -> mean (B, A)."""

    def __init__(self, input_dim: int, action_dim: int, net_arch: list[int], activation_fn: type[nn.Module]) -> None:
        super().__init__()
        self.mu = mlp(input_dim, action_dim, net_arch, activation_fn)
        self.log_std = nn.Parameter(th.zeros(action_dim))

    def reset_parameters(self, generator: th.Generator | None = None) -> None:
        """Fresh weights, as at every BCND iteration (Algorithm 1: "Initialize parameters theta^k").

        The distribution of ``nn.Linear``'s own initialisation, drawn from ``generator`` (on the parameters' device;
        ``None`` is torch's global generator).
        """
        for layer in self.mu.modules():
            if isinstance(layer, nn.Linear):
                nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
                if layer.bias is not None:
                    bound = 1 / math.sqrt(layer.in_features) if layer.in_features > 0 else 0.0
                    nn.init.uniform_(layer.bias, -bound, bound, generator=generator)
        nn.init.zeros_(self.log_std)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return self.mu(obs)

    def log_prob(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """log N(a; mu_k(s), sigma_k^2): obs (B, D), actions (B, A) -> (B,)."""
        log_std = self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        z = (actions - self.mu(obs)) * th.exp(-log_std)
        return (-0.5 * z.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(dim=-1)

    def log_prob_at_mean(self, obs: th.Tensor) -> th.Tensor:
        """log pi_k(mu_k(s)|s), the Gaussian's peak: obs (B, D) -> (B,) (state-independent with this log-std)."""
        log_std = self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        return (-log_std - 0.5 * math.log(2 * math.pi)).sum().expand(len(obs))


class GaussianEnsemble(nn.Module):
    """The ensemble pi = (1/K) sum_k pi_k; acts as the policy's actor.

    Deterministic action: the mean of the K means, clipped to [-1, 1]. Stochastic action: a sample of the mixture
    (a uniformly drawn member's Gaussian per row), clipped to [-1, 1].
    """

    def __init__(
        self, input_dim: int, action_dim: int, net_arch: list[int], activation_fn: type[nn.Module], n_policies: int
    ) -> None:
        super().__init__()
        self.members = nn.ModuleList(GaussianPolicy(input_dim, action_dim, net_arch, activation_fn) for _ in range(n_policies))

    @property
    def policies(self) -> list[GaussianPolicy]:
        """The K members pi_k, typed (``members`` is their ``nn.ModuleList``)."""
        return [cast(GaussianPolicy, member) for member in self.members]

    def log_probs(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """log pi_k(a|s) for every member: (B, D), (B, A) -> (K, B)."""
        return th.stack([member.log_prob(obs, actions) for member in self.policies])

    def log_probs_at_mean(self, obs: th.Tensor) -> th.Tensor:
        """log pi_k(mu_k(s)|s) for every member: (B, D) -> (K, B)."""
        return th.stack([member.log_prob_at_mean(obs) for member in self.policies])

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """Actions in [-1, 1]: obs (B, D) -> (B, A)."""
        means = th.stack([member(obs) for member in self.members])  # (K, B, A)
        if deterministic:
            return means.mean(dim=0).clamp(-1, 1)
        pick = th.randint(0, len(self.members), (len(obs),), device=obs.device)
        rows = th.arange(len(obs), device=obs.device)
        stds = th.stack([member.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp() for member in self.policies])  # (K, A)
        return (means[pick, rows] + stds[pick] * th.randn_like(means[0])).clamp(-1, 1)


class BCNDPolicy(OfflinePolicy):
    """K Gaussian policies (``net_arch`` list, or dict with key ``pi``; default [100, 100] as in the paper).

    :param n_policies: K, the number of policies (and of disjoint data shards)
    :param kwargs: see :class:`~sb3_demodice.common.policies.OfflinePolicy` (``state_dependent_std`` does not apply)
    """

    net_keys = ("pi",)
    actor: GaussianEnsemble  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any = None,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        n_policies: int = 5,
        **kwargs: Any,
    ) -> None:
        self.n_policies = n_policies
        super().__init__(observation_space, action_space, lr_schedule, [100, 100] if net_arch is None else net_arch, **kwargs)

    def _build_extra(self) -> None:
        # BCND's policies are plain Gaussians, so the ensemble replaces the base's squashed actor
        self.actor = GaussianEnsemble(  # type: ignore[assignment]
            self.net_obs_dim, self.action_dim, self.net_arch["pi"], self.activation_fn, self.n_policies
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(n_policies=self.n_policies)
        return data


MlpPolicy = BCNDPolicy
