"""OfflineAlgorithm: SB3's BaseAlgorithm with an offline learn loop (one timestep = one gradient step)."""

from __future__ import annotations

import copy
import io
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import FloatSchedule, update_learning_rate
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_demodice.common.buffers import TransitionBuffer
from sb3_demodice.common.model_files import check_model_zip
from sb3_demodice.common.policies import OfflinePolicy
from sb3_demodice.data.loader import DataSource, load_transitions
from sb3_demodice.data.transitions import (
    SOURCE_EXPERT,
    SOURCE_UNKNOWN,
    DataError,
    Transitions,
    observation_statistics,
)
from sb3_demodice.safe_load import save_whole

SelfOfflineAlgorithm = TypeVar("SelfOfflineAlgorithm", bound="OfflineAlgorithm")

NORMALIZE_CHOICES = ("imperfect", "expert", "union", None)


def check_observation_space(space: spaces.Space) -> None:
    """Refuse observation spaces the MLP policies cannot take, naming the fix: Dict spaces and images."""
    if isinstance(space, spaces.Dict):
        raise ValueError(
            f"Dict observation spaces are not supported (there is no MultiInputPolicy here), got {space}: wrap the env in "
            "gymnasium.wrappers.FlattenObservation and record or flatten the data the same way (gymnasium.spaces.flatten)."
        )
    if isinstance(space, spaces.Box) and is_image_space(space, check_channels=False):
        raise ValueError(
            f"Image observations are not supported, got {space}: the policies are MLPs and would flatten the pixels. "
            "Use the env's state observations, or encode each image into a flat feature vector with a wrapper first."
        )


class NonFiniteError(RuntimeError):
    """A loss or a parameter became NaN or inf; the parameters were restored to the last finite state."""


def _load_role(role: str, data: DataSource, source: int) -> Transitions:
    """:func:`load_transitions`, its errors naming the role (``expert_data``, ``imperfect_data``)."""
    try:
        return load_transitions(data, source=source)
    except DataError as err:
        raise DataError(f"{role}: {err}") from None


