"""The episode split with its first split after a warm-up, as one standalone member (no batch) of
``research/claim_cells.py``'s grid: DemoDICE's ``episode_split_warmup`` option, with the split entry's JSON name and
its ``config`` adding ``first_split_at``, the form of the warm-up's first runs (research/results/split_seed0). The
actor weighs every row (the paper's Eq. 20) for its first ``--warmup`` updates; the splits are at ``--warmup`` and
every ``episode_split_every`` updates after it. The grid's own runs of the option are batched: ``claim_cells`` with
``--label ...@episode_split_warmup=W``.

    MINARI_DATASETS_PATH=... python -m research.warm_split --env Pendulum-v1 \
        --label demodice@discriminator_gradient_penalty=0.1@episode_split_every=10000 --seed 0 --warmup 10000 \
        --steps 50000 --out research/results/warm_split

One claim-format JSON in ``--out``, written after each evaluation.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch as th

from research.claim_cells import (
    EVAL_KEYS,
    Evals,
    OneByOne,
    data_record,
    environment_history,
    evaluate_members,
    member_config,
    task_data,
    write_members,
)
from sb3_demodice import DemoDICE
from sb3_demodice.provenance import run_environment
from sb3_demodice.zoo.sweep import RunSpec


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", required=True)
    p.add_argument("--task", default="M3")
    p.add_argument("--label", required=True, help="a DemoDICE sweep entry with episode_split_every > 0")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup", type=int, default=10_000, help="updates before the first split")
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--eval", type=int, default=10_000)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    spec = RunSpec(a.label, a.env, a.task, a.seed)
    if spec.base_algo != "demodice":
        p.error(f"--label {a.label}: a DemoDICE entry is needed, got {spec.base_algo}")
    config = member_config("demodice", spec)
    every = int(config.get("episode_split_every", 0))
    if every <= 0 or a.warmup <= 0 or "episode_split_warmup" in config:
        p.error(f"needs episode_split_every > 0 in --label (got {every}), no episode_split_warmup there, and --warmup > 0")
    target = a.out / f"{spec.name}.json"  # the claim grid's member name: never write over the grid's own run
    if target.exists() and json.loads(target.read_text())["config"].get("first_split_at") != a.warmup:
        p.error(f"{target} holds another run (not one with its first split at {a.warmup}): give another --out")
    th.set_num_threads(1)
    expert, imperfect = task_data(a.env, a.task)
    data = data_record(expert, imperfect)
    model = DemoDICE("MlpPolicy", a.env, expert, imperfect, seed=a.seed, episode_split_warmup=a.warmup, **config)
    record = {**config, "first_split_at": a.warmup}
    evals: Evals = {0: {key: [] for key in EVAL_KEYS}}
    environments = environment_history(a.out, [spec], [0], run_environment())
    start = time.perf_counter()
    while model.num_timesteps < a.steps:
        model.learn(a.eval, reset_num_timesteps=False, log_interval=0)
        evaluate_members([model], [spec], a.env, a.episodes, evals)
        seconds = time.perf_counter() - start
        print(f"{a.env} {a.task} {spec.name} (first split at {a.warmup}) step {model.num_timesteps}: "
              f"{evals[0]['mean_normalized_score'][-1]:.1f} ({seconds:.0f} s)", flush=True)  # fmt: skip
        write_members(a.out, None, [spec], a.steps, [record], OneByOne([model]), evals, seconds, data, environments)


if __name__ == "__main__":
    main()
