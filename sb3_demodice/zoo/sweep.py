"""Sweeps: the grid algorithms x envs x tasks x seeds, each run through the zoo, one JSON result per run.

A run is finished when its JSON exists with the same spec, so an interrupted sweep resumes where it stopped.
Runs execute in a local process pool or as Ray tasks; either way the worker returns the result and the driver
writes the JSON (each rl-zoo log folder stays where its run ran). On Ray, the driver's ``MINARI_DATASETS_PATH``
and ``SB3_DEMODICE_CACHE`` reach every worker through the job's ``runtime_env``; the datasets themselves are read
on each node, so before any run starts every node is checked to hold the driver's datasets (a shared filesystem,
or a copy per node), with an error naming the node and what it lacks otherwise. A run asking for a CUDA device
requests one GPU; a run whose worker dies is retried (``max_retries``). The driver prints each finished run with
the count done, to do and an ETA.

An algorithm entry may carry constructor overrides after ``@``: ``bc@beta=0.25`` is BC(beta=0.25), its label in
plots and tables; ``bc@beta=0@batch_size=128`` sets two. This is how the paper's five BC(beta) settings share one
``bc.yml`` (whose entries are keyed by env id, as rl-zoo's schema wants).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import time
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_demodice.common.extras import require
from sb3_demodice.data.storage import datasets_root
from sb3_demodice.files import write_text_whole
from sb3_demodice.provenance import run_environment
from sb3_demodice.zoo.safe_yaml import load_zoo_yaml

#: Environment variables a Ray worker takes from the driver (a separately started cluster does not inherit them).
RAY_FORWARDED_ENV = ("MINARI_DATASETS_PATH", "SB3_DEMODICE_CACHE")

#: Final score: mean over this many last evaluations (one 10-episode evaluation is noisy).
LAST_K = 3


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep.

    :param algo: registered algorithm, optionally with ``@key=value`` overrides (``bc@beta=0.25``)
    :param env: gymnasium id
    :param task: the paper's task (M1-M3, I1-I3, RB)
    :param seed: training seed (it also picks the task's episodes)
    :param n_timesteps: gradient steps (None: the config's)
    :param eval_freq: evaluate every this many steps
    :param eval_episodes: episodes per evaluation
    :param params: ``key:value`` overrides for every algorithm, as rl-zoo's ``-params``
    :param conf_dir: folder of ``<algo>.yml`` (None: :func:`sb3_demodice.zoo.experiment.default_config`)
    """

    algo: str
    env: str
    task: str
    seed: int
    n_timesteps: int | None = None
    eval_freq: int = 10_000
    eval_episodes: int = 10
    params: tuple[str, ...] = ()
    conf_dir: str | None = None

    @property
    def base_algo(self) -> str:
        """The registered algorithm name, without overrides."""
        return self.algo.split("@")[0]

    @property
    def overrides(self) -> dict[str, Any]:
        """The ``@key=value`` overrides, values parsed as YAML (``0.25`` -> float; ``3e-05``, a string to YAML 1.1,
        -> float, as Python writes small floats)."""
        pairs = [item.split("=", 1) for item in self.algo.split("@")[1:]]
        if any(len(pair) != 2 for pair in pairs):
            raise ValueError(f"Bad algorithm entry '{self.algo}': write name@key=value, e.g. bc@beta=0.25.")
        return {key: override_value(value) for key, value in pairs}

    @property
    def name(self) -> str:
        """File-name-safe run id: ``bc@beta=0.25__Pendulum-v1__M3__seed0``."""
        return f"{self.algo}__{self.env}__{self.task}__seed{self.seed}".replace("/", "_")

    @property
    def device(self) -> str:
        """The ``device`` the run asks for through its overrides or ``params`` (``"auto"`` if none)."""
        params = dict(item.split(":", 1) for item in self.params if ":" in item)
        value = self.overrides.get("device", params.get("device", "auto"))
        return str(yaml.safe_load(value) if isinstance(value, str) else value)

    def zoo_argv(self, log_folder: Path) -> list[str]:
        """The rl_zoo3 ``train`` arguments of this run."""
        from sb3_demodice.zoo import experiment as zoo

        conf = None if self.conf_dir is None else str(Path(self.conf_dir) / f"{self.base_algo}.yml")
        params = [*self.params, *(f"{key}:{value!r}" for key, value in self.overrides.items())]
        extra = [
            "--env", self.env, "--seed", str(self.seed), "--eval-freq", str(self.eval_freq),
            "--eval-episodes", str(self.eval_episodes), "-f", str(log_folder), "--num-threads", "1",
            *(["-n", str(self.n_timesteps)] if self.n_timesteps else []),
        ]  # fmt: skip
        return zoo.zoo_train_argv(self.base_algo, task=self.task, conf=conf, params=params, extra=extra)