class OfflineAlgorithm(BaseAlgorithm):
    """Base class of the offline imitation algorithms: data handling, the learn loop, logging, save/load.

    A subclass writes ``_setup_model`` (calling this one, which makes the actor's optimizer, then
    :meth:`_make_optimizer` for each of its other networks, named in :attr:`optimizer_names`) and
    ``train(gradient_steps, batch_size)``, stepping with :meth:`_optimize` and recording losses with :meth:`_record`.

    :param policy: the policy class or its alias (``"MlpPolicy"``)
    :param env: the env the policy acts in (required for ``learn``; its spaces are checked against the data)
    :param expert_data: the expert demonstrations D^E (any form :func:`~sb3_demodice.data.load_transitions` reads)
    :param imperfect_data: the imperfect demonstrations D^I of unknown quality
    :param learning_rate: the actor's learning rate, a float or an SB3 schedule of the remaining progress
    :param batch_size: size of every sampled batch
    :param normalize_observations: which set the observation statistics come from: ``"imperfect"`` (the official
        code), ``"expert"``, ``"union"``, or ``None`` for raw observations
    :param absorbing: add DAC absorbing states; ``None`` takes the algorithm's default
    :param policy_kwargs: passed to the policy (``net_arch``, ``activation_fn``, ``state_dependent_std``, ...)
    :param tensorboard_log: tensorboard log folder, or None
    :param verbose: 0 silent, 1 logs to stdout
    :param seed: seed for torch, numpy and the env, and of :attr:`rng`
    :param device: ``"auto"``, ``"cpu"`` or ``"cuda"``
    :param _init_setup_model: build the networks now (``load`` passes False)
    """

    policy: OfflinePolicy
    #: The networks this algorithm optimises: each ``name`` has a ``<name>_optimizer`` and a ``<name>_lr_schedule``
    #: attribute, saved with the model as ``<name>_optimizer.pth``.
    optimizer_names: ClassVar[tuple[str, ...]] = ("actor",)
    actor_optimizer: th.optim.Optimizer
    actor_lr_schedule: Schedule
    #: The one random stream of training: every draw of a gradient step (batch indices, interpolation coefficients,
    #: shuffles, sampled actions, BCND's shards) comes from this generator on the model's device, seeded with ``seed``
    #: (a fresh nondeterministic seed when ``seed`` is None) when the model is built. Its ``get_state()`` /
    #: ``set_state()`` is the whole random state of a run; it is not part of a saved model.
    rng: th.Generator
    #: Whether this algorithm bootstraps through next states, and so uses absorbing states by default.
    absorbing_default: ClassVar[bool] = False

    def __init__(
        self,
        policy: str | type[OfflinePolicy],
        env: GymEnv | str | None,
        expert_data: DataSource | None = None,
        imperfect_data: DataSource | None = None,
        learning_rate: float | Schedule = 3e-4,
        batch_size: int = 256,
        normalize_observations: str | None = "imperfect",
        absorbing: bool | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy, env, learning_rate, policy_kwargs=policy_kwargs, tensorboard_log=tensorboard_log, verbose=verbose,
            device=device, seed=seed, support_multi_env=False,
        )  # fmt: skip
        if normalize_observations not in NORMALIZE_CHOICES:
            raise ValueError(f"normalize_observations={normalize_observations!r}; choose one of {NORMALIZE_CHOICES}.")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}.")
        self.batch_size = batch_size
        self.normalize_observations = normalize_observations
        self.absorbing = self.absorbing_default if absorbing is None else bool(absorbing)
        self.expert_data = expert_data
        self.imperfect_data = imperfect_data
        if _init_setup_model:
            if env is None:
                raise ValueError(
                    f"{type(self).__name__} needs an env to check the data against; pass env=... (id or instance)."
                )
            if expert_data is None or imperfect_data is None:
                raise ValueError(f"{type(self).__name__} needs expert_data and imperfect_data (Minari ids, arrays, ...).")

    # ------------------------------------------------------------------ data

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        """SB3's wrapping (constructor, ``set_env``, ``load``), after refusing what the policies cannot take."""
        check_observation_space(env.observation_space)
        vec_env = BaseAlgorithm._wrap_env(env, verbose, monitor_wrapper)
        vec_normalize = unwrap_vec_normalize(vec_env)
        if vec_normalize is not None and vec_normalize.norm_obs:
            raise ValueError(
                "The env is wrapped in VecNormalize(norm_obs=True), but the policy already normalises observations with "
                "statistics of the data (normalize_observations=...), so observations would be normalised twice. Pass "
                "the env without VecNormalize (or with VecNormalize(norm_obs=False))."
            )
        return vec_env

    def _check_spaces(self) -> tuple[spaces.Box, spaces.Box]:
        """The env's observation and action spaces, checked to be Box spaces."""
        if not isinstance(self.action_space, spaces.Box):
            raise DataError(
                f"{type(self).__name__} supports only continuous (Box) action spaces, but the env has {self.action_space}: "
                "use an env with continuous actions."
            )
        if not isinstance(self.observation_space, spaces.Box):
            raise DataError(f"Only flat Box observation spaces are supported, got {self.observation_space}: flatten it first.")
        return self.observation_space, self.action_space

    def _load_data(self) -> None:
        """Turn ``expert_data`` / ``imperfect_data`` into :class:`Transitions` and check them against the spaces."""
        observation_space, action_space = self._check_spaces()
        if self.expert_data is None or self.imperfect_data is None:
            raise ValueError(f"{type(self).__name__} needs expert_data and imperfect_data (Minari ids, arrays, ...).")
        expert = _load_role("expert_data", self.expert_data, SOURCE_EXPERT)
        unlabelled = expert.source == SOURCE_UNKNOWN
        if unlabelled.any():  # a new container: a caller's own Transitions keep their labels
            expert = replace(expert, source=np.where(unlabelled, SOURCE_EXPERT, expert.source))
        self.expert_data = expert
        self.imperfect_data = _load_role("imperfect_data", self.imperfect_data, SOURCE_UNKNOWN)
        obs_dim = int(np.prod(observation_space.shape))
        act_dim = int(np.prod(action_space.shape))
        low, high = action_space.low.reshape(-1), action_space.high.reshape(-1)
        for role, data in (("expert_data", expert), ("imperfect_data", self.imperfect_data)):
            if (data.obs_dim, data.action_dim) != (obs_dim, act_dim):
                raise DataError(
                    f"{role} has observations of dim {data.obs_dim} and actions of dim {data.action_dim}, but the env has "
                    f"{self.observation_space} and {self.action_space}: pass a dataset recorded in this env."
                )
            outside = (data.actions < low - 1e-3 * (high - low)) | (data.actions > high + 1e-3 * (high - low))
            if outside.any():
                raise DataError(
                    f"{int(outside.any(axis=1).sum())} actions of {role} lie outside the env's action bounds [{low}, {high}]: "
                    "the data were recorded in another env or with other action units."
                )

    def _loaded_data(self) -> tuple[Transitions, Transitions]:
        """(D^E, D^I) once loaded; a clear error before."""
        if not isinstance(self.expert_data, Transitions) or not isinstance(self.imperfect_data, Transitions):
            raise ValueError("No data loaded: pass expert_data= and imperfect_data= to the constructor or to load().")
        return self.expert_data, self.imperfect_data

    @property
    def union_data(self) -> Transitions:
        """D^U = D^E united with D^I."""
        expert, imperfect = self._loaded_data()
        return expert.concatenate(imperfect)

    def _normalizer_statistics(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        if self.normalize_observations is None:
            return None, None
        expert, imperfect = self._loaded_data()
        parts = {"imperfect": [imperfect], "expert": [expert], "union": [expert, imperfect]}[self.normalize_observations]
        return observation_statistics([part.observations for part in parts])

    def _prepare_buffers(self) -> None:
        """Move expert and union transitions to the device once, in network layout."""
        expert, _ = self._loaded_data()
        self.expert_buffer = TransitionBuffer(expert, self.device, self.rng, self.policy)
        self.union_buffer = TransitionBuffer(self.union_data, self.device, self.rng, self.policy)

    # ------------------------------------------------------------------ model

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.rng = th.Generator(device=self.device)
        if self.seed is None:
            self.rng.seed()
        else:
            self.rng.manual_seed(self.seed)
        self._rng_state = self.rng.get_state()
        self._check_spaces()
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, absorbing=self.absorbing, **self.policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        # every algorithm trains its actor at `learning_rate`; subclasses add their other networks' optimizers
        self.actor_optimizer, self.actor_lr_schedule = self._make_optimizer(self.policy.actor.parameters(), self.learning_rate)
        if self.expert_data is not None and self.imperfect_data is not None:
            self._load_data()
            self.policy.set_normalizer(*self._normalizer_statistics())

    def _make_optimizer(
        self, parameters: Iterable[th.nn.Parameter], learning_rate: float | Schedule
    ) -> tuple[th.optim.Optimizer, Schedule]:
        """An optimizer of the policy's class over ``parameters`` and its own learning-rate schedule."""
        schedule = FloatSchedule(learning_rate)
        optimizer_class: Callable[..., th.optim.Optimizer] = self.policy.optimizer_class
        return optimizer_class(parameters, lr=schedule(1.0), **self.policy.optimizer_kwargs), schedule

    def _optimizer(self, name: str) -> th.optim.Optimizer:
        """The optimizer of the network ``name`` (one of :attr:`optimizer_names`)."""
        optimizer: th.optim.Optimizer = getattr(self, f"{name}_optimizer")
        return optimizer

    def _optimize(self, loss: th.Tensor, *names: str, ascend: tuple[str, ...] = ()) -> None:
        """One backward pass of ``loss``, then one step of each named optimizer.

        Several networks' losses may be summed into ``loss`` when the networks are disjoint and each loss reaches only
        its own (other inputs detached): each network then steps on its own loss's gradient, all from the same
        pre-update parameters. The networks in ``ascend`` have their gradients negated: they maximise ``loss``.
        """
        optimizers = [self._optimizer(name) for name in names]
        for optimizer in optimizers:
            optimizer.zero_grad(set_to_none=True)
        loss.backward()
        for name in ascend:
            for group in self._optimizer(name).param_groups:
                for parameter in group["params"]:
                    if parameter.grad is not None:
                        parameter.grad.neg_()
        for optimizer in optimizers:
            optimizer.step()

    def _update_learning_rates(self) -> None:
        for name in self.optimizer_names:
            lr = getattr(self, f"{name}_lr_schedule")(self._current_progress_remaining)
            update_learning_rate(self._optimizer(name), lr)
            self.logger.record(f"train/{name}_learning_rate", lr)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # the training stream's state, so a loaded model continues it exactly (``load`` puts it back into ``rng``)
        return ["policy", *(f"{name}_optimizer" for name in self.optimizer_names)], ["_rng_state"]

    def save(
        self, path: str | Path | io.BufferedIOBase, exclude: Iterable[str] | None = None, include: Iterable[str] | None = None
    ) -> None:
        """SB3's ``save``, written whole (temporary file, then ``os.replace``) and never with non-finite parameters.

        The file also holds the state of :attr:`rng`, so ``learn`` after ``load`` continues the run exactly.

        :raises NonFiniteError: a parameter is NaN or inf (during ``learn``, the parameters are restored first)
        """
        if not self._parameters_finite():
            if getattr(self, "_last_good_state", None) is not None:
                self._raise_non_finite(f"a policy parameter at a save at step {self.num_timesteps}")
            raise NonFiniteError(f"{type(self).__name__}: a policy parameter is NaN or inf; not saved to {path}.")
        self._rng_state = self.rng.get_state()
        save_whole(lambda target: BaseAlgorithm.save(self, target, exclude, include), path)

    def _excluded_save_params(self) -> list[str]:
        # Datasets are never pickled into a model: pass them again to load() to continue training.
        return [
            *super()._excluded_save_params(),
            "expert_data",
            "imperfect_data",
            "expert_buffer",
            "union_buffer",
            "rng",
            "_rng_state",
            "_log_values",
            "_last_good_state",
        ]

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfOfflineAlgorithm],
        path: Any,
        env: GymEnv | str | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        expert_data: DataSource | None = None,
        imperfect_data: DataSource | None = None,
        **kwargs: Any,
    ) -> SelfOfflineAlgorithm:
        """Load a saved model; ``env`` (instance or id) is needed only to continue training, as are the datasets."""
        if isinstance(path, str | Path):
            path = check_model_zip(path)
        if isinstance(env, str):
            env = maybe_make_env(env, verbose=0)
        model = super().load(
            path, env, device, custom_objects, print_system_info, force_reset,
            expert_data=expert_data, imperfect_data=imperfect_data, **kwargs,
        )  # fmt: skip
        model.rng.set_state(model._rng_state.cpu())
        return model  # type: ignore[return-value]

    # ------------------------------------------------------------------ training

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """Run ``gradient_steps`` updates of this algorithm, recording losses with :meth:`_record`."""
        raise NotImplementedError

    def _record(self, key: str, value: th.Tensor) -> None:
        """Keep a detached scalar tensor on the device; it is averaged and logged every ``log_interval`` steps."""
        self._log_values[key].append(value.detach())

    def _snapshot(self) -> dict[str, Any]:
        names, _ = self._get_torch_save_params()
        return {**{name: copy.deepcopy(getattr(self, name).state_dict()) for name in names}, "rng": self.rng.get_state()}

    def _restore(self, state: dict[str, Any]) -> None:
        for name, value in state.items():
            if name == "rng":
                self.rng.set_state(value)
            else:
                getattr(self, name).load_state_dict(value)

    def _parameters_finite(self) -> bool:
        return bool(th.stack([p.isfinite().all() for p in self.policy.parameters()]).all())

    def _dump_logs(self) -> None:  # type: ignore[override]
        """Average recorded values (one device transfer), stop on non-finite values, write the logger."""
        keys = list(self._log_values)
        if keys:
            stacked = [th.stack(self._log_values[k]).float() for k in keys]
            means = th.stack([s.mean() for s in stacked]).cpu().tolist()
            params_finite = self._parameters_finite()
            for key, values, mean in zip(keys, stacked, means, strict=True):
                if not np.isfinite(mean):
                    first_bad = int(th.nonzero(~values.isfinite())[0, 0]) if not values.isfinite().all() else 0
                    self._raise_non_finite(f"'{key}' at step {self.num_timesteps - len(values) + first_bad + 1}")
                self.logger.record(key, mean)
            if not params_finite:
                self._raise_non_finite(f"a policy parameter by step {self.num_timesteps}")
            self._log_values.clear()
        self._last_good_state, self._last_good_step = self._snapshot(), self.num_timesteps
        elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        self.logger.record("time/fps", int((self.num_timesteps - self._num_timesteps_at_start) / elapsed))
        self.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    def _raise_non_finite(self, what: str) -> None:
        """Restore the last finite state, its step count included, and raise :class:`NonFiniteError`."""
        self._restore(self._last_good_state)
        self._n_updates -= self.num_timesteps - self._last_good_step
        self.num_timesteps = self._last_good_step
        raise NonFiniteError(
            f"{type(self).__name__}: non-finite value in {what}. Parameters, optimizers and num_timesteps were restored "
            f"to their last finite state (step {self._last_good_step}); no save ever holds non-finite parameters. Lower "
            "the learning rates or raise the gradient penalties."
        )

    def learn(
        self: SelfOfflineAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1000,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfOfflineAlgorithm:
        """Train for ``total_timesteps`` gradient steps; callbacks see every step, logs every ``log_interval`` steps.

        ``tb_log_name`` defaults to the algorithm's class name, as SB3's algorithms name their runs.
        """
        if self.env is None:
            raise ValueError("learn() needs an env: pass env= to the constructor or to load(), or call set_env().")
        if not isinstance(self.expert_data, Transitions) or not isinstance(self.imperfect_data, Transitions):
            raise ValueError("learn() needs data: pass expert_data= and imperfect_data= to the constructor or to load().")
        tb_log_name = tb_log_name or type(self).__name__
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        self._prepare_buffers()
        self._log_values: defaultdict[str, list[th.Tensor]] = defaultdict(list)
        self._last_good_state, self._last_good_step = self._snapshot(), self.num_timesteps
        callback.on_training_start(locals(), globals())
        self.policy.set_training_mode(True)
        while self.num_timesteps < total_timesteps:
            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
            self._update_learning_rates()
            self.train(gradient_steps=1, batch_size=self.batch_size)
            self.num_timesteps += 1
            self._n_updates += 1
            callback.update_locals(locals())
            if not callback.on_step():
                break
            if log_interval > 0 and self.num_timesteps % log_interval == 0:
                self._dump_logs()
        if self._log_values:
            self._dump_logs()
        callback.on_training_end()
        return self
