"""Rollouts for ``collect``: one env at a time, or several envs stepping together so a policy sees batches."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_demodice.data.scripted import lunar_lander_heuristic, pendulum_swing_up
from sb3_demodice.data.transitions import DataError

if TYPE_CHECKING:
    from minari.data_collector import EpisodeBuffer

#: A policy for rollouts: raw observation (obs_dim,) -> action in the env's units (act_dim,).
PolicyFn = Callable[[np.ndarray], np.ndarray]
#: A batched policy for rollouts: raw observations (K, obs_dim) -> actions in the env's units (K, act_dim).
BatchPolicyFn = Callable[[np.ndarray], np.ndarray]


def rollout_episodes(env: gym.Env, policy: PolicyFn | None, n_episodes: int, seed: int) -> list[EpisodeBuffer]:
    """Run ``n_episodes`` episodes of ``policy`` (``None``: uniform random actions) with N+1 observations each."""
    from minari.data_collector import EpisodeBuffer

    env.action_space.seed(seed)
    episodes = []
    for i in range(n_episodes):
        obs, _ = env.reset(seed=seed + i)
        observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
        done = False
        while not done:
            action = env.action_space.sample() if policy is None else policy(obs)
            obs, reward, terminated, truncated, _ = env.step(action)
            observations.append(obs)
            actions.append(np.asarray(action, dtype=env.action_space.dtype))
            rewards.append(float(reward))
            terminations.append(bool(terminated))
            truncations.append(bool(truncated))
            done = terminated or truncated
        episodes.append(
            EpisodeBuffer(
                id=i,
                seed=seed + i,
                observations=np.asarray(observations),
                actions=np.asarray(actions),
                rewards=rewards,
                terminations=terminations,
                truncations=truncations,
                infos={},
            )
        )
    return episodes


def rollout_batched(
    env_id: str, policy: BatchPolicyFn | None, n_episodes: int, seed: int, n_envs: int = 16, progress: str | None = None
) -> list[EpisodeBuffer]:
    """Like :func:`rollout_episodes`, with ``n_envs`` envs stepping together (batched policy).

    Episode ``i`` is reset with seed ``seed + i`` and stored at position ``i`` whichever env ran it. A stochastic
    policy's draws from torch's global generator (SB3's ``predict(deterministic=False)``) start from ``seed`` too, and
    the caller's generator state is restored after: the episodes depend on ``seed`` alone, not on what ran before
    (an expert trained in the same call or loaded from its work dir records the same sampled actions).
    ``progress``: a label for a progress bar of finished episodes (and steps), or None for none.
    """
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        return _rollout_batched(env_id, policy, n_episodes, seed, n_envs, progress)


def _rollout_batched(
    env_id: str, policy: BatchPolicyFn | None, n_episodes: int, seed: int, n_envs: int, progress: str | None
) -> list[EpisodeBuffer]:
    """:func:`rollout_batched`'s episodes, drawing from torch's generator as it stands."""
    from minari.data_collector import EpisodeBuffer
    from tqdm import tqdm

    bar = tqdm(total=n_episodes, desc=progress, unit="episode", disable=progress is None)
    n_steps = 0

    envs = [gym.make(env_id) for _ in range(min(n_envs, n_episodes))]
    for k, env in enumerate(envs):
        env.action_space.seed(seed + k)
    episodes: list[EpisodeBuffer | None] = [None] * n_episodes
    running: list[dict[str, Any] | None] = [None] * len(envs)
    started = 0

    def start(k: int) -> None:
        nonlocal started
        if started < n_episodes:
            obs, _ = envs[k].reset(seed=seed + started)
            running[k] = {
                "i": started,
                "observations": [obs],
                "actions": [],
                "rewards": [],
                "terminations": [],
                "truncations": [],
            }
            started += 1
        else:
            running[k] = None

    for k in range(len(envs)):
        start(k)
    while any(ep is not None for ep in running):
        active = [k for k, ep in enumerate(running) if ep is not None]
        if policy is None:
            actions = [envs[k].action_space.sample() for k in active]
        else:
            actions = list(policy(np.stack([running[k]["observations"][-1] for k in active])))  # type: ignore[index]
        for k, action in zip(active, actions, strict=True):
            ep = running[k]
            assert ep is not None
            action = np.asarray(action, dtype=envs[k].action_space.dtype)
            obs, reward, terminated, truncated, _ = envs[k].step(action)
            for key, value in zip(
                ("observations", "actions", "rewards", "terminations", "truncations"),
                (obs, action, float(reward), bool(terminated), bool(truncated)),
                strict=True,
            ):
                ep[key].append(value)
            if terminated or truncated:
                i = ep["i"]
                episodes[i] = EpisodeBuffer(
                    id=i,
                    seed=seed + i,
                    observations=np.asarray(ep["observations"]),
                    actions=np.asarray(ep["actions"]),
                    rewards=ep["rewards"],
                    terminations=ep["terminations"],
                    truncations=ep["truncations"],
                    infos={},
                )
                n_steps += len(ep["actions"])
                bar.update(1)
                bar.set_postfix(steps=n_steps, refresh=False)
                start(k)
    bar.close()
    return episodes  # type: ignore[return-value]


def model_policy(model: BaseAlgorithm, deterministic: bool = True) -> BatchPolicyFn:
    """An SB3 model as a batched policy (actions unscaled to the env's units by ``predict``)."""
    return lambda obs: model.predict(obs, deterministic=deterministic)[0]


#: The envs with a scripted expert, and its per-observation policy.
SCRIPTED_EXPERTS: dict[str, PolicyFn] = {
    "Pendulum-v1": pendulum_swing_up,
    "LunarLanderContinuous-v3": lunar_lander_heuristic,
}


def scripted_policy(env_id: str) -> BatchPolicyFn:
    """The scripted expert of ``env_id`` as a batched policy; ``DataError`` where none exists."""
    if env_id not in SCRIPTED_EXPERTS:
        raise DataError(
            f"No scripted expert for '{env_id}' (only {', '.join(SCRIPTED_EXPERTS)} have one): use --expert sac or ppo."
        )
    single = SCRIPTED_EXPERTS[env_id]
    return lambda obs: np.stack([single(o) for o in obs])


def epsilon_random(policy: BatchPolicyFn, action_space: gym.spaces.Box, epsilon: float, seed: int) -> BatchPolicyFn:
    """``policy``, with each action replaced by a uniform random one with probability ``epsilon``."""
    rng = np.random.default_rng(seed)

    def act(obs: np.ndarray) -> np.ndarray:
        actions = np.array(policy(obs), dtype=np.float32)
        swap = rng.random(len(actions)) < epsilon
        actions[swap] = rng.uniform(action_space.low, action_space.high, size=(int(swap.sum()), *action_space.shape))
        return actions

    return act


def episode_returns(episodes: list[EpisodeBuffer]) -> np.ndarray:
    """(E,) undiscounted return of each episode."""
    return np.array([float(np.sum(ep.rewards)) for ep in episodes])
