"""How much non-expert data does BC on the union tolerate? BC(beta=0) on a task's D^U with k non-expert episodes.

For each k in ``--non-expert`` and each seed, BC(beta=0) trains on D^E plus a D^I of the task's 400 expert episodes
and k episodes of its non-expert kind (``make_task(..., n_non_expert=k)``; k = 0 is the union with the non-expert rows
removed, an oracle filter), with the env's zoo_configs BC entry (the grid's budget and net). It reports the
normalized score of ``--episodes`` episodes and the non-expert share of D^I's rows, and writes
``research/results/union_probe.json``. On a task where a tiny share of non-expert rows already breaks BC on the
union, a weighting method must push their weight far below their share of the rows to recover the expert.
``--beta`` and ``--n-expert`` (|D^E| in episodes) change BC's beta and D^E, e.g. ``--beta 1 --n-expert 10``: BC on 10
expert episodes alone (D^I is then unused), the yardstick for a weighting method given the same D^E.

    python -m research.union_probe --env InvertedPendulum-v5 --task M1 --non-expert 0,100
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch as th

from research.absorbing_probe import grid_kwargs, mean_return
from sb3_demodice import BC
from sb3_demodice.data.tasks import make_task, normalized_score
from sb3_demodice.data.transitions import SOURCE_NON_EXPERT
from sb3_demodice.zoo import experiment as zoo

RESULTS = Path(__file__).parent / "results" / "union_probe.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--task", default="M1", help="the task whose non-expert kind and D^E are used")
    parser.add_argument("--non-expert", default="0,100", help="non-expert episode counts k in D^I")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--beta", type=float, default=0.0, help="BC's beta (1: D^E only)")
    parser.add_argument("--n-expert", type=int, default=1, help="|D^E| in episodes")
    args = parser.parse_args()
    th.set_num_threads(1)
    entry = {**grid_kwargs(args.env, "bc"), "beta": args.beta}
    suffix = (f"-beta{args.beta:g}" if args.beta else "") + (f"-n_expert{args.n_expert}" if args.n_expert != 1 else "")
    steps = int(zoo.config_entry("bc", args.env)["n_timesteps"])
    reference = zoo.score_reference(args.env, {"task": args.task})
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for count in (int(item) for item in args.non_expert.split(",")):
        rows = []
        for seed in (int(item) for item in args.seeds.split(",")):
            expert, imperfect = make_task(args.task, args.env, seed=seed, n_expert=args.n_expert, n_non_expert=count)
            model = BC("MlpPolicy", args.env, expert, imperfect, seed=seed, **entry).learn(steps)
            returns = mean_return(model, args.env, args.episodes)
            score = float(np.mean(normalized_score(returns=returns, **reference)))
            share = float(np.mean(imperfect.source == SOURCE_NON_EXPERT))
            rows.append({"seed": seed, "score": score, "non_expert_row_share": share, "imperfect_rows": len(imperfect)})
            print(f"{args.env} {args.task}, {count} non-expert episodes ({share:.2%} of D^I's rows), seed {seed}: "
                  f"BC(beta={args.beta:g}) score {score:6.1f}", flush=True)  # fmt: skip
        results[f"{args.env}-{args.task}-non_expert{count}-steps{steps}{suffix}"] = rows
        RESULTS.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
