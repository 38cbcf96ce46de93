"""Optuna search spaces of each algorithm, in rl_zoo3's sampler signature (registered by :mod:`sb3_demodice.zoo.experiment`).

Each sampler returns constructor keyword arguments; the names of the sampled parameters are those keywords, so
the converter (used by rl_zoo3's ``--trial-id`` to reload a trial's parameters) is the identity. Network sizes are
not searched: they stay as the config's ``policy_kwargs`` so one study compares algorithm settings at a fixed cost.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import optuna

Sampler = Callable[[optuna.Trial, int, int, dict[str, Any]], dict[str, Any]]


def _learning_rate(trial: optuna.Trial, name: str = "learning_rate") -> float:
    return trial.suggest_float(name, 1e-5, 1e-3, log=True)


def _batch_size(trial: optuna.Trial) -> int:
    return trial.suggest_categorical("batch_size", [64, 128, 256, 512])


def sample_demodice_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """DemoDICE: alpha (Eq. 17), the three learning rates, both gradient penalties, batch size."""
    return {
        "alpha": trial.suggest_float("alpha", 1e-3, 1.0, log=True),
        "learning_rate": _learning_rate(trial),
        "critic_learning_rate": _learning_rate(trial, "critic_learning_rate"),
        "discriminator_learning_rate": _learning_rate(trial, "discriminator_learning_rate"),
        "discriminator_gradient_penalty": trial.suggest_float("discriminator_gradient_penalty", 0.1, 20.0, log=True),
        "nu_gradient_penalty": trial.suggest_float("nu_gradient_penalty", 1e-5, 1e-2, log=True),
        "batch_size": _batch_size(trial),
    }


def sample_bc_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """BC(beta): beta in [0, 1], learning rate, batch size."""
    return {
        "beta": trial.suggest_float("beta", 0.0, 1.0),
        "learning_rate": _learning_rate(trial),
        "batch_size": _batch_size(trial),
    }


def sample_valuedice_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """ValueDICE: actor and nu learning rates, replay regularisation, nu gradient penalty, batch size."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-6, 1e-3, log=True),
        "nu_learning_rate": _learning_rate(trial, "nu_learning_rate"),
        "replay_regularization": trial.suggest_float("replay_regularization", 0.0, 0.5),
        "nu_gradient_penalty": trial.suggest_float("nu_gradient_penalty", 0.1, 20.0, log=True),
        "batch_size": _batch_size(trial),
    }


def sample_bcnd_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """BCND: ensemble size K, outer iterations M, learning rate, batch size."""
    return {
        "n_policies": trial.suggest_int("n_policies", 2, 8),
        "n_iterations": trial.suggest_int("n_iterations", 1, 6),
        "learning_rate": _learning_rate(trial),
        "batch_size": _batch_size(trial),
    }


def sample_iswbc_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """ISW-BC: actor and discriminator learning rates, the discriminator's gradient penalty, weight threshold, batch."""
    return {
        "learning_rate": _learning_rate(trial),
        "discriminator_learning_rate": _learning_rate(trial, "discriminator_learning_rate"),
        "discriminator_gradient_penalty": trial.suggest_float("discriminator_gradient_penalty", 0.1, 20.0, log=True),
        "weight_threshold": trial.suggest_categorical("weight_threshold", [0.0, 0.5, 1.0]),
        "batch_size": _batch_size(trial),
    }


def identity(params: dict[str, Any]) -> dict[str, Any]:
    """Sampled parameters are constructor keywords already."""
    return dict(params)


HYPERPARAMS_SAMPLER: dict[str, Sampler] = {
    "bc": sample_bc_params,
    "bcnd": sample_bcnd_params,
    "demodice": sample_demodice_params,
    "iswbc": sample_iswbc_params,
    "valuedice": sample_valuedice_params,
}

HYPERPARAMS_CONVERTER: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = dict.fromkeys(HYPERPARAMS_SAMPLER, identity)
