"""Train five DemoDICE seeds (and two values of alpha) as one batched run, then use each member as a normal model.

python examples/batched_seeds.py --steps 2000
"""

from __future__ import annotations

import argparse

import gymnasium as gym
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_demodice import DemoDICE, train_members
from sb3_demodice.data.tasks import make_task


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--save", help="save member 0 here (a .zip path)")
    args = parser.parse_args()
    expert, imperfect = make_task("M3", "Pendulum-v1", seed=0, embedded=True)  # the data shipped with the package
    runs = train_members(
        DemoDICE, "MlpPolicy", "Pendulum-v1", expert, imperfect, seeds=[0, 1, 2, 3, 4],
        alpha=[0.05, 0.05, 0.05, 0.0, 0.0], policy_kwargs={"net_arch": [64, 64]},
    ).learn(args.steps)  # fmt: skip
    for i, model in enumerate(runs.models):  # ordinary DemoDICE models
        mean, std = evaluate_policy(model, gym.make("Pendulum-v1"), n_eval_episodes=5)
        print(f"member {i}: seed {model.seed}, alpha {model.alpha}: return {mean:.1f} +- {std:.1f}")
    if args.save:
        runs[0].save(args.save)
    if runs.errors:
        print("stopped members:", runs.errors)


if __name__ == "__main__":
    main()
