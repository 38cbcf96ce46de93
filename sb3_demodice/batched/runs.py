"""K runs of one algorithm on one dataset pair, trained in one process by one batched update per step."""

from __future__ import annotations

import sys
import time
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Generic, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback

from sb3_demodice.batched.stacked import StackedAdam, StackedParameters, _optimizer_params
from sb3_demodice.batched.updates import BatchedUpdate, update_class
from sb3_demodice.common.offline_algorithm import NonFiniteError, OfflineAlgorithm
from sb3_demodice.data.loader import DataSource, load_transitions
from sb3_demodice.data.transitions import SOURCE_EXPERT, SOURCE_UNKNOWN, Transitions

SelfBatchedRuns = TypeVar("SelfBatchedRuns", bound="BatchedRuns[Any]")
#: The members' algorithm: ``BatchedRuns[DemoDICE]`` holds DemoDICE models.
AlgorithmT = TypeVar("AlgorithmT", bound=OfflineAlgorithm)
#: ``callback`` of :meth:`BatchedRuns.learn`: one for every member, or a factory (member index, model) -> callback.
MemberCallbacks = Sequence[MaybeCallback] | Callable[[int, OfflineAlgorithm], MaybeCallback] | None


class BatchedRuns(Generic[AlgorithmT]):
    """K ordinary models of one algorithm, trained together: one batched forward/backward/Adam step per timestep.

    Member i is the run its model would be alone: it starts from its own initial parameters, draws its batches and
    every other random number from its own ``rng`` in the standalone order, and steps at its own learning rates, so
    its parameters follow the standalone run's to float rounding (the matmuls are batched). Members may differ in
    settings that change no shape and no random draw (:attr:`BatchedUpdate.per_member`: ``alpha``, learning rates,
    penalty coefficients, ``beta``, ...); everything else must be equal, and the data the same.

    Each member keeps its own logger (its own stdout/CSV/tensorboard run, the keys of a standalone run) and its own
    callbacks, which see the member model with its current parameters at every step: a member is then read, saved,
    evaluated and continued exactly like a standalone model. A member whose loss or parameters become non-finite,
    or whose callback returns False, stops alone: its parameters and optimizers go back to their last finite state
    (as a standalone run's), its :class:`NonFiniteError` naming member and step is kept in :attr:`errors` and
    warned, and the others go on.

    :param models: the members, built as standalone models (same algorithm, architecture, data and step count)
    """

    def __init__(self, models: Sequence[AlgorithmT]) -> None:
        if not models:
            raise ValueError("BatchedRuns needs at least one model.")
        self.members = list(models)
        self.update_class = update_class(type(models[0]))
        check_batchable(self.members)
        #: member index -> the error that stopped it
        self.errors: dict[int, Exception] = {}

    # ------------------------------------------------------------------ the models

    @property
    def models(self) -> list[AlgorithmT]:
        """The K member models (ordinary standalone models between ``learn`` calls)."""
        return list(self.members)

    def __len__(self) -> int:
        return len(self.members)

    def __getitem__(self, i: int) -> AlgorithmT:
        return self.members[i]

    def __iter__(self) -> Iterator[AlgorithmT]:
        return iter(self.members)

    # ------------------------------------------------------------------ packing

    def _pack(self, active: list[int]) -> None:
        """Stack the active members' parameters and optimizer states."""
        models = [self.members[i] for i in active]
        self._active = active
        self._params = StackedParameters(models)
        self._optimizers = {
            name: StackedAdam(
                self._params.groups[name],
                getattr(models[0], f"{name}_optimizer"),
                [getattr(m, f"{name}_optimizer") for m in models],
                [_optimizer_params(m, name) for m in models],
            )
            for name in self._params.names
        }
        self._update: BatchedUpdate = self.update_class(models, self._params)
        self._take_snapshot()

    def _unpack(self) -> None:
        """Give the active members their parameters and optimizer states back as their own tensors."""
        for position, i in enumerate(self._active):
            model = self.members[i]
            for name, optimizer in self._optimizers.items():
                member_optimizer = getattr(model, f"{name}_optimizer")
                states = optimizer.member_state(position, model.device)
                if optimizer.step_count > 0:
                    for parameter, state in zip(_optimizer_params(model, name), states, strict=True):
                        member_optimizer.state[parameter] = state
                lr = self._last_lrs.get(name)
                if lr is not None:
                    for group in member_optimizer.param_groups:
                        group["lr"] = lr[position]
        self._params.release()

    def _take_snapshot(self) -> None:
        self._snapshot = (
            [leaf.detach().clone() for leaf in self._params.all_leaves()],
            {name: (opt.snapshot(), opt.step_count) for name, opt in self._optimizers.items()},
            [self.members[i].num_timesteps for i in self._active],
        )

    def _restore_member(self, position: int) -> int:
        """Put the last snapshot of the member at ``position`` into its own (unpacked) model; returns its step."""
        leaves, optimizers, steps = self._snapshot
        model = self.members[self._active[position]]
        member_params = [p for name in self._params.names for p in _optimizer_params(model, name)]
        with th.no_grad():
            for parameter, leaf in zip(member_params, leaves, strict=True):
                parameter.copy_(leaf[position])
        for name, (tensors, step_count) in optimizers.items():
            params = _optimizer_params(model, name)
            optimizer = getattr(model, f"{name}_optimizer")
            half = len(tensors) // 2
            for j, parameter in enumerate(params):
                if step_count > 0:
                    step_device = self.members[0].device if self._optimizers[name].fused else th.device("cpu")
                    optimizer.state[parameter] = {
                        "step": th.tensor(step_count, dtype=th.float32, device=step_device),
                        "exp_avg": tensors[j][position].clone(),
                        "exp_avg_sq": tensors[half + j][position].clone(),
                    }
                else:
                    optimizer.state.pop(parameter, None)
        return steps[position]

    # ------------------------------------------------------------------ training

    def learn(
        self: SelfBatchedRuns,
        total_timesteps: int,
        callback: MemberCallbacks = None,
        log_interval: int = 1000,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBatchedRuns:
        """Train every member for ``total_timesteps`` gradient steps (see :meth:`OfflineAlgorithm.learn`).

        :param callback: None, one callback (or list of callbacks) per member, or a factory
            ``(member index, model) -> callback``; a callback instance belongs to one member
        :param tb_log_name: tensorboard run name prefix; member i's run is ``<name>_member<i>``
        """
        callbacks = self._member_callbacks(callback)
        name = tb_log_name or type(self.members[0]).__name__
        active, hooks = [], {}
        for i, model in enumerate(self.members):
            if i in self.errors:
                continue
            if model.env is None or not isinstance(model.expert_data, Transitions):
                raise ValueError(f"Member {i} needs an env and data to learn: pass env= and the datasets to load().")
            _, hooks[i] = model._setup_learn(
                total_timesteps, callbacks[i], reset_num_timesteps, f"{name}_member{i}", progress_bar
            )
            active.append(i)
        steps = {self.members[i].num_timesteps for i in active}
        if len(steps) > 1:
            raise ValueError(f"Members must be at the same step to train together, got steps {sorted(steps)}.")
        for i in active:
            hooks[i].on_training_start(locals(), globals())
            self.members[i].policy.set_training_mode(True)
        self._last_lrs: dict[str, list[float]] = {}
        self._log: defaultdict[str, list[th.Tensor]] = defaultdict(list)
        if active:
            self._pack(active)
        try:
            self._loop(hooks, log_interval)
        finally:
            if self._active:
                self._unpack()
            self._active = []
        for hook in hooks.values():
            hook.on_training_end()
        return self

    def _loop(self, hooks: dict[int, BaseCallback], log_interval: int) -> None:
        while self._active:
            lead = self.members[self._active[0]]
            if lead.num_timesteps >= lead._total_timesteps:
                break
            models = [self.members[i] for i in self._active]
            for model in models:
                model._update_current_progress_remaining(model.num_timesteps, model._total_timesteps)
            self._last_lrs = {
                name: [getattr(m, f"{name}_lr_schedule")(m._current_progress_remaining) for m in models]
                for name in self._params.names
            }
            stacked = _stack_draws([self._update.draw(m) for m in models])
            loss, names, records = self._update.loss(stacked, lead._n_updates)
            for optimizer in self._optimizers.values():
                optimizer.zero_grad()
            loss.backward()
            for name in getattr(self._update, "negate", ()):
                for leaf in self._params.groups[name]:
                    if leaf.grad is not None:
                        leaf.grad.neg_()
            for name in names:
                self._optimizers[name].step(self._last_lrs[name])
            for key, value in records.items():
                self._log[key].append(value.detach())
            stopped = []
            for position, (i, model) in enumerate(zip(self._active, models, strict=True)):
                model.num_timesteps += 1
                model._n_updates += 1
                hooks[i].update_locals(locals())
                if not hooks[i].on_step():
                    stopped.append(position)
            if log_interval > 0 and lead.num_timesteps % log_interval == 0:
                self._dump_logs()
            if stopped:
                self._drop(stopped, restore=False)
        if self._active and self._log:
            self._dump_logs()

    def _drop(self, positions: list[int], restore: bool) -> None:
        """Take members out of the batch (restoring their last finite state if ``restore``) and go on without them."""
        active = list(self._active)
        self._unpack()
        for position in positions:
            if restore:
                self._restore_member(position)
        remaining = [i for p, i in enumerate(active) if p not in positions]
        self._active = []
        self._log.clear()
        if remaining:
            self._pack(remaining)

    def _dump_logs(self) -> None:
        """Each member's :meth:`OfflineAlgorithm._dump_logs`: averages to its logger, non-finite values stop it."""
        keys = list(self._log)
        stacked = [th.stack(self._log[k]).float() for k in keys]  # (T, K) each
        means = th.stack([s.mean(dim=0) for s in stacked]).cpu().numpy() if keys else np.zeros((0, len(self._active)))
        params_finite = self._params.finite().cpu().tolist()
        failed: list[int] = []
        for position, i in enumerate(self._active):
            model = self.members[i]
            problem = None
            for key, values, mean in zip(keys, stacked, means[:, position], strict=True):
                if not np.isfinite(mean):
                    column = values[:, position]
                    first_bad = int(th.nonzero(~column.isfinite())[0, 0]) if not column.isfinite().all() else 0
                    problem = f"'{key}' at step {model.num_timesteps - len(values) + first_bad + 1}"
                    break
                model.logger.record(key, float(mean))
            if problem is None and not params_finite[position]:
                problem = f"a policy parameter by step {model.num_timesteps}"
            if problem is not None:
                failed.append(position)
                self._fail(i, position, problem)
                continue
            for key, value in getattr(self._update, "member_extras", lambda _: {})(position).items():
                model.logger.record(key, value)
            for name, lrs in self._last_lrs.items():
                model.logger.record(f"train/{name}_learning_rate", lrs[position])
            elapsed = max((time.time_ns() - model.start_time) / 1e9, sys.float_info.epsilon)
            model.logger.record("time/fps", int((model.num_timesteps - model._num_timesteps_at_start) / elapsed))
            model.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
            model.logger.record("time/total_timesteps", model.num_timesteps, exclude="tensorboard")
            model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
            model.logger.dump(step=model.num_timesteps)
        getattr(self._update, "reset_extras", lambda: None)()
        self._log.clear()
        if failed:
            self._drop(failed, restore=True)
        else:
            self._take_snapshot()

    def _fail(self, i: int, position: int, problem: str) -> None:
        model = self.members[i]
        last_good = self._snapshot[2][position]
        error = NonFiniteError(
            f"member {i} (seed {model.seed}) of {len(self.members)}: {type(model).__name__}: non-finite value in {problem}. "
            f"Its parameters and optimizers were restored to their last finite state (step {last_good}); the other "
            "members go on. Lower its learning rates or raise its gradient penalties."
        )
        self.errors[i] = error
        warnings.warn(str(error), RuntimeWarning, stacklevel=3)

    def _member_callbacks(self, callback: MemberCallbacks) -> list[MaybeCallback]:
        if callback is None:
            return [None] * len(self.members)
        if callable(callback) and not isinstance(callback, BaseCallback):
            return [callback(i, model) for i, model in enumerate(self.members)]
        if isinstance(callback, BaseCallback) or len(callback) != len(self.members):
            raise ValueError(
                f"callback must be None, a list of {len(self.members)} callbacks (one per member: a callback belongs to "
                "one model) or a factory (member index, model) -> callback."
            )
        return list(callback)


def _stack_draws(draws: list[dict[str, th.Tensor]]) -> dict[str, th.Tensor]:
    return {key: th.stack([d[key] for d in draws]) for key in draws[0]}


def _setting(model: OfflineAlgorithm, name: str) -> Any:
    value = getattr(model, name)
    return value if isinstance(value, (int, float, str, bool, type(None))) else repr(value)


def batch_key(model: OfflineAlgorithm) -> tuple[Any, ...]:
    """What must be equal for models to share a batch: algorithm, spaces, architecture, shared settings, step.

    The data may differ (each member samples its own rows; members on the same data share them). Runs with equal
    keys can be trained by one :class:`BatchedRuns`.
    """
    update = update_class(type(model))
    policy = model.policy
    constructor = {k: repr(v) for k, v in sorted(policy._get_constructor_parameters().items()) if k != "lr_schedule"}
    shared = tuple((name, _setting(model, name)) for name in update.shared)
    return (type(model).__name__, str(model.device), tuple(constructor.items()), shared, model.num_timesteps)


def _differences(a: tuple[tuple[str, Any], ...], b: tuple[tuple[str, Any], ...], show: Callable[[Any], str]) -> str:
    """The entries of two :func:`batch_key` parts (``(name, value)`` pairs) that differ, each value through ``show``,
    e.g. ``episode_split_every: 0 vs 10000``."""
    first, second = dict(a), dict(b)
    names = [n for n in first | second if first.get(n) != second.get(n)]
    return ", ".join(f"{n}: {show(first.get(n))} vs {show(second.get(n))}" for n in names)


def check_batchable(models: Sequence[OfflineAlgorithm]) -> None:
    """Raise a clear error unless the models can share a batch (see :func:`batch_key`)."""
    kinds = {type(m) for m in models}
    if len(kinds) != 1:
        raise ValueError(f"Members must be of one algorithm, got {sorted(k.__name__ for k in kinds)}.")
    update_class(type(models[0])).validate(models)
    reference = batch_key(models[0])
    for i, model in enumerate(models[1:], start=1):
        key = batch_key(model)
        if key != reference:
            differing = [
                f"{name} ({_differences(a, b, str if name == 'policy' else repr)})"
                if name in ("policy", "settings")
                else f"{name} ({a!r} vs {b!r})"
                for name, a, b in zip(("algorithm", "device", "policy", "settings", "step"), reference, key, strict=True)
                if a != b
            ]
            raise ValueError(
                f"Member {i} can not share a batch with member 0: they differ in {', '.join(differing)}. Only "
                f"{', '.join(update_class(type(model)).per_member)} may differ between members."
            )


def train_members(
    algorithm: type[AlgorithmT],
    policy: str | type,
    env: GymEnv | str,
    expert_data: DataSource,
    imperfect_data: DataSource,
    seeds: Sequence[int],
    **kwargs: Any,
) -> BatchedRuns[AlgorithmT]:
    """Build ``len(seeds)`` members ``algorithm(policy, env, expert_data, imperfect_data, seed=s, **kwargs)`` and batch
    them. A keyword given as a list or tuple of ``len(seeds)`` values is per member (``alpha=[0.0, 0.05, 0.1]``);
    any other value is shared. The data are loaded once and shared.

    :return: the :class:`BatchedRuns`; call ``.learn(n)`` on it and read ``.models``
    """
    k = len(seeds)
    per_member = {key: list(v) for key, v in kwargs.items() if isinstance(v, (list, tuple)) and len(v) == k and k > 1}
    allowed = update_class(algorithm).per_member
    wrong = sorted(set(per_member) - set(allowed))
    if wrong:
        raise ValueError(f"{wrong} can not differ between members of one batch; per-member settings are {list(allowed)}.")
    expert = load_transitions(expert_data, source=SOURCE_EXPERT)
    imperfect = load_transitions(imperfect_data, source=SOURCE_UNKNOWN)
    models = []
    for i, seed in enumerate(seeds):
        member_kwargs = {**kwargs, **{key: values[i] for key, values in per_member.items()}}
        models.append(algorithm(policy, env, expert, imperfect, seed=seed, **member_kwargs))
    return BatchedRuns(models)