@dataclass
class Sweep:
    """A grid of runs and where their logs and results go.

    :param runs: the grid (see :func:`grid`)
    :param results_dir: one ``<run name>.json`` per finished run
    :param log_folder: rl-zoo log folders, ``<log_folder>/<task>/<algo entry>/<algo>/<env>_<id>/`` (one id per seed)
    :param last_k: evaluations averaged into the final score
    """

    runs: list[RunSpec]
    results_dir: Path
    log_folder: Path = Path("logs/sweep")
    last_k: int = LAST_K
    skipped: list[str] = field(default_factory=list)

    def result_path(self, spec: RunSpec) -> Path:
        return self.results_dir / f"{spec.name}.json"

    def is_finished(self, spec: RunSpec) -> bool:
        """Whether this run's JSON exists and was written for the same spec."""
        path = self.result_path(spec)
        if not path.is_file():
            return False
        with contextlib.suppress(ValueError, KeyError):
            # compared after a JSON round trip, which turns the spec's tuples into lists
            return json.loads(path.read_text())["spec"] == json.loads(json.dumps(asdict(spec)))
        return False

    def pending(self) -> list[RunSpec]:
        """Runs still to do; the finished ones are recorded in ``skipped``."""
        todo = []
        for spec in self.runs:
            if self.is_finished(spec):
                self.skipped.append(spec.name)
            else:
                todo.append(spec)
        return todo

    def write(self, result: dict[str, Any]) -> Path:
        """Store one result atomically (a half-written file never counts as finished), without machine paths: the
        run folder relative to the log folder, no host name."""
        self.results_dir.mkdir(parents=True, exist_ok=True)
        path = self.results_dir / f"{result['name']}.json"
        stored = {key: value for key, value in result.items() if key != "host"}
        run_dir = Path(result.get("run_dir", ""))
        if run_dir.is_absolute() and run_dir.is_relative_to(self.log_folder):
            stored["run_dir"] = str(run_dir.relative_to(self.log_folder))
        write_text_whole(path, json.dumps(stored, indent=1, default=str))
        return path


#: A number in exponent form without a dot (``3e-05``, ``1e6``): YAML 1.1 reads it as a string.
_EXPONENT_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def override_value(text: str) -> Any:
    """One ``@key=value`` value: YAML, except that a number in exponent form is a float however it is written."""
    return float(text) if _EXPONENT_NUMBER.fullmatch(text.strip()) else yaml.safe_load(text)


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,2,5-6"`` -> [0, 2, 5, 6]."""
    seeds: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        seeds.extend(range(int(low), int(high or low) + 1))
    return seeds


def grid(
    algos: Iterable[str], envs: Iterable[str], tasks: Iterable[str], seeds: Iterable[int], **kwargs: Any
) -> list[RunSpec]:
    """Every combination, as :class:`RunSpec` (``kwargs``: the shared fields, e.g. ``n_timesteps``)."""
    return [RunSpec(a, e, t, s, **kwargs) for a in algos for e in envs for t in tasks for s in seeds]


