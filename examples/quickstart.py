"""The main job on the embedded default: DemoDICE vs BC(beta) on Pendulum-v1, task M3, no download needed.

D^E is 1 scripted-expert episode; D^I is 100 expert episodes drowned in 400 random ones (the paper's M3 at 1/4
scale). Each model is trained offline, saved, reloaded without env or data, and scored with SB3's evaluate_policy.

    python examples/quickstart.py [--steps 20000] [--bc-steps 5000] [--seed 0]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_demodice import BC, DemoDICE
from sb3_demodice.data.tasks import make_task, normalized_score


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20_000, help="gradient steps of DemoDICE")
    parser.add_argument("--bc-steps", type=int, default=5_000, help="gradient steps of each BC (it converges in a few k)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    args = parser.parse_args()
    th.set_num_threads(1)  # small nets: one thread is as fast and leaves a core to the env

    expert_data, imperfect_data = make_task("M3", env_id="Pendulum-v1", seed=args.seed, embedded=True)
    print(f"D^E: {expert_data.n_episodes} episode(s), D^I: {imperfect_data.n_episodes} episodes ({len(imperfect_data)} steps)")
    small = {"policy_kwargs": {"net_arch": [64, 64]}, "seed": args.seed}
    models = {
        "DemoDICE": DemoDICE("MlpPolicy", "Pendulum-v1", expert_data, imperfect_data, learning_rate=3e-4, **small),
        "BC(beta=1)": BC("MlpPolicy", "Pendulum-v1", expert_data, imperfect_data, beta=1.0, **small),
        "BC(beta=0)": BC("MlpPolicy", "Pendulum-v1", expert_data, imperfect_data, beta=0.0, **small),
    }
    env = make_vec_env("Pendulum-v1", n_envs=1)
    scores = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, model in models.items():
            steps = args.steps if isinstance(model, DemoDICE) else args.bc_steps
            print(f"\n{name}: {steps} gradient steps")
            model.learn(steps, progress_bar=True)
            path = Path(tmp) / f"{name}.zip"
            model.save(path)
            loaded = type(model).load(path)  # no env, no datasets: a saved model only needs its policy
            env.seed(args.seed)  # every model is scored from the same start states, and a rerun prints the same scores
            mean, std = evaluate_policy(loaded, env, n_eval_episodes=args.eval_episodes, deterministic=True)
            scores[name] = (mean, std, normalized_score("Pendulum-v1", mean, embedded=True))
    print("\nalgorithm     return (mean +- std)   normalized score")
    for name, (mean, std, score) in scores.items():
        print(f"{name:12s}  {mean:8.1f} +- {std:6.1f}   {score:6.1f}")


if __name__ == "__main__":
    main()
