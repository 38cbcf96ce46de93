"""research/claim_cells.py: members continued from their checkpoints are the uninterrupted run, and a checkpoint
that does not match its results is refused."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest
import torch as th

from research import claim_cells
from sb3_demodice import BatchedRuns
from sb3_demodice.data.loader import load_transitions
from sb3_demodice.data.rollouts import rollout_episodes
from sb3_demodice.data.scripted import pendulum_swing_up
from sb3_demodice.data.transitions import SOURCE_EXPERT, SOURCE_UNKNOWN, Transitions
from sb3_demodice.zoo.sweep import RunSpec

HERE = {"versions": {"torch": "2.13.0+cpu"}, "cpu_capability": "AVX2"}
SMALL = {"policy_kwargs": {"net_arch": [16, 16]}, "batch_size": 16, "alpha": 0.05}


def data(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Transitions, Transitions]:
    from sb3_demodice.data.storage import write_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    monkeypatch.setenv("SB3_DEMODICE_CACHE", str(tmp_path / "cache"))
    env = gym.make("Pendulum-v1")
    write_dataset("t/pendulum/expert-v0", rollout_episodes(env, pendulum_swing_up, 2, seed=0), "Pendulum-v1", -1250.0, -140.0)
    write_dataset("t/pendulum/random-v0", rollout_episodes(env, None, 4, seed=100), "Pendulum-v1", -1250.0, -140.0)
    return (
        load_transitions("t/pendulum/expert-v0", source=SOURCE_EXPERT),
        load_transitions("t/pendulum/random-v0", source=SOURCE_UNKNOWN),
    )


def flat(model) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in model.policy.parameters()])


def test_continued_members_are_the_uninterrupted_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    expert, imperfect = data(tmp_path, monkeypatch)
    specs = [RunSpec("demodice", "Pendulum-v1", "M3", seed) for seed in (0, 1)]
    configs = [SMALL, SMALL]
    record = claim_cells.data_record(expert, imperfect)
    args = (claim_cells.DemoDICE, "Pendulum-v1", specs, configs, expert, imperfect, record, tmp_path / "out")

    models, _, _ = claim_cells.start_members(*args, None)
    whole = BatchedRuns(models)
    whole.learn(40)

    checkpoints = tmp_path / "checkpoints"
    models, evals, seconds = claim_cells.start_members(*args, checkpoints)
    assert seconds == 0.0 and evals[0]["timesteps"] == []
    made = claim_cells.environment_history(tmp_path / "out", specs, [m.num_timesteps for m in models], HERE)
    first = BatchedRuns(models)
    first.learn(20)
    for i, model in enumerate(first.models):
        evals[i]["timesteps"].append(model.num_timesteps)
        evals[i]["mean_normalized_score"].append(float(i))
    claim_cells.write_members(tmp_path / "out", checkpoints, specs, 40, configs, first, evals, 12.5, record, made)

    models, evals, seconds = claim_cells.start_members(*args, checkpoints)
    assert seconds == 12.5 and [e["mean_normalized_score"] for e in evals.values()] == [[0.0], [1.0]]
    assert [m.num_timesteps for m in models] == [20, 20]
    assert (
        claim_cells.environment_history(tmp_path / "out", specs, [m.num_timesteps for m in models], HERE)
        == made
        == [[{"from_step": 0, **HERE}]] * 2
    )
    BatchedRuns(models).learn(20, reset_num_timesteps=False)
    for continued, uninterrupted in zip(models, whole.models, strict=True):
        assert continued.num_timesteps == 40
        assert th.allclose(flat(continued), flat(uninterrupted), atol=1e-6)
    assert not th.allclose(flat(models[0]), flat(models[1]))  # two seeds, two runs

    other = [{**SMALL, "alpha": 0.5}, SMALL]
    with pytest.raises(SystemExit, match="its settings"):
        claim_cells.start_members(
            claim_cells.DemoDICE, "Pendulum-v1", specs, other, expert, imperfect, record, tmp_path / "out", checkpoints
        )


def test_a_member_records_what_each_stretch_of_it_was_made_with(tmp_path: Path) -> None:
    specs = [RunSpec("demodice", "Pendulum-v1", "M3", seed) for seed in (0, 1, 2)]
    out = tmp_path / "out"
    out.mkdir()
    (out / f"{specs[1].name}.json").write_text(json.dumps({"environments": [{"from_step": 0, **HERE}]}))
    (out / f"{specs[2].name}.json").write_text(json.dumps({"eval": {}}))  # from before the record
    assert claim_cells.environment_history(out, specs, [0, 30, 30], HERE) == [
        [{"from_step": 0, **HERE}],
        [{"from_step": 0, **HERE}],
        [{"from_step": 0, "versions": None, "cpu_capability": None}, {"from_step": 30, **HERE}],
    ]
    elsewhere = {**HERE, "cpu_capability": "AVX512"}
    assert claim_cells.environment_history(out, specs[1:2], [30], elsewhere) == [
        [{"from_step": 0, **HERE}, {"from_step": 30, **elsewhere}]
    ]


def test_advance_stops_at_the_algorithms_own_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    expert, imperfect = data(tmp_path, monkeypatch)
    # BCND stops after M iterations of K * L steps: here 1 * 2 * 5 = 10
    model = claim_cells.BCND(
        "MlpPolicy", "Pendulum-v1", expert, imperfect, n_policies=2, n_iterations=1, policy_steps=5, batch_size=16, seed=0
    )
    runs = claim_cells.OneByOne([model])
    with pytest.warns(UserWarning, match="BCND stops"):
        assert claim_cells.advance(runs, 8) and claim_cells.advance(runs, 8)
    assert model.num_timesteps == 10
    with pytest.warns(UserWarning, match="BCND stops"):
        assert not claim_cells.advance(runs, 8)
    assert model.num_timesteps == 10
