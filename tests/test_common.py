"""The OfflineAlgorithm contract, for every algorithm: learn loop, callbacks, logging, save/load, seeding, bad input."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor

from sb3_demodice import BC, BCND, ISWBC, DataError, DemoDICE, NonFiniteError, ValueDICE
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.data.loader import load_transitions
from sb3_demodice.data.transitions import SOURCE_EXPERT, SOURCE_UNKNOWN

SMALL = {"policy_kwargs": {"net_arch": [32]}, "batch_size": 32}

#: Every algorithm with the kwargs that make it small; the contract tests run on each.
ALGOS: list[tuple[type[OfflineAlgorithm], dict[str, Any]]] = [
    (BC, {"beta": 0.5}),
    (DemoDICE, {"learning_rate": 3e-4}),
    (ValueDICE, {"learning_rate": 1e-4}),
    (BCND, {"n_policies": 2, "policy_steps": 20}),
    (ISWBC, {}),
]


def make(algo: type[OfflineAlgorithm], kwargs: dict[str, Any], datasets: dict[str, str], **extra: Any) -> OfflineAlgorithm:
    return algo("MlpPolicy", "Pendulum-v1", datasets["expert"], datasets["random"], **{"seed": 0, **SMALL, **kwargs, **extra})


def params(model: OfflineAlgorithm) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in model.policy.parameters()])


@pytest.fixture(params=ALGOS, ids=lambda a: a[0].__name__)
def algo(request):
    return request.param


def test_save_load_predicts_identically_without_env_and_continues_training(algo, pendulum_datasets, tmp_path):
    cls, kwargs = algo
    model = make(cls, kwargs, pendulum_datasets).learn(50)
    model.save(tmp_path / "model.zip")
    loaded = cls.load(tmp_path / "model.zip")  # no env, no data: enough to predict
    obs = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert th.equal(loaded.policy.obs_mean, model.policy.obs_mean)
    assert loaded.expert_data is None  # datasets are never pickled into the model
    with pytest.raises(ValueError, match="learn\\(\\) needs an env"):
        loaded.learn(1)
    # with env and data again, training continues from the saved optimizer state
    resumed = cls.load(tmp_path / "model.zip", env="Pendulum-v1", expert_data=pendulum_datasets["expert"],
                       imperfect_data=pendulum_datasets["random"])  # fmt: skip
    for name in model.optimizer_names:
        saved = getattr(model, f"{name}_optimizer").state_dict()["state"]
        restored = getattr(resumed, f"{name}_optimizer").state_dict()["state"]
        assert saved.keys() == restored.keys() and all(th.equal(saved[k]["exp_avg"], restored[k]["exp_avg"]) for k in saved)
    resumed.learn(20, reset_num_timesteps=False)
    assert resumed.num_timesteps == 70
    mean, _ = evaluate_policy(resumed, Monitor(gym.make("Pendulum-v1", max_episode_steps=20)), n_eval_episodes=1)
    assert np.isfinite(mean)


def test_same_seed_same_parameters(algo, pendulum_datasets):
    cls, kwargs = algo
    first, second = (make(cls, kwargs, pendulum_datasets).learn(40) for _ in range(2))
    assert th.equal(params(first), params(second))
    other = make(cls, kwargs, pendulum_datasets, seed=1).learn(40)
    assert not th.equal(params(first), params(other))


def test_training_draws_only_from_the_model_generator(algo, pendulum_datasets):
    """Every draw of a gradient step comes from ``model.rng``: the global torch RNG between steps changes nothing,
    and restoring the generator's state (with parameters and optimizers) replays the same updates."""
    cls, kwargs = algo
    reference, disturbed = (make(cls, kwargs, pendulum_datasets) for _ in range(2))
    assert isinstance(reference.rng, th.Generator) and reference.rng.device == reference.device
    reference.learn(40)

    class Disturb(BaseCallback):
        def _on_step(self) -> bool:
            th.manual_seed(int(self.num_timesteps) * 7919)
            th.rand(3)
            return True

    disturbed.learn(40, callback=Disturb())
    assert th.equal(params(reference), params(disturbed))
    state = reference.rng.get_state()
    snapshot = reference._snapshot()
    first = params(reference.learn(10, reset_num_timesteps=False))
    reference._restore(snapshot)
    reference.rng.set_state(state)
    reference.num_timesteps -= 10
    reference._n_updates -= 10
    assert th.equal(first, params(reference.learn(10, reset_num_timesteps=False)))