def run_result(run_dir: str | Path, last_k: int = LAST_K) -> dict[str, Any]:
    """The result of one rl-zoo run folder (``evaluations.npz`` with ``normalized_scores``, ``<env>/config.yml``).

    ``eval``: per evaluation, the gradient step, the episode returns and normalized scores and their means;
    ``final_normalized_score``: the mean of the last ``last_k`` evaluation means; ``data``: the fingerprint,
    transitions and episodes of its expert and imperfect data (``data.yml``; None for runs from before it existed).
    """
    run_dir = Path(run_dir)
    with np.load(run_dir / "evaluations.npz") as data:
        if "normalized_scores" not in data.files:
            raise ValueError(f"{run_dir}/evaluations.npz has no normalized_scores: it was not written by sb3-demodice.")
        timesteps, returns, scores = data["timesteps"], data["results"], data["normalized_scores"]
    params_dir = next(p for p in run_dir.iterdir() if (p / "config.yml").is_file())
    config = dict(load_zoo_yaml(params_dir / "config.yml"))
    args = dict(load_zoo_yaml(params_dir / "args.yml"))
    data_file = params_dir / "data.yml"
    return {
        "algo": args["algo"],
        "env": args["env"],
        "task": config.get("task"),
        "seed": args["seed"],
        "n_timesteps": args["n_timesteps"] if args["n_timesteps"] > 0 else config["n_timesteps"],
        "config": config,
        "run_dir": str(run_dir),
        "data": yaml.safe_load(data_file.read_text()) if data_file.is_file() else None,
        "eval": {
            "timesteps": timesteps.tolist(),
            "returns": returns.tolist(),
            "normalized_scores": scores.tolist(),
            "mean_return": returns.mean(axis=1).tolist(),
            "mean_normalized_score": scores.mean(axis=1).tolist(),
        },
        "last_k": last_k,
        "final_return": float(returns.mean(axis=1)[-last_k:].mean()),
        "final_normalized_score": float(scores.mean(axis=1)[-last_k:].mean()),
    }


def run_one(spec: RunSpec, log_folder: str | Path, last_k: int = LAST_K) -> dict[str, Any]:
    """Train one run through the zoo (its output goes to ``<log folder>/<run name>.log``) and return its result."""
    import torch as th

    from sb3_demodice.zoo import experiment as zoo

    th.set_num_threads(1)
    folder = Path(log_folder) / spec.task / spec.algo
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(Path(log_folder) / f"{spec.name}.log", "w") as out, contextlib.redirect_stdout(out):
        (run_dir,) = zoo.train(spec.zoo_argv(folder))
    result = run_result(run_dir, last_k)
    result.update(
        name=spec.name, label=spec.algo, overrides=spec.overrides, spec=asdict(spec), **run_environment(),
        seconds=time.perf_counter() - start,
    )  # fmt: skip
    return result


def batch_groups(specs: Sequence[RunSpec]) -> list[list[RunSpec]]:
    """The runs that can share a batch: one group per spec without its seed (same algorithm entry, env, task, budget,
    evaluation and overrides, so the same shapes), in grid order; algorithms without a batched update run alone."""
    from sb3_demodice.algorithms import ALGORITHMS
    from sb3_demodice.batched.updates import UPDATES

    groups: dict[tuple[Any, ...], list[RunSpec]] = {}
    for spec in specs:
        cls = ALGORITHMS.get(spec.base_algo)
        batchable = cls is not None and any(issubclass(cls, base) for base in UPDATES)
        key = (*astuple_without_seed(spec),) if batchable else (spec.name,)
        groups.setdefault(key, []).append(spec)
    return list(groups.values())


def astuple_without_seed(spec: RunSpec) -> tuple[Any, ...]:
    return tuple(value for key, value in asdict(spec).items() if key != "seed")


def run_group(specs: Sequence[RunSpec], log_folder: str | Path, last_k: int = LAST_K) -> list[dict[str, Any]]:
    """Train runs of one :func:`batch_groups` group as one batched run; one result per run (``error`` set for a run
    stopped by non-finite values, the others unaffected). A group of one is :func:`run_one`."""
    if len(specs) == 1:
        return [run_one(specs[0], log_folder, last_k)]
    import torch as th

    from sb3_demodice.zoo import experiment as zoo

    th.set_num_threads(1)
    start = time.perf_counter()
    argvs = []
    for spec in specs:
        folder = Path(log_folder) / spec.task / spec.algo
        folder.mkdir(parents=True, exist_ok=True)
        argvs.append(spec.zoo_argv(folder))
    with open(Path(log_folder) / f"{specs[0].name}.batch.log", "w") as out, contextlib.redirect_stdout(out):
        outcomes = zoo.train_batched(argvs)
    seconds = time.perf_counter() - start
    results, environment = [], run_environment()  # one process, one environment for every member
    for spec, outcome in zip(specs, outcomes, strict=True):
        if isinstance(outcome, Exception):
            results.append({"name": spec.name, "error": str(outcome)})
            continue
        result = run_result(outcome, last_k)
        result.update(
            name=spec.name, label=spec.algo, overrides=spec.overrides, spec=asdict(spec), **environment,
            seconds=seconds / len(specs), batched_with=[s.name for s in specs if s is not spec],
        )  # fmt: skip
        results.append(result)
    return results


