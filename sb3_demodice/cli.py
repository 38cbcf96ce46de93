"""The ``sb3-demodice`` command: one argparse subcommand per job, each a thin front of a function in the package."""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable, Sequence

from sb3_demodice.data.transitions import DataError
from sb3_demodice.zoo.commands import SUBCOMMANDS as ZOO_SUBCOMMANDS


def add_collect(subparsers: argparse._SubParsersAction) -> None:
    """``sb3-demodice collect ENV_ID``: the paper's expert/random/medium/replay datasets as local Minari datasets."""
    parser = subparsers.add_parser(
        "collect",
        help="train an expert and write expert/random/medium/replay Minari datasets locally",
        description="Write the paper's expert, random, medium and replay datasets of ENV_ID as local Minari datasets "
        "<namespace>/<env>/<kind>-v0 (under MINARI_DATASETS_PATH), training the expert unless one is given. Existing "
        "datasets and a trained expert in --work-dir are reused; an interrupted run resumes.",
    )
    parser.add_argument("env_id", help="gymnasium env id with a Box action space, e.g. Pendulum-v1, Reacher-v5")
    parser.add_argument("--expert", choices=["sac", "ppo", "scripted"], help="expert kind (default: per-env)")
    parser.add_argument("--expert-model", help="an SB3 .zip to use as the expert instead of training one")
    parser.add_argument(
        "--trust-expert-model",
        action="store_true",
        help="load --expert-model with SB3's load, which runs the code pickled in it (default: load it without unpickling)",
    )
    parser.add_argument(
        "--total-timesteps",
        "-n",
        type=int,
        help="the expert's training budget (default: per-env); a finished expert in --work-dir trains on up to it",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-expert", type=int, help="expert episodes (default 410 = 10 + 400)")
    parser.add_argument("--n-random", type=int, help="random episodes (default 1600)")
    parser.add_argument("--n-medium", type=int, help="medium episodes (default 1600)")
    parser.add_argument("--medium-score", type=float, default=1 / 3, help="medium's target normalized return / 100")
    parser.add_argument("--medium-epsilon", type=float, default=0.7, help="scripted medium: random action probability")
    parser.add_argument("--namespace", default="sb3demodice", help="dataset ids are <namespace>/<env>/<kind>-v0")
    parser.add_argument(
        "--work-dir", help="where the expert trains and checkpoints (default logs/experts/<env>_<algo>_seed<s>)"
    )
    parser.add_argument("--force", action="store_true", help="regenerate datasets that already exist")
    parser.add_argument(
        "--accept-weak-expert",
        "--allow-weak-expert",
        action="store_true",
        help="write datasets even if the expert misses its reference return (or is no better than random)",
    )
    parser.add_argument(
        "--expert-actions",
        choices=["sampled", "deterministic"],
        default="sampled",
        help="how the trained expert and medium policies act while recorded: sampled from the policy (default, as "
        "Minari's and D4RL's data) or deterministic (its mean action)",
    )
    parser.add_argument("--export", help="also export the datasets as compressed .npz into this folder (embedded data)")
    parser.add_argument("--no-progress-bar", action="store_true")
    parser.set_defaults(func=run_collect)


def run_collect(args: argparse.Namespace) -> None:
    from sb3_demodice.data.collect import collect

    report = collect(
        args.env_id,
        expert=args.expert,
        expert_model=args.expert_model,
        total_timesteps=args.total_timesteps,
        seed=args.seed,
        n_expert=args.n_expert,
        n_random=args.n_random,
        n_medium=args.n_medium,
        medium_score=args.medium_score,
        medium_epsilon=args.medium_epsilon,
        namespace=args.namespace,
        work_dir=args.work_dir,
        force=args.force,
        accept_weak_expert=args.accept_weak_expert,
        expert_actions=args.expert_actions,
        progress_bar=not args.no_progress_bar,
        command=args.command_line,
        trust_expert_model=args.trust_expert_model,
    )
    print(f"\n{args.env_id}: ref_min_score (random) {report.ref_min_score}, ref_max_score (expert) {report.ref_max_score}")
    if report.train_seconds:
        print(f"expert training: {report.train_seconds:.0f} s")
    for kind, info in report.datasets.items():
        status = "reused" if info.reused else f"written in {info.seconds:.1f} s"
        counts = f"{info.episodes} episodes, {info.steps} steps"
        print(f"  {kind:7s} {info.dataset_id}: {counts}, mean return {info.mean_return:.1f} ({status})")
    if args.export:
        from sb3_demodice.data.embedded import export_datasets

        for path in export_datasets([info.dataset_id for info in report.datasets.values()], args.export):
            print(f"exported {path}")


#: Subcommands in ``--help`` order; ``train``, ``enjoy``, ... register here the same way.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [add_collect, *ZOO_SUBCOMMANDS]


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-demodice", description="Offline imitation with DemoDICE on Stable-Baselines3.")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sb3-demodice`` console script; a :class:`DataError` exits with status 2 and its message."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = make_parser()
    args, extra = parser.parse_known_args(argv)
    # train, enjoy and tune pass the flags they do not know to rl_zoo3
    if extra and not getattr(args, "forward_args", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.extra_args = extra
    args.command_line = shlex.join(["sb3-demodice", *argv])
    try:
        args.func(args)
    except DataError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # collect leaves only complete datasets and checkpoints behind
        print(f"interrupted: run `{args.command_line}` again to resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
