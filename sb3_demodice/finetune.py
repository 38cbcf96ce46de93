"""Online fine-tuning hand-off: an SB3 ``SAC`` whose actor is the offline actor, ready for ``.learn()``.

    from sb3_demodice.finetune import to_sac
    sac = to_sac(model, "Pendulum-v1", critic_warmup_steps=2_000, offline_data=imperfect_data)
    sac.learn(20_000)

The SAC actor gives the offline policy's deterministic actions for every observation: the hidden layers and the
mean head are copied; the observation normaliser becomes the features extractor of the actor and of the critics
(:class:`NormalizedObservation`, saved with the SAC model); a state-independent log-std vector becomes SAC's
log-std head with zero weights and the vector as bias. Two bounds differ, and only where the offline actor sits at
them: the offline mean is clipped to [-7, 7] (tanh(7) = 1 - 1.7e-6, so deterministic actions differ by at most
1.7e-6 of the half action range there) and the offline log-std to [-5, 2] (SAC's: [-20, 2]; a vector is clipped
before it is copied, a state-dependent head cannot be).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import polyak_update
from torch import nn
from torch.nn import functional as F

from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.common.policies import ACTION_EPS, LOG_STD_MAX, LOG_STD_MIN, SquashedGaussianActor
from sb3_demodice.data.loader import DataSource, load_transitions


class NormalizedObservation(BaseFeaturesExtractor):
    """The offline policy's observation normaliser as SB3 features: (B, *obs_shape) -> (B, obs_dim).

    :param observation_space: the env's Box observation space
    :param mean: per-feature mean (obs_dim,)
    :param std: per-feature std (obs_dim,), as stored in the offline policy (its epsilon already added)
    """

    mean: th.Tensor
    std: th.Tensor

    def __init__(self, observation_space: spaces.Box, mean: list[float], std: list[float]) -> None:
        super().__init__(observation_space, features_dim=len(mean))
        self.register_buffer("mean", th.as_tensor(mean, dtype=th.float32))
        self.register_buffer("std", th.as_tensor(std, dtype=th.float32))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return (observations.flatten(start_dim=1) - self.mean) / self.std


def _linear_layers(module: nn.Module) -> list[nn.Linear]:
    return [layer for layer in module.modules() if isinstance(layer, nn.Linear)]


def _copy_linear(source: nn.Linear, target: nn.Linear) -> None:
    """Copy weights; a source with more inputs (the absorbing-flag column, always 0 online) drops the extra columns."""
    target.weight.copy_(source.weight[:, : target.in_features])
    target.bias.copy_(source.bias)


def _sac_policy_kwargs(model: OfflineAlgorithm, policy_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """SAC's policy_kwargs: the offline actor's architecture and normaliser; the critic's ``qf`` may be chosen."""
    policy = model.policy
    kwargs = dict(policy_kwargs or {})
    net_arch = kwargs.pop("net_arch", None)
    qf_arch = net_arch.get("qf") if isinstance(net_arch, dict) else net_arch
    pi_arch = net_arch.get("pi", policy.net_arch["pi"]) if isinstance(net_arch, dict) else (net_arch or policy.net_arch["pi"])
    if list(pi_arch) != policy.net_arch["pi"]:
        raise ValueError(f"net_arch pi={pi_arch} differs from the offline actor's {policy.net_arch['pi']}: leave it out.")
    for key in ("features_extractor_class", "activation_fn", "use_sde"):
        if key in kwargs:
            raise ValueError(f"policy_kwargs['{key}'] is set by the hand-off (it must match the offline actor): leave it out.")
    return {
        **kwargs,
        "net_arch": {"pi": policy.net_arch["pi"], "qf": list(qf_arch or policy.net_arch["pi"])},
        "activation_fn": policy.activation_fn,
        "features_extractor_class": NormalizedObservation,
        "features_extractor_kwargs": {"mean": policy.obs_mean.tolist(), "std": policy.obs_std.tolist()},
    }


def _copy_actor(source: SquashedGaussianActor, sac: SAC) -> None:
    """Offline actor -> SAC actor: hidden layers, mean head, log-std (a vector becomes a zero-weight head's bias)."""
    hidden, target_hidden = _linear_layers(source.latent), _linear_layers(sac.actor.latent_pi)
    target_mu, target_log_std = sac.actor.mu, sac.actor.log_std
    assert len(hidden) == len(target_hidden) and isinstance(target_mu, nn.Linear) and isinstance(target_log_std, nn.Linear)
    with th.no_grad():
        for layer, target in zip(hidden, target_hidden, strict=True):
            _copy_linear(layer, target)
        _copy_linear(source.mu, target_mu)
        if isinstance(source.log_std, nn.Linear):
            _copy_linear(source.log_std, target_log_std)
        else:
            assert isinstance(source.log_std, nn.Parameter)
            target_log_std.weight.zero_()
            target_log_std.bias.copy_(source.log_std.detach().clamp(LOG_STD_MIN, LOG_STD_MAX))


