"""Networks shared by every algorithm: squashed-Gaussian actor, state value nu(s), discriminator c(s, a),
and the policy base that holds the observation normaliser so ``predict`` sees what training saw."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution, TanhBijector
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_demodice.data.transitions import Transitions, add_absorbing_states

#: Mean and log-std bounds of the actor's Gaussian, as in the official DemoDICE code.
MEAN_MIN, MEAN_MAX = -7.0, 7.0
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
#: Dataset actions, scaled to [-1, 1], are clipped to +-(1 - ACTION_EPS) so atanh stays finite.
ACTION_EPS = 1e-5
_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
#: Added to the observation std, as in the official code, so constant features do not divide by zero.
OBS_STD_EPS = 1e-3


def mlp(
    input_dim: int, output_dim: int, net_arch: list[int], activation_fn: type[nn.Module], bias: bool = True
) -> nn.Sequential:
    """A ReLU-style MLP; ``bias=False`` drops the last layer's bias (the official nu and discriminator heads)."""
    layers = create_mlp(input_dim, output_dim, net_arch, activation_fn)
    if not bias:
        last = layers[-1]
        assert isinstance(last, nn.Linear)
        layers[-1] = nn.Linear(last.in_features, last.out_features, bias=False)
    return nn.Sequential(*layers)


