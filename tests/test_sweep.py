"""Sweeps: the grid, resumability (finished runs skipped), the local pool and a local Ray instance."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")

from sb3_demodice.zoo.sweep import RunSpec, Sweep, grid, parse_seeds, run_sweep


def tiny_grid(ids: dict[str, str], seeds: list[int], algos: tuple[str, ...] = ("bc@beta=1",)) -> list[RunSpec]:
    params = (
        "policy_kwargs:dict(net_arch=[32])",
        "batch_size:64",
        f"task_kwargs:dict(expert_dataset='{ids['expert']}', random_dataset='{ids['random']}', n_imperfect_expert=4, "
        "n_non_expert=10)",
    )
    return grid(algos, ["Pendulum-v1"], ["M1"], seeds, n_timesteps=100, eval_freq=50, eval_episodes=1, params=params)


def test_parse_seeds() -> None:
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,2,5-6") == [0, 2, 5, 6]


def test_algorithm_entry_overrides() -> None:
    spec = RunSpec("bc@beta=0.25@batch_size=128", "Pendulum-v1", "M3", 0)
    assert spec.base_algo == "bc"
    assert spec.overrides == {"beta": 0.25, "batch_size": 128}
    assert spec.name == "bc@beta=0.25@batch_size=128__Pendulum-v1__M3__seed0"
    argv = spec.zoo_argv(Path("logs"))
    assert argv[argv.index("-params") + 1 :] == ["beta:0.25", "batch_size:128", "task:'M3'"]
    with pytest.raises(ValueError, match="name@key=value"):
        _ = RunSpec("bc@beta", "Pendulum-v1", "M3", 0).overrides


def test_finished_runs_are_skipped_unless_their_spec_changed(tmp_path: Path) -> None:
    runs = grid(["bc", "demodice"], ["Pendulum-v1"], ["M1", "M3"], [0, 1], n_timesteps=100)
    sweep = Sweep(runs, tmp_path)
    done, changed = runs[0], runs[1]
    sweep.write({"name": done.name, "spec": asdict(done)})
    sweep.write({"name": changed.name, "spec": {**asdict(changed), "n_timesteps": 5}})
    (tmp_path / f"{runs[2].name}.json.tmp").write_text("{")  # an interrupted write
    assert sweep.pending() == runs[1:]
    assert sweep.skipped == [done.name]


@pytest.mark.slow
def test_local_sweep_writes_results_and_resumes(tmp_path: Path, pendulum_datasets: dict[str, str]) -> None:
    sweep = Sweep(tiny_grid(pendulum_datasets, [0, 1]), tmp_path / "results", tmp_path / "logs")
    written = run_sweep(sweep, workers=2)
    assert sorted(p.name for p in written) == sorted(f"{spec.name}.json" for spec in sweep.runs)
    result = json.loads(written[0].read_text())
    assert result["label"] == "bc@beta=1" and result["overrides"] == {"beta": 1}
    assert result["config"]["beta"] == 1 and result["config"]["task"] == "M1"
    assert result["eval"]["timesteps"] == [50, 100]
    assert len(result["eval"]["normalized_scores"][0]) == 1
    assert result["final_normalized_score"] == pytest.approx(sum(result["eval"]["mean_normalized_score"]) / 2)
    assert {"torch", "rl_zoo3", "stable-baselines3"} <= set(result["versions"])
    # no machine paths: the run folder is stored relative to the log folder, no host name
    assert not Path(result["run_dir"]).is_absolute() and "host" not in result
    assert (sweep.log_folder / result["run_dir"] / "evaluations.npz").is_file()
    assert result["data"]["expert_data"]["episodes"] == 1 and result["data"]["imperfect_data"]["episodes"] == 14
    other = json.loads(written[1].read_text())["data"]
    assert other["imperfect_data"]["fingerprint"] != result["data"]["imperfect_data"]["fingerprint"]  # seeds pick episodes

    again = Sweep(sweep.runs, sweep.results_dir, sweep.log_folder)
    assert run_sweep(again) == []
    assert len(again.skipped) == 2


@pytest.mark.slow
def test_ray_backend_on_a_local_instance(tmp_path: Path, pendulum_datasets: dict[str, str]) -> None:
    pytest.importorskip("ray")
    sweep = Sweep(tiny_grid(pendulum_datasets, [0]), tmp_path / "results", tmp_path / "logs")
    (path,) = run_sweep(sweep, backend="ray", workers=1)
    assert json.loads(path.read_text())["eval"]["timesteps"] == [50, 100]


@pytest.mark.slow
def test_batched_sweep_trains_each_cell_as_one_batch(tmp_path: Path, pendulum_datasets: dict[str, str]) -> None:
    from sb3_demodice.zoo.sweep import batch_groups

    runs = tiny_grid(pendulum_datasets, [0, 1], algos=("bc@beta=1", "demodice", "bcnd"))
    groups = batch_groups(runs)
    assert [[s.name for s in g] for g in groups] == [
        [r.name for r in runs[:2]],
        [r.name for r in runs[2:4]],
        [runs[4].name],
        [runs[5].name],
    ]
    sweep = Sweep(runs[:4], tmp_path / "results", tmp_path / "logs")
    written = run_sweep(sweep, batched=True)
    assert sorted(p.name for p in written) == sorted(f"{spec.name}.json" for spec in sweep.runs)
    for path in written:
        result = json.loads(path.read_text())
        assert result["eval"]["timesteps"] == [50, 100] and len(result["batched_with"]) == 1
        assert (sweep.log_folder / result["run_dir"] / f"{result['env']}.zip").is_file()