def fill_replay_buffer(sac: SAC, data: DataSource) -> int:
    """Put offline transitions (any form ``load_transitions`` reads) into SAC's replay buffer; returns how many.

    Actions are scaled to [-1, 1] as SAC stores them; ``dones`` are the terminations (a truncation is no terminal).
    """
    transitions = load_transitions(data)
    buffer = sac.replay_buffer
    assert buffer is not None
    count = len(transitions)
    if count > buffer.buffer_size:
        raise ValueError(f"The offline data hold {count} transitions but SAC's buffer_size is {buffer.buffer_size}: raise it.")
    actions = np.clip(sac.policy.scale_action(transitions.actions), -1 + ACTION_EPS, 1 - ACTION_EPS)
    obs_shape = buffer.obs_shape
    buffer.observations[:count, 0] = transitions.observations.reshape(count, *obs_shape)
    buffer.next_observations[:count, 0] = transitions.next_observations.reshape(count, *obs_shape)
    buffer.actions[:count, 0] = actions.reshape(count, -1)
    buffer.rewards[:count, 0] = transitions.rewards
    buffer.dones[:count, 0] = transitions.terminations
    buffer.timeouts[:count, 0] = False
    buffer.pos, buffer.full = count % buffer.buffer_size, count == buffer.buffer_size
    return count


def warm_up_critic(sac: SAC, gradient_steps: int, batch_size: int | None = None) -> float:
    """Train only SAC's critics on its replay buffer, by SAC's own soft Bellman loss; the actor and alpha stay fixed.

    Returns the last critic loss. Without it the first online updates follow a random critic, which can undo the
    offline actor before the critic has learnt anything.
    """
    batch_size = batch_size or sac.batch_size
    buffer = sac.replay_buffer
    ent_coef = th.exp(sac.log_ent_coef.detach()) if sac.log_ent_coef is not None else sac.ent_coef_tensor
    assert buffer is not None and ent_coef is not None
    sac.policy.set_training_mode(True)
    loss = th.zeros(())
    for step in range(gradient_steps):
        batch = buffer.sample(batch_size, env=sac._vec_normalize_env)
        discounts: th.Tensor | float = sac.gamma if batch.discounts is None else batch.discounts
        with th.no_grad():
            next_actions, next_log_prob = sac.actor.action_log_prob(batch.next_observations)
            next_q = th.cat(sac.critic_target(batch.next_observations, next_actions), dim=1).min(dim=1, keepdim=True).values
            next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
            target = batch.rewards + (1 - batch.dones) * discounts * next_q
        loss = 0.5 * th.stack([F.mse_loss(q, target) for q in sac.critic(batch.observations, batch.actions)]).sum()
        sac.critic.optimizer.zero_grad()
        loss.backward()
        sac.critic.optimizer.step()
        if step % sac.target_update_interval == 0:
            polyak_update(sac.critic.parameters(), sac.critic_target.parameters(), sac.tau)
            polyak_update(sac.batch_norm_stats, sac.batch_norm_stats_target, 1.0)
    sac.policy.set_training_mode(False)
    return float(loss)


def to_sac(
    model: OfflineAlgorithm,
    env: GymEnv | str,
    offline_data: DataSource | None = None,
    critic_warmup_steps: int = 0,
    policy_kwargs: dict[str, Any] | None = None,
    **sac_kwargs: Any,
) -> SAC:
    """An SB3 SAC whose actor is ``model``'s actor (same deterministic actions), ready for ``.learn()``.

    :param model: a trained (or loaded) offline model with a squashed-Gaussian actor (every algorithm but BCND)
    :param env: the env to fine-tune in (instance or id), without VecNormalize (the normaliser is in the networks)
    :param offline_data: transitions put into SAC's replay buffer first (e.g. ``model``'s union data); then SAC
        starts learning at once (``learning_starts=0`` unless given) instead of acting at random first
    :param critic_warmup_steps: critic-only SAC updates on the replay buffer before the online phase (needs data)
    :param policy_kwargs: SAC's, except what the hand-off sets; ``net_arch={"qf": [...]}`` picks the critics' sizes
    :param sac_kwargs: SAC's constructor arguments (``learning_rate``, ``buffer_size``, ``seed``, ...)
    """
    if not isinstance(model.policy.actor, SquashedGaussianActor):
        raise ValueError(
            f"{type(model).__name__}'s actor is {type(model.policy.actor).__name__}, not one tanh-squashed Gaussian as "
            "SAC's: there is no exact hand-off. Fine-tune a DemoDICE, BC, ISW-BC or ValueDICE model."
        )
    if critic_warmup_steps and offline_data is None:
        raise ValueError("critic_warmup_steps needs offline_data to train the critic on (e.g. the imperfect data).")
    # the package's env checks: VecNormalize would normalise observations a second time
    vec_env = OfflineAlgorithm._wrap_env(maybe_make_env(env, verbose=0))
    if offline_data is not None:
        sac_kwargs.setdefault("learning_starts", 0)
    sac_kwargs.setdefault("device", model.device)
    sac = SAC("MlpPolicy", vec_env, policy_kwargs=_sac_policy_kwargs(model, policy_kwargs), **sac_kwargs)
    if sac.observation_space != model.observation_space or sac.action_space != model.action_space:
        raise ValueError(
            f"The env's spaces {sac.observation_space}, {sac.action_space} differ from the model's "
            f"{model.observation_space}, {model.action_space}: fine-tune in the env the model was trained for."
        )
    _copy_actor(model.policy.actor, sac)
    if offline_data is not None:
        fill_replay_buffer(sac, offline_data)
        if critic_warmup_steps:
            warm_up_critic(sac, critic_warmup_steps)
    return sac