class SquashedGaussianActor(nn.Module):
    """tanh-squashed diagonal Gaussian pi(a|s) on network-layout observations.

    :param input_dim: D, the width of a network observation
    :param action_dim: A
    :param net_arch: hidden layer sizes
    :param activation_fn: hidden activation
    :param state_dependent_std: log-std as a head of the network (SAC, the official code) instead of one learned
        vector; the vector is our default because NLL training with a std head lets hard states stop pulling the mean
    """

    def __init__(
        self, input_dim: int, action_dim: int, net_arch: list[int], activation_fn: type[nn.Module], state_dependent_std: bool
    ) -> None:
        super().__init__()
        self.state_dependent_std = state_dependent_std
        self.latent = nn.Sequential(*create_mlp(input_dim, -1, net_arch, activation_fn))
        latent_dim = net_arch[-1] if net_arch else input_dim
        self.mu = nn.Linear(latent_dim, action_dim)
        self.log_std: nn.Module | nn.Parameter
        if state_dependent_std:
            self.log_std = nn.Linear(latent_dim, action_dim)
        else:
            self.log_std = nn.Parameter(th.zeros(action_dim))
        self.distribution = SquashedDiagGaussianDistribution(action_dim)

    def dist_params(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and log-std of the pre-tanh Gaussian: obs (B, D) -> two (B, A)."""
        latent = self.latent(obs)
        mean = self.mu(latent).clamp(MEAN_MIN, MEAN_MAX)
        log_std = self.log_std.expand_as(mean) if isinstance(self.log_std, nn.Parameter) else self.log_std(latent)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def log_prob(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """log pi(a|s): obs (B, D), actions (B, A) already scaled and clipped inside (-1, 1) -> (B,).

        The closed form of SB3's ``SquashedDiagGaussianDistribution.log_prob`` (tested equal), without building a
        distribution object each step, so it is cheaper and lets a NaN reach the loss check instead of raising.
        """
        mean, log_std = self.dist_params(obs)
        z = (TanhBijector.atanh(actions) - mean) * th.exp(-log_std)
        gaussian = -0.5 * z.square() - log_std - _HALF_LOG_2PI
        return (gaussian - th.log(1 - actions.square() + self.distribution.epsilon)).sum(dim=1)

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """Actions in [-1, 1]: obs (B, D) -> (B, A); deterministic is tanh(mean)."""
        mean, log_std = self.dist_params(obs)
        if deterministic:
            return th.tanh(mean)
        return self.distribution.proba_distribution(mean, log_std).sample()


class StateValue(nn.Module):
    """nu(s): (B, D) -> (B,). The last layer has no bias (a constant shift of nu changes nothing, Corollary 1)."""

    def __init__(self, input_dim: int, net_arch: list[int], activation_fn: type[nn.Module]) -> None:
        super().__init__()
        self.net = mlp(input_dim, 1, net_arch, activation_fn, bias=False)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return self.net(obs).squeeze(-1)


class Discriminator(nn.Module):
    """c(s, a) as a logit: obs (B, D), actions (B, A) -> (B,); c = sigmoid(logit). The last layer has no bias.

    Its input is concat(s, a / action_scale); ``action_scale`` (A,) is 1 unless the algorithm sets it from its data
    (not saved: it is recomputed from the data whenever there are data to train on).
    """

    action_scale: th.Tensor  # (A,) buffer

    def __init__(self, input_dim: int, action_dim: int, net_arch: list[int], activation_fn: type[nn.Module]) -> None:
        super().__init__()
        self.net = mlp(input_dim + action_dim, 1, net_arch, activation_fn, bias=False)
        self.register_buffer("action_scale", th.ones(action_dim), persistent=False)

    def inputs(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The network's input concat(s, a / action_scale): (B, D), (B, A) -> (B, D + A)."""
        return th.cat([obs, actions / self.action_scale], dim=-1)

    def logits(self, inputs: th.Tensor) -> th.Tensor:
        """c as a logit on inputs from :meth:`inputs`: (B, D + A) -> (B,)."""
        return self.net(inputs).squeeze(-1)

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return self.logits(self.inputs(obs, actions))


class OfflinePolicy(BasePolicy):
    """Base policy of every algorithm: an actor plus the observation normaliser and absorbing-flag layout.

    Raw env observations (B, obs_dim) become network observations (B, D) with D = obs_dim + absorbing; the
    statistics are buffers, so ``save``/``load`` and ``predict`` carry them with no env wrapper.
    Subclasses add their own networks in :meth:`_build_extra`.

    :param observation_space: the env's (flat Box) observation space
    :param action_space: the env's Box action space
    :param lr_schedule: unused here (the algorithm owns the optimizers); kept for SB3's policy signature
    :param net_arch: hidden sizes, a list for every network or a dict with keys among ``pi``, ``nu``, ``disc``
    :param activation_fn: hidden activation
    :param absorbing: the networks take one extra absorbing-flag column (0 for every real state)
    :param state_dependent_std: see :class:`SquashedGaussianActor`
    :param optimizer_class: the optimizer of every network
    :param optimizer_kwargs: its keyword arguments; ``None`` gives Adam/AdamW ``fused=True`` (the same update in one
        kernel, faster on CPU: docs/design.md)
    """

    net_keys: tuple[str, ...] = ("pi",)
    obs_mean: th.Tensor  # (obs_dim,) buffer
    obs_std: th.Tensor  # (obs_dim,) buffer

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any = None,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        absorbing: bool = False,
        state_dependent_std: bool = False,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if optimizer_kwargs is None and optimizer_class in (th.optim.Adam, th.optim.AdamW):
            optimizer_kwargs = {"fused": True}
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
        )
        self.net_arch = self._parse_net_arch(net_arch)
        self.activation_fn = activation_fn
        self.absorbing = absorbing
        self.state_dependent_std = state_dependent_std
        self.obs_dim = int(np.prod(observation_space.shape))
        self.action_dim = int(np.prod(action_space.shape))
        self.net_obs_dim = self.obs_dim + int(absorbing)
        self.register_buffer("obs_mean", th.zeros(self.obs_dim))
        self.register_buffer("obs_std", th.ones(self.obs_dim))
        self.actor = SquashedGaussianActor(
            self.net_obs_dim, self.action_dim, self.net_arch["pi"], activation_fn, state_dependent_std
        )
        self._build_extra()

    def _parse_net_arch(self, net_arch: list[int] | dict[str, list[int]] | None) -> dict[str, list[int]]:
        if net_arch is None:
            net_arch = [256, 256]
        if isinstance(net_arch, dict):
            unknown = set(net_arch) - set(self.net_keys)
            if unknown:
                raise ValueError(
                    f"net_arch keys {sorted(unknown)} unknown for {type(self).__name__}; use {list(self.net_keys)}."
                )
            return {key: list(net_arch.get(key, [256, 256])) for key in self.net_keys}
        return {key: list(net_arch) for key in self.net_keys}

    def _build_extra(self) -> None:
        """Build the algorithm's other networks (nu, discriminator, ...)."""

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        # observations are never images here (refused at the env check), so SB3's image flag is not a parameter
        data.pop("normalize_images", None)
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            absorbing=self.absorbing,
            state_dependent_std=self.state_dependent_std,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        return data

    def set_normalizer(self, mean: np.ndarray | None, std: np.ndarray | None) -> None:
        """Store observation statistics (obs_dim,) each; ``None`` means identity. ``OBS_STD_EPS`` is added to std."""
        mean_t = th.zeros(self.obs_dim) if mean is None else th.as_tensor(mean, dtype=th.float32)
        std_t = th.ones(self.obs_dim) if std is None else th.as_tensor(std, dtype=th.float32) + OBS_STD_EPS
        self.obs_mean.copy_(mean_t)
        self.obs_std.copy_(std_t)

    def net_observation(self, obs: th.Tensor) -> th.Tensor:
        """Raw observations (B, *obs_shape) -> network observations (B, D): normalised, flag column 0 if absorbing.

        The one observation layout: ``predict`` applies it to env observations, :meth:`network_layout` to the data.
        No Python-side batch size, so a traced or exported policy runs at any batch size.
        """
        obs = (obs.flatten(start_dim=1).float() - self.obs_mean) / self.obs_std
        if self.absorbing:
            obs = th.cat([obs, th.zeros_like(obs[:, :1])], dim=1)
        return obs

    def net_action(self, actions: np.ndarray) -> np.ndarray:
        """Env actions (N, A) as the networks see them: scaled to [-1, 1], clipped to +-(1 - ACTION_EPS)."""
        return np.clip(self.scale_action(actions), -1 + ACTION_EPS, 1 - ACTION_EPS)

    @th.no_grad()
    def network_layout(self, data: Transitions) -> Transitions:
        """``data`` as the networks train on it, in new arrays (``data`` is left as it is).

        Observations through :meth:`net_observation`, actions scaled to [-1, 1] and clipped to +-(1 - ACTION_EPS), and,
        with absorbing states, the absorbing transitions of :func:`~sb3_demodice.data.transitions.add_absorbing_states`.
        (N, obs_dim) observations -> (N + n_terminal, D) with absorbing states, (N, D) without.
        """

        def layout(obs: np.ndarray) -> np.ndarray:
            return self.net_observation(th.as_tensor(obs, device=self.device)).cpu().numpy()

        net_data = Transitions(
            observations=layout(data.observations),
            actions=self.net_action(data.actions),
            next_observations=layout(data.next_observations),
            rewards=data.rewards.copy(),
            terminations=data.terminations.copy(),
            truncations=data.truncations.copy(),
            episode_ids=data.episode_ids.copy(),
            initial_observations=layout(data.initial_observations),
            source=data.source.copy(),
        )
        return add_absorbing_states(net_data) if self.absorbing else net_data

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:  # type: ignore[override]
        return self.actor(self.net_observation(observation), deterministic)