class Recorder(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.events: list[tuple[str, int]] = []

    def _on_training_start(self) -> None:
        self.events.append(("start", self.num_timesteps))

    def _on_step(self) -> bool:
        self.events.append(("step", self.num_timesteps))
        return True

    def _on_training_end(self) -> None:
        self.events.append(("end", self.num_timesteps))


def test_callbacks_fire_at_every_gradient_step(algo, pendulum_datasets, tmp_path):
    cls, kwargs = algo
    model = make(cls, kwargs, pendulum_datasets)
    recorder = Recorder()
    eval_env = Monitor(gym.make("Pendulum-v1", max_episode_steps=20))
    evaluation = EvalCallback(eval_env, eval_freq=15, n_eval_episodes=1, log_path=str(tmp_path / "eval"), verbose=0)
    checkpoint = CheckpointCallback(save_freq=20, save_path=str(tmp_path / "ckpt"), name_prefix="m")
    model.learn(45, callback=[recorder, evaluation, checkpoint], progress_bar=True)
    assert recorder.events[0] == ("start", 0) and recorder.events[-1] == ("end", 45)
    assert [t for e, t in recorder.events if e == "step"] == list(range(1, 46))
    assert np.load(tmp_path / "eval" / "evaluations.npz")["timesteps"].tolist() == [15, 30, 45]
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["m_20_steps.zip", "m_40_steps.zip"]


def test_stopping_callback_and_continued_counting(algo, pendulum_datasets):
    cls, kwargs = algo
    model = make(cls, kwargs, pendulum_datasets)

    class StopAt(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps < 7

    model.learn(100, callback=StopAt())
    assert model.num_timesteps == 7
    model.learn(5, reset_num_timesteps=False)
    assert model.num_timesteps == 12


def test_learning_rate_schedule_advances_and_logs_reach_csv_and_tensorboard(algo, pendulum_datasets, tmp_path):
    cls, kwargs = algo
    model = make(cls, kwargs, pendulum_datasets, learning_rate=lambda progress: 1e-3 * progress)
    model.set_logger(configure(str(tmp_path), ["csv", "tensorboard"]))
    model.learn(30, log_interval=10)
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["time/total_timesteps"]) for r in rows] == [10, 20, 30]
    name = model.optimizer_names[0]  # the actor's (or BCND's policies') optimizer follows `learning_rate`
    lrs = [float(r[f"train/{name}_learning_rate"]) for r in rows]
    assert lrs[0] > lrs[1] > lrs[2] > 0
    losses = [k for k in rows[0] if k.startswith("train/") and k.endswith("loss")]
    assert losses and all(np.isfinite(float(r[k])) for r in rows for k in losses) and float(rows[-1]["time/fps"]) > 0
    assert any(Path(tmp_path).glob("events.out.tfevents.*"))


