"""Cells of the v2 claim grid as one batched run, evaluated every ``--eval`` updates (docs/reproduction-v2.md):
every ``--label`` (a sweep entry, ``algo@key=value@...``, all of one algorithm) times every seed is one member, on
the task built with task seed 0, with the env's zoo_configs entry at [64, 64] and the label's overrides; one
claim-format JSON per member in ``--out`` (what ``benchmarks/claim.py --table`` reads).

With ``--checkpoints DIR`` every member is saved there after each evaluation (its optimizers and random stream
included), and a later call with the same arguments and a larger ``--steps`` continues from the last one: the members
go on exactly as one uninterrupted run would, and their JSON keep the earlier evaluations.

    MINARI_DATASETS_PATH=... python -m research.claim_cells --env HalfCheetah-v5 --label demodice \
        --label demodice@discriminator_gradient_penalty=0.1 --label demodice@gamma=0.999 \
        --steps 30000 --out benchmarks/results/claim --checkpoints /tmp/claim_checkpoints
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from research.absorbing_probe import literal_kwargs
from sb3_demodice import BC, BCND, ISWBC, BatchedRuns, DemoDICE, ValueDICE
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.data.loader import load_transitions
from sb3_demodice.data.storage import dataset_id
from sb3_demodice.data.tasks import make_task, normalized_score
from sb3_demodice.data.transitions import SOURCE_EXPERT, SOURCE_UNKNOWN, Transitions
from sb3_demodice.files import write_text_whole
from sb3_demodice.provenance import run_environment
from sb3_demodice.zoo.sweep import LAST_K, RunSpec

#: The evaluation record of one member: steps, per-episode returns and scores, mean score per evaluation.
EVAL_KEYS = ("timesteps", "returns", "normalized_scores", "mean_normalized_score")

ALGOS: dict[str, type[OfflineAlgorithm]] = {
    "demodice": DemoDICE,
    "bc": BC,
    "iswbc": ISWBC,
    "valuedice": ValueDICE,
    "bcnd": BCND,
}


class OneByOne:
    """For an algorithm without a batched update (BCND, whose ensemble is already batched): the members trained one
    after the other, with :class:`BatchedRuns`' ``models``, ``errors`` and ``learn``."""

    def __init__(self, models: list[Any]) -> None:
        self.models = models
        self.errors: dict[int, Exception] = {}

    def learn(self, total_timesteps: int, **kwargs: Any) -> None:
        for model in self.models:
            model.learn(total_timesteps, **kwargs)


def advance(runs: BatchedRuns | OneByOne, steps: int) -> bool:
    """Continue every member by up to ``steps`` gradient steps; False when none moved (the algorithm's own end, e.g.
    BCND after its M iterations), so a caller looping to a budget stops instead of evaluating the same step again."""
    before = runs.models[0].num_timesteps
    runs.learn(steps, reset_num_timesteps=False, log_interval=0)
    return runs.models[0].num_timesteps > before


def config(algo: str, env: str) -> dict[str, Any]:
    """The env's entry of zoo_configs/<algo>.yml as constructor arguments, at [64, 64]."""
    conf = yaml.safe_load((Path("zoo_configs") / f"{algo}.yml").read_text())
    entry = dict(conf.get(env, conf["default"]))
    for key in ("n_timesteps", "policy", "task", "task_kwargs", "normalize"):
        entry.pop(key, None)
    entry["policy_kwargs"] = {"net_arch": [64, 64]}
    return entry


def member_config(algo: str, spec: RunSpec) -> dict[str, Any]:
    """A member's constructor arguments: :func:`config` of its env with its label's overrides."""
    c = {**config(algo, spec.env), **spec.overrides}
    if isinstance(c["policy_kwargs"], str):  # the zoo's string form, e.g. benchmarks/claim.py's WIDE
        c["policy_kwargs"] = literal_kwargs(c["policy_kwargs"])
    return c


def task_data(env: str, task: str) -> tuple[Transitions, Transitions]:
    """The cell's D^E (labelled expert) and D^I (unlabelled), built with task seed 0 as every member's."""
    expert, imperfect = make_task(task, env, seed=0)
    return load_transitions(expert, source=SOURCE_EXPERT), load_transitions(imperfect, source=SOURCE_UNKNOWN)