def run_sweep(
    sweep: Sweep,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    max_retries: int = 2,
    batched: bool = False,
) -> list[Path]:
    """Run the pending runs of ``sweep``; returns the JSON files written.

    :param backend: ``"local"`` (a process pool of ``workers``) or ``"ray"`` (one task per run, one CPU each, and
        one GPU for a run whose ``device`` is CUDA)
    :param workers: local pool size; for Ray without ``address``, the CPUs of the local instance it starts
    :param address: a Ray cluster address (``"auto"``, ``"127.0.0.1:6379"``); None starts a local instance
    :param max_retries: Ray: how often a run whose worker or node died is started again
    :param batched: train the runs that can share a batch (:func:`batch_groups`: the seeds of one cell) as one
        batched run per group, one worker (Ray task) per group; a run stopped by non-finite values is reported as
        failed and writes no JSON, the others of its group go on
    """
    if batched:
        return _run_batched(sweep, backend, workers, address, max_retries)
    require("zoo", "rl_zoo3")
    sweep.log_folder = sweep.log_folder.resolve()  # workers may run elsewhere than the driver's folder
    todo = sweep.pending()
    for name in sweep.skipped:
        print(f"skip (finished): {name}")
    if not todo:
        return []
    if backend not in ("local", "ray"):
        raise ValueError(f"Unknown backend '{backend}': use 'local' or 'ray'.")
    progress = Progress(len(todo), len(sweep.skipped))
    print(f"sweep: {len(todo)} runs to do, {len(sweep.skipped)} finished before ({backend})", flush=True)
    if backend == "ray":
        return _run_ray(sweep, todo, workers, address, max_retries, progress)
    written = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(run_one, spec, sweep.log_folder, sweep.last_k): spec for spec in todo}
        for future in as_completed(futures):
            written.append(_report(sweep, future.result(), progress))
    return written


def _run_batched(sweep: Sweep, backend: str, workers: int, address: str | None, max_retries: int) -> list[Path]:
    require("zoo", "rl_zoo3")
    sweep.log_folder = sweep.log_folder.resolve()
    todo = sweep.pending()
    for name in sweep.skipped:
        print(f"skip (finished): {name}")
    groups = batch_groups(todo)
    written: list[Path] = []

    def report(results: list[dict[str, Any]]) -> None:
        for result in results:
            if "error" in result:
                print(f"failed: {result['name']}: {result['error']}")
            else:
                written.append(_report(sweep, result))

    if not groups:
        return written
    if backend == "ray":
        with _ray_cluster(address, workers) as ray:
            remote = ray.remote(run_group)
            pending = [
                remote.options(
                    num_cpus=1, num_gpus=1 if group[0].device.startswith("cuda") else 0, max_retries=max_retries
                ).remote(group, str(sweep.log_folder), sweep.last_k)
                for group in groups
            ]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                report(ray.get(done[0]))
        return written
    if backend != "local":
        raise ValueError(f"Unknown backend '{backend}': use 'local' or 'ray'.")
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(run_group, group, sweep.log_folder, sweep.last_k) for group in groups]
        for future in as_completed(futures):
            report(future.result())
    return written


@dataclass
class Progress:
    """Runs done and to do, and an ETA from the mean wall time per finished run so far (parallel runs included)."""

    total: int
    finished_before: int = 0
    done: int = 0
    start: float = field(default_factory=time.perf_counter)

    def step(self) -> str:
        """Count one finished run; ``"3/12 done, 9 to do, ETA 4.5 min"``."""
        self.done += 1
        left = self.total - self.done
        eta = (time.perf_counter() - self.start) / self.done * left
        return f"{self.done}/{self.total} done, {left} to do" + (f", ETA {_duration(eta)}" if left else "")


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def ray_runtime_env() -> dict[str, Any]:
    """The job's ``runtime_env``: the driver's data variables (:data:`RAY_FORWARDED_ENV`), as absolute paths."""
    return {"env_vars": {name: str(Path(os.environ[name]).resolve()) for name in RAY_FORWARDED_ENV if os.environ.get(name)}}


