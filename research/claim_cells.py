"""One cell of the v2 claim grid as one batched run, evaluated every ``--eval`` updates (the first cells of
docs/reproduction-v2.md): K seeds of one algorithm on the task built with task seed 0, the env's zoo_configs entry
at [64, 64], ``--set key=value`` overrides for every member; one claim-format JSON per member in ``--out``
(what ``benchmarks/claim.py --table`` reads).

    MINARI_DATASETS_PATH=... python -m research.claim_cells --env HalfCheetah-v5 --algo demodice \
        --label demodice@discriminator_gradient_penalty=0.0 --set discriminator_gradient_penalty=0.0 \
        --steps 30000 --out benchmarks/results/claim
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

from sb3_demodice import BC, ISWBC, DemoDICE, train_members
from sb3_demodice.data.storage import dataset_id
from sb3_demodice.data.tasks import make_task, normalized_score

ALGOS = {"demodice": DemoDICE, "bc": BC, "iswbc": ISWBC}


def config(algo: str, env: str) -> dict[str, Any]:
    """The env's entry of zoo_configs/<algo>.yml as constructor arguments, at [64, 64]."""
    conf = yaml.safe_load((Path("zoo_configs") / f"{algo}.yml").read_text())
    entry = dict(conf.get(env, conf["default"]))
    for key in ("n_timesteps", "policy", "task", "task_kwargs", "normalize"):
        entry.pop(key, None)
    entry["policy_kwargs"] = {"net_arch": [64, 64]}
    return entry


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", required=True)
    p.add_argument("--task", default="M3")
    p.add_argument("--algo", required=True, choices=sorted(ALGOS))
    p.add_argument("--label", required=True, help="the sweep-style entry the results are filed under")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--eval", type=int, default=10_000)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--set", action="append", default=[], help="key=value (yaml), shared by all members")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    th.set_num_threads(1)
    seeds = [int(s) for s in a.seeds.split(",")]
    kwargs = config(a.algo, a.env)
    kwargs.update({k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in a.set)})
    expert, imperfect = make_task(a.task, a.env, seed=0)
    runs = train_members(ALGOS[a.algo], "MlpPolicy", a.env, expert, imperfect, seeds=seeds, **kwargs)
    evals = {
        i: {"timesteps": [], "returns": [], "normalized_scores": [], "mean_normalized_score": []} for i in range(len(seeds))
    }
    start = time.perf_counter()
    ref = dataset_id(a.env, "expert")
    while runs.models[0].num_timesteps < a.steps:
        runs.learn(a.eval, reset_num_timesteps=False, log_interval=0)
        for i, model in enumerate(runs.models):
            venv = make_vec_env(a.env, n_envs=1, seed=1000 + i)
            returns, _ = evaluate_policy(
                model, venv, n_eval_episodes=a.episodes, deterministic=True, return_episode_rewards=True
            )
            scores = normalized_score(ref, np.asarray(returns))
            e = evals[i]
            e["timesteps"].append(model.num_timesteps)
            e["returns"].append(list(map(float, returns)))
            e["normalized_scores"].append(list(map(float, scores)))
            e["mean_normalized_score"].append(float(np.mean(scores)))
        line = " ".join(f"{evals[i]['mean_normalized_score'][-1]:.1f}" for i in evals)
        print(
            f"{a.env} {a.task} {a.label} step {runs.models[0].num_timesteps}: {line} ({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
        a.out.mkdir(parents=True, exist_ok=True)
        for i, seed in enumerate(seeds):
            result = {
                "name": f"{a.label}__{a.env}__{a.task}__seed{seed}",
                "algo": a.algo,
                "label": a.label,
                "env": a.env,
                "task": a.task,
                "seed": seed,
                "n_timesteps": a.steps,
                "config": kwargs,
                "eval": evals[i],
                "last_k": 3,
                "final_normalized_score": float(np.mean(evals[i]["mean_normalized_score"][-3:])),
                "seconds": time.perf_counter() - start,
                "batched_members": len(seeds),
                "data": {
                    "expert_data": {"fingerprint": expert.fingerprint(), "episodes": expert.n_episodes},
                    "imperfect_data": {"fingerprint": imperfect.fingerprint(), "episodes": imperfect.n_episodes},
                },
                "errors": {str(k): str(v) for k, v in runs.errors.items()},
            }
            tmp = a.out / f"{result['name']}.json.tmp"
            tmp.write_text(json.dumps(result, indent=1))
            tmp.replace(a.out / f"{result['name']}.json")


if __name__ == "__main__":
    main()