Evals = dict[int, dict[str, list[Any]]]


def data_record(expert: Transitions, imperfect: Transitions) -> dict[str, dict[str, Any]]:
    """The JSON's ``data``: each dataset's fingerprint (a hash of every array: computed once per call, not per
    member or evaluation) and episode count."""
    return {
        "expert_data": {"fingerprint": expert.fingerprint(), "episodes": expert.n_episodes},
        "imperfect_data": {"fingerprint": imperfect.fingerprint(), "episodes": imperfect.n_episodes},
    }


def start_members(
    cls: type[OfflineAlgorithm],
    env: str,
    specs: list[RunSpec],
    configs: list[dict[str, Any]],
    expert: Transitions,
    imperfect: Transitions,
    data: dict[str, dict[str, Any]],
    out: Path,
    checkpoints: Path | None,
) -> tuple[list[OfflineAlgorithm], Evals, float]:
    """The members, their evaluations so far and the seconds spent on them: new ones, or, where ``checkpoints`` holds
    every member's model and ``out`` its JSON, the saved ones (refused if a checkpoint's settings, data or step do
    not match its JSON and the arguments: a continued run must be the run it continues). ``data``: :func:`data_record`
    of ``expert`` and ``imperfect``."""
    saved = [(checkpoints / f"{s.name}.zip", out / f"{s.name}.json") for s in specs] if checkpoints is not None else []
    if not saved or not all(model.exists() and result.exists() for model, result in saved):
        if checkpoints is not None:
            checkpoints.mkdir(parents=True, exist_ok=True)
        models = [cls("MlpPolicy", env, expert, imperfect, seed=s.seed, **c) for s, c in zip(specs, configs, strict=True)]
        fresh: Evals = {i: {key: [] for key in EVAL_KEYS} for i in range(len(specs))}
        return models, fresh, 0.0
    models, evals, seconds = [], {}, 0.0
    for i, ((model_path, result_path), c) in enumerate(zip(saved, configs, strict=True)):
        result = json.loads(result_path.read_text())
        model = cls.load(model_path, env=env, expert_data=expert, imperfect_data=imperfect)
        steps = result["eval"]["timesteps"]
        problems = [
            *(["its settings"] if result["config"] != json.loads(json.dumps(c)) else []),
            *(["its data"] if result["data"] != data else []),
            *(["its step"] if not steps or steps[-1] != model.num_timesteps else []),
        ]
        if problems:
            raise SystemExit(
                f"{model_path} does not continue {result_path} ({', '.join(problems)} differ): remove both to start "
                "this member again, or pass another --checkpoints."
            )
        print(f"{specs[i].name}: continuing from step {model.num_timesteps}", flush=True)
        models.append(model)
        evals[i] = result["eval"]
        seconds = max(seconds, float(result["seconds"]))
    return models, evals, seconds


def environment_history(
    out: Path, specs: list[RunSpec], steps: list[int], current: dict[str, Any]
) -> list[list[dict[str, Any]]]:
    """Each member's JSON ``environments``: what its updates were made with (``current``: :func:`run_environment`),
    one entry per stretch, ``{"from_step", "versions", "cpu_capability"}``. ``steps``: each member's step now. A
    new member (step 0) starts one at step 0; a continued one keeps its JSON's (``None`` values for a run from before
    the record) and adds ``current`` where it differs from the last, saying so: from there on the run is not
    bit-for-bit what one uninterrupted run would be."""
    histories = []
    for spec, step in zip(specs, steps, strict=True):
        if step == 0:
            histories.append([{"from_step": 0, **current}])
            continue
        history = json.loads((out / f"{spec.name}.json").read_text()).get("environments")
        history = list(history or [{"from_step": 0, "versions": None, "cpu_capability": None}])
        if {k: v for k, v in history[-1].items() if k != "from_step"} != current:
            before = "unrecorded ones" if history[-1]["versions"] is None else "other ones"
            print(f"{spec.name}: continued from step {step} with package versions and CPU kernels after {before}", flush=True)
            history.append({"from_step": step, **current})
        histories.append(history)
    return histories


