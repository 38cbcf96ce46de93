"""No code runs from files a user did not write: crafted model zips and YAML files are read without running them."""

from __future__ import annotations

import base64
import collections
import json
import os
import zipfile
from pathlib import Path

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3 import PPO, SAC

from sb3_demodice import BC, DemoDICE
from sb3_demodice.common.model_files import ModelFileError
from sb3_demodice.data.experts import load_model
from sb3_demodice.data.transitions import DataError
from sb3_demodice.safe_load import UnsafeModelError, safe_load


class WritesAFile:
    """Unpickling it writes ``path``: the stand-in for any code a crafted file runs."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (Path.write_text, (Path(self.path), "ran"))


def pickled(obj: object) -> dict[str, str]:
    return {":type:": "<class 'gymnasium.spaces.box.Box'>", ":serialized:": base64.b64encode(cloudpickle.dumps(obj)).decode()}


def craft(model_zip: Path, out: Path, marker: Path, keys: tuple[str, ...] = ("observation_space", "extra")) -> Path:
    """A copy of ``model_zip`` whose ``keys`` hold a pickle that writes ``marker``; the plain fields are kept."""
    with zipfile.ZipFile(model_zip) as archive:
        parts = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(parts["data"])
    for key in keys:
        data[key] = {**data.get(key, {}), **pickled(WritesAFile(marker))}
    parts["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(out, "w") as archive:
        for name, content in parts.items():
            archive.writestr(name, content)
    return out


def small_data(n: int = 64) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 3))
    return {"observations": obs, "actions": rng.uniform(-2, 2, (n, 1)), "next_observations": obs + 0.1}


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("models")
    env = gym.make("Pendulum-v1")
    data = small_data()
    kwargs = {"net_arch": [8], "activation_fn": th.nn.Tanh}
    made = {
        "BC": BC("MlpPolicy", env, data, data, policy_kwargs=kwargs, seed=0),
        "DemoDICE": DemoDICE("MlpPolicy", env, data, data, policy_kwargs={"net_arch": [8]}, seed=0),
        "SAC": SAC("MlpPolicy", env, buffer_size=10, policy_kwargs={"net_arch": [8]}, seed=0),
        "PPO": PPO("MlpPolicy", env, n_steps=64, clip_range=0.15, policy_kwargs={"net_arch": [8]}, seed=0),
    }
    for name, model in made.items():
        model.save(folder / f"{name}.zip")
    return {name: folder / f"{name}.zip" for name in made}


CLASSES = {"BC": BC, "DemoDICE": DemoDICE, "SAC": SAC, "PPO": PPO}


@pytest.mark.parametrize("name", list(CLASSES))
def test_safe_load_predicts_as_sb3_load(name: str, models: dict[str, Path]) -> None:
    obs = np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32)
    trusted = CLASSES[name].load(models[name], device="cpu")
    for env in (None, gym.make("Pendulum-v1")):
        loaded = safe_load(CLASSES[name], models[name], env=env, device="cpu")
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], trusted.predict(obs, deterministic=True)[0])
        assert loaded.observation_space == trusted.observation_space and loaded.action_space == trusted.action_space
    if name == "PPO":
        assert loaded.clip_range(1.0) == 0.15


@pytest.mark.parametrize("name", ["BC", "SAC"])
def test_a_crafted_zip_runs_code_with_sb3_load_not_with_safe_load(name: str, models: dict[str, Path], tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    crafted = craft(models[name], tmp_path / "crafted.zip", marker)
    with pytest.warns(UserWarning, match="extra"):
        loaded = safe_load(CLASSES[name], crafted, device="cpu")
    assert not marker.exists()
    assert loaded.observation_space.shape == (3,)
    # the same file with SB3's load, custom_objects naming the space: the extra key still runs
    CLASSES[name].load(crafted, custom_objects={"observation_space": gym.make("Pendulum-v1").observation_space})
    assert marker.read_text() == "ran"


def rewrite(model_zip: Path, out: Path, key: str, field: str, value: str) -> Path:
    """A copy of ``model_zip`` with one plain field of ``data[key]`` changed."""
    with zipfile.ZipFile(model_zip) as archive:
        parts = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(parts["data"])
    data[key][field] = value
    parts["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(out, "w") as archive:
        for name, content in parts.items():
            archive.writestr(name, content)
    return out


def test_a_pickled_policy_class_is_rebuilt_from_its_plain_fields(models: dict[str, Path], tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    loaded = safe_load(BC, craft(models["BC"], tmp_path / "a.zip", marker, keys=("policy_class",)))
    assert type(loaded.policy) is BC.policy_aliases["MlpPolicy"] and not marker.exists()


def test_unknown_classes_and_files_are_refused(models: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(UnsafeModelError, match="policy_class.*trust"):
        safe_load(BC, rewrite(models["BC"], tmp_path / "a.zip", "policy_class", "__module__", "elsewhere.policies"))
    with pytest.raises(UnsafeModelError, match="policy_kwargs.activation_fn"):
        safe_load(BC, rewrite(models["BC"], tmp_path / "b.zip", "policy_kwargs", "activation_fn", "<class 'os.system'>"))
    with pytest.raises(UnsafeModelError, match="observation_space"):
        safe_load(BC, rewrite(models["BC"], tmp_path / "c.zip", "observation_space", ":type:", "<class 'evil.Space'>"))
    (tmp_path / "d.zip").write_bytes(b"not a zip")
    with pytest.raises(ModelFileError, match=r"d\.zip' \(9 bytes\) is not a zip file"):
        safe_load(BC, tmp_path / "d.zip")


def test_collect_loads_an_expert_model_safely_unless_trusted(models: dict[str, Path], tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    crafted = craft(models["SAC"], tmp_path / "expert.zip", marker, keys=("observation_space",))
    model = load_model(crafted, "sac", "Pendulum-v1", trust=False)
    assert not marker.exists() and model.observation_space.shape == (3,)
    unknown = rewrite(models["SAC"], tmp_path / "expert2.zip", "policy_class", "__module__", "elsewhere")
    with pytest.raises(DataError, match="--trust-expert-model"):
        load_model(unknown, "sac", "Pendulum-v1", trust=False)


# ---------------------------------------------------------------- YAML of run folders


def fake_run(folder: Path, config_text: str) -> Path:
    """An rl-zoo run folder as ``sb3-demodice train`` writes it, with ``config_text`` as its config.yml."""
    params = folder / "Pendulum-v1"
    params.mkdir(parents=True)
    np.savez(
        folder / "evaluations.npz",
        timesteps=np.array([100, 200]),
        results=np.zeros((2, 2)),
        ep_lengths=np.zeros((2, 2)),
        normalized_scores=np.ones((2, 2)),
    )
    args = collections.OrderedDict(algo="bc", env="Pendulum-v1", seed=0, n_timesteps=200)
    (params / "args.yml").write_text(yaml.dump(args))
    (params / "config.yml").write_text(config_text)
    return folder


def test_run_result_reads_rl_zoo_yaml_and_refuses_python_tags(tmp_path: Path) -> None:
    from sb3_demodice.zoo.sweep import run_result

    good = yaml.dump(collections.OrderedDict(task="M1", n_timesteps=200, policy_kwargs="dict(net_arch=[8])"))
    result = run_result(fake_run(tmp_path / "good", good))
    assert (result["algo"], result["task"], result["seed"]) == ("bc", "M1", 0)
    marker = tmp_path / "marker"
    evil = f"task: !!python/object/apply:os.system ['touch {marker}']\nn_timesteps: 200\n"
    with pytest.raises(ValueError, match="config.yml holds a YAML tag"):
        run_result(fake_run(tmp_path / "evil", evil))
    assert not marker.exists()
    yaml.load(evil, Loader=yaml.UnsafeLoader)  # what rl_zoo3's own reader does with it
    assert marker.exists()
    os.remove(marker)