def local_datasets() -> dict[str, Any]:
    """Where this process reads Minari datasets and which ids it finds there (what every Ray node must see)."""
    import minari

    return {"node": os.uname().nodename, "path": str(datasets_root()), "datasets": sorted(minari.list_local_datasets())}


def missing_on_nodes(driver: dict[str, Any], nodes: Sequence[dict[str, Any]]) -> str | None:
    """The error for nodes lacking some of the driver's datasets, or None when every node has them all."""
    lines = [
        f"  node {node['node']}: {sorted(set(driver['datasets']) - set(node['datasets']))} not under {node['path']}"
        for node in nodes
        if set(driver["datasets"]) - set(node["datasets"])
    ]
    if not lines:
        return None
    return (
        f"The Ray workers do not see the datasets this driver has under {driver['path']}:\n" + "\n".join(lines) + "\n"
        "Runs read their datasets on the node they run on: put the datasets on a filesystem every node shares and set "
        "MINARI_DATASETS_PATH to it before starting the sweep (it is forwarded to the workers), or copy them to that "
        "path on each node (`sb3-demodice collect` there)."
    )


def _check_ray_datasets(ray: Any) -> None:
    """Ask one task on each alive node which datasets it sees; raise naming the nodes that lack the driver's."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    probe = ray.remote(num_cpus=0)(local_datasets)
    nodes = [node["NodeID"] for node in ray.nodes() if node["Alive"] and node["Resources"].get("CPU", 0) > 0]
    reports = ray.get(
        [probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n, soft=False)).remote() for n in nodes]
    )
    error = missing_on_nodes(local_datasets(), reports)
    if error:
        raise RuntimeError(error)


def _run_ray(
    sweep: Sweep, todo: Sequence[RunSpec], workers: int, address: str | None, max_retries: int, progress: Progress,
    run: Any = None,
) -> list[Path]:  # fmt: skip
    """One Ray task per run; ``run`` replaces :func:`run_one` (tests make it fail on purpose)."""
    with _ray_cluster(address, workers) as ray:
        remote = ray.remote(run or run_one)
        tasks = {
            remote.options(
                num_cpus=1, num_gpus=1 if spec.device.startswith("cuda") else 0, max_retries=max_retries, name=spec.name
            ).remote(spec, str(sweep.log_folder), sweep.last_k): spec
            for spec in todo
        }
        written, failed = [], []
        pending = list(tasks)
        while pending:
            (done,), pending = ray.wait(pending, num_returns=1)
            try:
                written.append(_report(sweep, ray.get(done), progress))
            except ray.exceptions.RayError as error:  # this run failed for good: report it, keep the others going
                failed.append(tasks[done].name)
                print(f"failed: {tasks[done].name} ({progress.step()}): {error}", flush=True)
    if failed:
        raise RuntimeError(f"{len(failed)} of {len(todo)} runs failed (the others are written): {failed}")
    return written


@contextlib.contextmanager
def _ray_cluster(address: str | None, workers: int) -> Iterator[Any]:
    """Ray, connected (a local instance of ``workers`` CPUs without ``address``) with the driver's data paths in the
    workers' environment and every node checked for the datasets; shut down after if this call started it."""
    ray = require("ray", "ray")
    started = not ray.is_initialized()
    if started:
        ray.init(
            address=address, num_cpus=None if address else workers, include_dashboard=False, log_to_driver=False,
            runtime_env=ray_runtime_env(),
        )  # fmt: skip
    try:
        _check_ray_datasets(ray)
        yield ray
    finally:
        if started:
            ray.shutdown()


def _report(sweep: Sweep, result: dict[str, Any], progress: Progress | None = None) -> Path:
    path = sweep.write(result)
    counts = "" if progress is None else f"; {progress.step()}"
    print(
        f"done: {result['name']}: normalized score {result['final_normalized_score']:.1f} ({result['seconds']:.0f} s){counts}",
        flush=True,
    )
    return path