def write_members(
    out: Path,
    checkpoints: Path | None,
    specs: list[RunSpec],
    steps: int,
    configs: list[dict[str, Any]],
    runs: BatchedRuns | OneByOne,
    evals: Evals,
    seconds: float,
    data: dict[str, dict[str, Any]],
    environments: list[list[dict[str, Any]]],
) -> None:
    """Each member's claim-format JSON into ``out`` (``data``: :func:`data_record`; ``environments``:
    :func:`environment_history`) and, with ``checkpoints``, its model there."""
    out.mkdir(parents=True, exist_ok=True)
    for i, (spec, model) in enumerate(zip(specs, runs.models, strict=True)):
        result = {
            "name": spec.name,
            "algo": spec.base_algo,
            "label": spec.algo,
            "env": spec.env,
            "task": spec.task,
            "seed": spec.seed,
            "n_timesteps": steps,
            "config": configs[i],
            "eval": evals[i],
            "last_k": LAST_K,
            "final_normalized_score": float(np.mean(evals[i]["mean_normalized_score"][-LAST_K:])),
            "seconds": seconds,
            "batched_members": len(specs) if isinstance(runs, BatchedRuns) else 1,
            "data": data,
            "environments": environments[i],
            "errors": {str(k): str(v) for k, v in runs.errors.items() if k == i},
        }
        write_text_whole(out / f"{spec.name}.json", json.dumps(result, indent=1))
        if checkpoints is not None:
            model.save(checkpoints / f"{spec.name}.zip")


def evaluate_members(models: list[OfflineAlgorithm], specs: list[RunSpec], env: str, episodes: int, evals: Evals) -> None:
    """Add each member's evaluation to ``evals``: ``episodes`` deterministic episodes from env seed 1000 + its seed,
    scored against the env's expert data, as every claim run is."""
    ref = dataset_id(env, "expert")
    for i, model in enumerate(models):
        venv = make_vec_env(env, n_envs=1, seed=1000 + specs[i].seed)
        episode_returns, _ = evaluate_policy(
            model, venv, n_eval_episodes=episodes, deterministic=True, return_episode_rewards=True
        )
        returns = np.asarray(episode_returns, dtype=np.float64)  # (episodes,)
        scores = normalized_score(ref, returns)
        e = evals[i]
        e["timesteps"].append(model.num_timesteps)
        e["returns"].append(list(map(float, returns)))
        e["normalized_scores"].append(list(map(float, scores)))
        e["mean_normalized_score"].append(float(np.mean(scores)))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", required=True)
    p.add_argument("--task", default="M3")
    p.add_argument("--label", action="append", required=True, help="a sweep entry, algo@key=value@...; repeat for more")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--eval", type=int, default=10_000)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--checkpoints", type=Path, help="save every member here after each evaluation; continue from there")
    a = p.parse_args()
    th.set_num_threads(1)
    specs = [RunSpec(label, a.env, a.task, int(seed)) for label in a.label for seed in a.seeds.split(",")]
    algos = {spec.base_algo for spec in specs}
    if len(algos) != 1:
        raise SystemExit(f"All labels of one batch must be of one algorithm, got {sorted(algos)}.")
    algo = algos.pop()
    expert, imperfect = task_data(a.env, a.task)
    configs = [member_config(algo, spec) for spec in specs]
    data = data_record(expert, imperfect)
    models, evals, seconds = start_members(ALGOS[algo], a.env, specs, configs, expert, imperfect, data, a.out, a.checkpoints)
    environments = environment_history(a.out, specs, [m.num_timesteps for m in models], run_environment())
    runs = OneByOne(models) if algo == "bcnd" else BatchedRuns(models)
    start = time.perf_counter() - seconds
    while runs.models[0].num_timesteps < a.steps:
        if not advance(runs, a.eval):
            print(f"{a.env} {a.task} {algo}: training ends at step {runs.models[0].num_timesteps} (its own end)", flush=True)
            break
        evaluate_members(runs.models, specs, a.env, a.episodes, evals)
        line = " ".join(f"{evals[i]['mean_normalized_score'][-1]:.1f}" for i in evals)
        print(
            f"{a.env} {a.task} {algo} x{len(specs)} step {runs.models[0].num_timesteps}: {line} "
            f"({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
        seconds = time.perf_counter() - start
        write_members(a.out, a.checkpoints, specs, a.steps, configs, runs, evals, seconds, data, environments)


if __name__ == "__main__":
    main()