def test_policy_carries_the_normaliser_and_works_with_evaluate_policy(algo, pendulum_datasets):
    cls, kwargs = algo
    model = make(cls, kwargs, pendulum_datasets)
    source = {"imperfect": model.imperfect_data, "expert": model.expert_data}[model.normalize_observations]
    np.testing.assert_allclose(model.policy.obs_mean.numpy(), source.observations.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(model.policy.obs_std.numpy(), source.observations.std(0) + 1e-3, rtol=1e-5)
    model.learn(10)
    mean, _ = evaluate_policy(model, Monitor(gym.make("Pendulum-v1", max_episode_steps=20)), n_eval_episodes=2)
    assert np.isfinite(mean) and mean < 0
    actions, _ = model.predict(np.zeros((4, 3), np.float32))
    assert actions.shape == (4, 1) and np.all(np.abs(actions) <= 2.0)


def test_non_finite_parameter_stops_with_the_step_and_restores_the_last_finite_state(algo, pendulum_datasets):
    cls, kwargs = algo
    model = make(cls, kwargs, pendulum_datasets)
    model.learn(20, log_interval=10)
    good = params(model).clone()

    class Poison(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 25:
                with th.no_grad():
                    next(self.model.policy.actor.parameters()).fill_(float("nan"))
            return True

    # the step after the poisoning is the first whose losses are non-finite; BCND's loss at that step may not use
    # the poisoned member of its ensemble, then the parameter check at the next log names the interval
    found = "('[^']+' at step 26|a policy parameter by step 30)"
    with pytest.raises(NonFiniteError, match=f"non-finite value in {found}.*restored .*step 20"):
        model.learn(20, callback=Poison(), log_interval=10, reset_num_timesteps=False)
    assert th.equal(params(model), good)


def test_data_that_does_not_match_the_env_is_refused(algo, pendulum_datasets):
    cls, kwargs = algo
    with pytest.raises(DataError, match="expert_data has observations of dim 3.*recorded in this env"):
        cls("MlpPolicy", "MountainCarContinuous-v0", pendulum_datasets["expert"], pendulum_datasets["random"], **kwargs)
    with pytest.raises(DataError, match="only continuous \\(Box\\) action spaces"):
        cls("MlpPolicy", "CartPole-v1", pendulum_datasets["expert"], pendulum_datasets["random"], **kwargs)
    scaled = {"observations": np.zeros((5, 3)), "actions": np.full((5, 1), 3.0), "next_observations": np.zeros((5, 3))}
    with pytest.raises(DataError, match="5 actions of expert_data lie outside the env's action bounds"):
        cls("MlpPolicy", "Pendulum-v1", scaled, pendulum_datasets["random"], **kwargs)
    with pytest.raises(ValueError, match="needs expert_data and imperfect_data"):
        cls("MlpPolicy", "Pendulum-v1", **kwargs)


def test_loading_with_an_env_of_other_spaces_fails(algo, pendulum_datasets, tmp_path):
    cls, kwargs = algo
    make(cls, kwargs, pendulum_datasets).save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        cls.load(tmp_path / "model.zip", env=gym.make("MountainCarContinuous-v0"))


def test_tensorboard_runs_are_named_after_the_algorithm(algo, pendulum_datasets, tmp_path):
    cls, kwargs = algo
    make(cls, kwargs, pendulum_datasets, tensorboard_log=str(tmp_path)).learn(3)
    assert [p.name for p in tmp_path.iterdir()] == [f"{cls.__name__}_1"]


def test_adam_is_fused_by_default_and_optimizer_kwargs_override_it(algo, pendulum_datasets):
    cls, kwargs = algo
    model = make(cls, kwargs, pendulum_datasets)
    for name in model.optimizer_names:
        assert getattr(model, f"{name}_optimizer").defaults["fused"] is True
    plain = make(cls, kwargs, pendulum_datasets, policy_kwargs={"net_arch": [32], "optimizer_kwargs": {}})
    for name in plain.optimizer_names:
        assert not getattr(plain, f"{name}_optimizer").defaults["fused"]


def test_policy_save_then_policy_class_load_predicts_identically(algo, pendulum_datasets, tmp_path):
    model = make(*algo, pendulum_datasets)
    model.learn(20)
    model.policy.save(tmp_path / "policy.pth")
    loaded = type(model.policy).load(tmp_path / "policy.pth")
    assert type(loaded) is type(model.policy)
    obs = np.random.default_rng(0).normal(size=(16, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    th.testing.assert_close(loaded.obs_std, model.policy.obs_std)


def test_traced_policy_runs_at_any_batch_size(algo, pendulum_datasets):
    model = make(*algo, pendulum_datasets)
    model.policy.set_training_mode(False)

    class Deterministic(th.nn.Module):
        def __init__(self, policy: th.nn.Module) -> None:
            super().__init__()
            self.policy = policy

        def forward(self, obs: th.Tensor) -> th.Tensor:
            return self.policy(obs, deterministic=True)

    traced = th.jit.trace(Deterministic(model.policy), th.zeros(4, 3))
    obs = th.randn(7, 3)
    th.testing.assert_close(traced(obs), model.policy(obs, deterministic=True))


class _DictObservation(gym.ObservationWrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Dict({"state": env.observation_space})

    def observation(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {"state": obs}


class _ImageObservation(gym.ObservationWrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)

    def observation(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((8, 8, 3), np.uint8)


def test_dict_and_image_observations_and_vecnormalize_are_refused_with_the_fix(pendulum_datasets):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    data = (pendulum_datasets["expert"], pendulum_datasets["random"])
    with pytest.raises(ValueError, match="FlattenObservation"):
        BC("MlpPolicy", _DictObservation(gym.make("Pendulum-v1")), *data)
    with pytest.raises(ValueError, match="Image observations are not supported"):
        BC("MlpPolicy", _ImageObservation(gym.make("Pendulum-v1")), *data)
    with pytest.raises(ValueError, match="normalised twice"):
        BC("MlpPolicy", VecNormalize(make_vec_env("Pendulum-v1")), *data)
    model = BC("MlpPolicy", "Pendulum-v1", *data, **SMALL)
    with pytest.raises(ValueError, match="normalised twice"):
        model.set_env(VecNormalize(make_vec_env("Pendulum-v1")))
    model.set_env(VecNormalize(make_vec_env("Pendulum-v1"), norm_obs=False))  # reward normalisation alone is harmless


def test_the_callers_data_is_left_as_it_is(algo, pendulum_datasets):
    """The model labels unlabelled expert rows and lays the data out for its networks in new arrays only."""
    cls, kwargs = algo
    expert, imperfect = load_transitions(pendulum_datasets["expert"]), load_transitions(pendulum_datasets["random"])
    before = {name: (getattr(expert, name).copy(), getattr(imperfect, name).copy()) for name in ("observations", "source")}
    assert (expert.source == SOURCE_UNKNOWN).all()
    model = cls("MlpPolicy", "Pendulum-v1", expert, imperfect, **{"seed": 0, **SMALL, **kwargs})
    model.learn(5)
    for name, (expert_before, imperfect_before) in before.items():
        np.testing.assert_array_equal(getattr(expert, name), expert_before)
        np.testing.assert_array_equal(getattr(imperfect, name), imperfect_before)
    assert (model.expert_data.source == SOURCE_EXPERT).all()
