"""Sweeps: the grid, resumability (finished runs skipped), the local pool and a local Ray instance."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")

from sb3_demodice.zoo.sweep import (
    RAY_FORWARDED_ENV,
    Progress,
    RunSpec,
    Sweep,
    _run_ray,
    grid,
    missing_on_nodes,
    parse_seeds,
    ray_runtime_env,
    run_one,
    run_sweep,
)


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


def test_override_in_exponent_form_is_a_float() -> None:
    # YAML 1.1 reads 3e-05 (how Python writes 3.0e-5) as a string, which SB3 refuses as a learning rate
    spec = RunSpec("demodice@learning_rate=3e-05@n_timesteps=1e6@gamma=0.999@device=cpu", "Pendulum-v1", "M3", 0)
    assert spec.overrides == {"learning_rate": 3e-05, "n_timesteps": 1e6, "gamma": 0.999, "device": "cpu"}
    assert isinstance(spec.overrides["learning_rate"], float)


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
    assert {"torch", "rl_zoo3", "stable-baselines3"} <= set(result["versions"]) and result["cpu_capability"]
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


def test_run_device_progress_and_the_ray_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert RunSpec("bc", "Pendulum-v1", "M1", 0).device == "auto"
    assert RunSpec("bc@device=cuda", "Pendulum-v1", "M1", 0).device == "cuda"
    assert RunSpec("bc", "Pendulum-v1", "M1", 0, params=("device:'cuda:1'",)).device == "cuda:1"
    progress = Progress(3, finished_before=1)
    assert progress.step().startswith("1/3 done, 2 to do, ETA ")
    progress.step()
    assert progress.step() == "3/3 done, 0 to do"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", "datasets")
    monkeypatch.delenv("SB3_DEMODICE_CACHE")
    assert ray_runtime_env() == {"env_vars": {"MINARI_DATASETS_PATH": str(tmp_path / "datasets")}}


def test_nodes_without_the_drivers_datasets_are_named() -> None:
    driver = {"node": "driver", "path": "/data/minari", "datasets": ["a/b/expert-v0", "a/b/random-v0"]}
    same = {"node": "n1", "path": "/data/minari", "datasets": ["a/b/expert-v0", "a/b/random-v0", "c/d/x-v0"]}
    assert missing_on_nodes(driver, [same]) is None
    bare = {"node": "n2", "path": "/root/.minari/datasets", "datasets": []}
    error = missing_on_nodes(driver, [same, bare])
    assert "node n2: ['a/b/expert-v0', 'a/b/random-v0'] not under /root/.minari/datasets" in error
    assert "n1" not in error and "MINARI_DATASETS_PATH" in error


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def ray_head(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A Ray head started as its own process (`ray start --head --block`), on loopback only, stopped afterwards.

    It gets this environment without the data variables, as a cluster started elsewhere would: the sweep must pass
    them itself. Ray replaces 127.0.0.1 by the machine's address unless its cluster mode is off (head and driver).
    """
    ray = pytest.importorskip("ray")
    import ray._private.ray_constants as ray_constants

    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths have a length limit
    port = _free_port()
    ports = ("--object-manager-port", "--node-manager-port", "--ray-client-server-port", "--dashboard-agent-listen-port",
             "--dashboard-agent-grpc-port", "--runtime-env-agent-port", "--metrics-export-port")  # fmt: skip
    # the `ray` command of this interpreter's environment, found even when that environment is not activated
    ray_cli = shutil.which("ray", path=str(Path(sys.executable).parent)) or shutil.which("ray") or "ray"
    command = [
        ray_cli, "start", "--head", "--block", "--num-cpus", "1", "--node-ip-address", "127.0.0.1", "--port", str(port),
        "--include-dashboard", "false", "--disable-usage-stats", "--temp-dir", temp_dir,
        *(arg for name in ports for arg in (name, str(_free_port()))),
    ]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in RAY_FORWARDED_ENV}
    env["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    log = Path(temp_dir) / "head.log"
    head = subprocess.Popen(command, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT, start_new_session=True)
    while "Ray runtime started" not in log.read_text() and head.poll() is None:
        time.sleep(1)
    if head.poll() is not None:
        output = log.read_text()
        _stop(head, temp_dir)
        if "timed out during startup" in output:
            # Ray gives a node a fixed 30 s to start its agents; an overloaded machine can miss it (not our code)
            pytest.skip("The Ray head missed Ray's fixed 30 s node start-up limit on this (overloaded) machine.")
        pytest.fail(f"The Ray head did not start:\n{output[-3000:]}")
    saved = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield f"127.0.0.1:{port}"
    finally:
        if ray.is_initialized():
            ray.shutdown()
        ray_constants.ENABLE_RAY_CLUSTER = saved
        _stop(head, temp_dir)


def _stop(head: subprocess.Popen, temp_dir: str) -> None:
    """Stop the head's own process group (the head and the Ray processes it started), then remove its folder."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait(30)
    shutil.rmtree(temp_dir, ignore_errors=True)


def _dies_the_first_time(spec: RunSpec, log_folder: str, last_k: int) -> dict:
    """run_one, after killing its own worker once (a lost task); the marker counts the attempts."""
    marker = Path(log_folder) / "attempts"
    marker.parent.mkdir(parents=True, exist_ok=True)
    attempts = int(marker.read_text()) + 1 if marker.exists() else 1
    marker.write_text(str(attempts))
    if attempts == 1:
        os._exit(1)
    return run_one(spec, log_folder, last_k)


@pytest.mark.slow
def test_ray_sweep_against_a_separately_started_head(ray_head: str, tmp_path: Path, pendulum_datasets, capsys) -> None:
    from ray import cloudpickle  # Ray pickles tasks with its own copy of cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    sweep = Sweep(tiny_grid(pendulum_datasets, [0]), tmp_path / "results", tmp_path / "logs")
    (path,) = run_sweep(sweep, backend="ray", address=ray_head)
    assert json.loads(path.read_text())["eval"]["timesteps"] == [50, 100]
    assert "1/1 done, 0 to do" in capsys.readouterr().out
    # a task whose worker dies is run again
    sweep = Sweep(tiny_grid(pendulum_datasets, [1]), tmp_path / "results", tmp_path / "logs-retry")
    sweep.log_folder = sweep.log_folder.resolve()
    (path,) = _run_ray(sweep, sweep.pending(), 1, ray_head, 2, Progress(1), run=_dies_the_first_time)
    assert (sweep.log_folder / "attempts").read_text() == "2" and path.is_file()


@pytest.mark.slow
def test_ray_sweep_refuses_nodes_that_do_not_see_the_datasets(ray_head: str, tmp_path, pendulum_datasets, monkeypatch):
    # the driver has datasets under a path the workers are not told about: the check names the node and the fix
    monkeypatch.setattr("sb3_demodice.zoo.sweep.ray_runtime_env", lambda: {})
    sweep = Sweep(tiny_grid(pendulum_datasets, [0]), tmp_path / "results", tmp_path / "logs")
    with pytest.raises(RuntimeError, match=r"(?s)do not see the datasets.*test/pendulum/expert-v0.*MINARI_DATASETS_PATH"):
        run_sweep(sweep, backend="ray", address=ray_head)
    assert not any(sweep.results_dir.glob("*.json")) if sweep.results_dir.exists() else True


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
