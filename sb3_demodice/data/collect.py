"""``collect``: the paper's expert / random / medium / replay datasets of any continuous-action env, written as real
Minari datasets on this machine (``sb3-demodice collect``). Storage (ids, the atomic writer) is in
:mod:`sb3_demodice.data.storage`, rollouts in :mod:`sb3_demodice.data.rollouts`."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from sb3_demodice.data.experts import ALGORITHMS, TrainedExpert, episodes_from_recording, load_model, train_expert
from sb3_demodice.data.rollouts import (
    BatchPolicyFn,
    episode_returns,
    epsilon_random,
    model_policy,
    rollout_batched,
    scripted_policy,
)
from sb3_demodice.data.storage import (
    check_env,
    check_namespace,
    check_writable,
    dataset_exists,
    dataset_id,
    datasets_root,
    stored_returns,
    write_dataset,
)
from sb3_demodice.data.transitions import DataError

if TYPE_CHECKING:
    from minari.data_collector import EpisodeBuffer

# --- the paper's datasets for any env: expert, random, medium, replay -------------------------------------------------

#: The datasets ``collect`` writes per env, in writing order.
KINDS = ("random", "expert", "medium", "replay")

#: Each kind's rollouts use their own block of episode seeds, so datasets never share initial states by accident.
_SEED_OFFSETS = {"random": 100_000, "expert": 200_000, "medium": 300_000, "snapshot_eval": 400_000}


@dataclass(frozen=True)
class EnvDefaults:
    """Per-env defaults of ``collect``, chosen so each env of the local suite regenerates on a 2-core CPU: under 15
    minutes for each small env, about 2.2 hours of one core for HalfCheetah-v5 (its SAC expert).

    :param expert: the default expert: ``"sac"``, ``"ppo"`` or ``"scripted"``
    :param training: per algorithm, (training budget in env steps, keyword arguments of the SB3 algorithm);
        an algorithm not listed gets :data:`DEFAULT_TRAINING`
    :param n_expert: expert episodes: 10 (the largest D^E of the coverage ablation) + 400 (the expert part of D^I)
    :param n_random: random episodes (M3 needs 1600)
    :param n_medium: medium episodes (I3 needs 1600)
    """

    expert: str = "sac"
    training: dict[str, tuple[int, dict[str, Any]]] = field(default_factory=dict)
    n_expert: int = 410
    n_random: int = 1600
    n_medium: int = 1600


#: Budget and hyperparameters of an algorithm without per-env defaults: SB3's defaults, 100k steps.
DEFAULT_TRAINING: tuple[int, dict[str, Any]] = (100_000, {})

_SMALL_SAC = {"policy_kwargs": {"net_arch": [64, 64]}, "learning_starts": 1000}

#: The local suite. Any other continuous-action env falls back to ``EnvDefaults()`` (SAC, 100k steps).
ENV_DEFAULTS: dict[str, EnvDefaults] = {
    "Pendulum-v1": EnvDefaults("scripted", {"sac": (10_000, _SMALL_SAC)}),
    # SAC ([64, 64], 10k steps) stalled at a return of ~100 here; PPO reaches 1000 by ~30k steps
    "InvertedPendulum-v5": EnvDefaults("ppo", {"ppo": (40_000, {})}),
    "Reacher-v5": EnvDefaults("sac", {"sac": (20_000, _SMALL_SAC)}),
    # SB3's SAC ([256, 256]), seed 0, returns 802.5 after 80k steps and 1462.5 after 200k here (~2.2 h of one core at
    # ~25 steps/s; the env's reward_threshold is 4800, D4RL's expert 12135): a modest demonstrator. On the 80k one,
    # BC on a single expert episode already scored 72, so the env did not test the paper's claim; pass -n for more
    "HalfCheetah-v5": EnvDefaults("sac", {"sac": (200_000, {})}),
    # SAC ([64, 64]) returns 9359.8 after 40k steps here (reward_threshold 9100); datasets included, ~10 min
    "InvertedDoublePendulum-v5": EnvDefaults("sac", {"sac": (40_000, _SMALL_SAC)}),
    # gymnasium's heuristic pilot (box2d extra); its episodes end on landing or crashing, ~200 steps (random ~110)
    "LunarLanderContinuous-v3": EnvDefaults("scripted"),
}


def check_expert(env_id: str, expert_returns: np.ndarray, random_returns: np.ndarray, allow_weak: bool) -> None:
    """Print the expert's return against random; refuse an expert less than 2 random-stds better than random."""
    expert, random, spread = float(expert_returns.mean()), float(random_returns.mean()), float(random_returns.std())
    print(f"{env_id}: expert return {expert:.1f} +- {expert_returns.std():.1f}, random {random:.1f} +- {spread:.1f}")
    threshold = gym.spec(env_id).reward_threshold
    if threshold is not None and expert < threshold:
        print(f"WARNING: the expert's return {expert:.1f} is below {env_id}'s reward_threshold {threshold}.")
    if expert - random <= 2.0 * max(spread, 1e-6):
        message = (
            f"The expert on {env_id} ({expert:.1f}) is not clearly better than random ({random:.1f} +- {spread:.1f}): "
            "train longer (--total-timesteps), use another --expert/--expert-model, or pass --allow-weak-expert."
        )
        if not allow_weak:
            raise DataError(message)
        print(f"WARNING: {message}")


#: Expert-with-random-actions candidates for ``medium`` beside the training snapshots (fast learners have no
#: snapshot near 1/3, e.g. Reacher-v5 scores ~90 after 1k gradient steps).
MEDIUM_EPSILONS = (0.5, 0.75, 0.9)


def closest_to_score(
    candidates: dict[str, Callable[[], BatchPolicyFn]],
    env_id: str,
    refs: tuple[float, float],
    medium_score: float,
    seed: int,
    n_eval: int = 10,
) -> tuple[BatchPolicyFn, str]:
    """The candidate policy whose normalized return (``n_eval`` episodes) is closest to ``medium_score`` (D4RL: ~1/3).

    :param candidates: name -> a function making the policy (snapshots are loaded only when evaluated)
    """
    best: tuple[float, BatchPolicyFn, str] | None = None
    for name, make in candidates.items():
        policy = make()
        score = (float(np.mean(episode_returns(rollout_batched(env_id, policy, n_eval, seed)))) - refs[0]) / (
            refs[1] - refs[0]
        )
        print(f"  medium candidate {name}: normalized return {100 * score:.1f}")
        if best is None or abs(score - medium_score) < abs(best[0] - medium_score):
            best = (score, policy, name)
    assert best is not None
    return best[1], f"{best[2]} (normalized return {100 * best[0]:.1f} on {n_eval} episodes)"


@dataclass
class DatasetReport:
    """One dataset ``collect`` wrote or reused."""

    dataset_id: str
    episodes: int
    steps: int
    mean_return: float
    reused: bool
    seconds: float = 0.0


@dataclass
class CollectReport:
    """What ``collect`` did: the reference returns, each dataset, the expert's training time."""

    env_id: str
    ref_min_score: float | None = None
    ref_max_score: float | None = None
    datasets: dict[str, DatasetReport] = field(default_factory=dict)
    train_seconds: float = 0.0


def _existing_report(dataset_id_: str) -> DatasetReport:
    import minari

    dataset = minari.load_dataset(dataset_id_)
    returns = stored_returns(dataset_id_)
    return DatasetReport(dataset_id_, dataset.total_episodes, dataset.total_steps, float(returns.mean()), reused=True)


def _versions() -> dict[str, str]:
    import importlib.metadata

    names = ("sb3-demodice", "stable-baselines3", "gymnasium", "minari", "mujoco", "torch", "numpy")
    versions = {}
    for name in names:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            versions[name] = importlib.metadata.version(name)
    return versions


def collect(
    env_id: str,
    expert: str | None = None,
    expert_model: str | Path | None = None,
    total_timesteps: int | None = None,
    seed: int = 0,
    n_expert: int | None = None,
    n_random: int | None = None,
    n_medium: int | None = None,
    medium_score: float = 1 / 3,
    medium_epsilon: float = 0.7,
    namespace: str = "sb3demodice",
    work_dir: str | Path | None = None,
    force: bool = False,
    allow_weak_expert: bool = False,
    progress_bar: bool = True,
    command: str | None = None,
    trust_expert_model: bool = False,
) -> CollectReport:
    """Write the paper's four datasets of ``env_id`` as local Minari datasets ``<namespace>/<env>/<kind>-v0``.

    ``expert``: deterministic rollouts of the expert. ``random``: uniform random actions. ``medium``: of the training
    snapshots and the expert with random actions (probabilities :data:`MEDIUM_EPSILONS`), the one closest to
    ``medium_score`` of the way from random to expert (scripted experts: the expert with probability
    ``medium_epsilon`` of a random action). ``replay``: every transition the expert's training
    collected (trained experts only). Every dataset carries ``ref_min_score`` (random mean return) and
    ``ref_max_score`` (expert mean return). Existing datasets are reused unless ``force``; the expert is trained
    in ``work_dir`` with resumable checkpoints and reused from ``work_dir/expert.zip``.

    :param env_id: a gymnasium id with a Box action space
    :param expert: ``"sac"``, ``"ppo"`` or ``"scripted"`` (default: :data:`ENV_DEFAULTS`, else SAC)
    :param expert_model: an SB3 ``.zip`` to use instead of training (no replay dataset then)
    :param total_timesteps: the expert's training budget (default: :data:`ENV_DEFAULTS`)
    :param seed: training seed; rollout seeds are ``seed`` + a per-kind offset
    :param n_expert: expert episodes; ``n_random``, ``n_medium`` likewise (defaults: :class:`EnvDefaults`)
    :param allow_weak_expert: write the datasets even when the expert is not clearly better than random
    :param command: the command line recorded in the metadata
    :param trust_expert_model: load ``expert_model`` with SB3's ``load``, which runs the code pickled in it; by
        default it is loaded without unpickling (:func:`~sb3_demodice.safe_load.safe_load`)
    """
    import minari

    check_env(env_id)
    check_namespace(namespace)
    check_writable(datasets_root(), "the Minari datasets folder (MINARI_DATASETS_PATH)")
    defaults = ENV_DEFAULTS.get(env_id, EnvDefaults())
    algo = expert or defaults.expert
    if algo not in ("scripted", *ALGORITHMS):
        raise DataError(f"Unknown expert '{algo}': use one of 'scripted', {', '.join(map(repr, ALGORITHMS))}.")
    counts = {
        "random": n_random or defaults.n_random,
        "expert": n_expert or defaults.n_expert,
        "medium": n_medium or defaults.n_medium,
    }
    default_steps, hyperparams = defaults.training.get(algo, DEFAULT_TRAINING)
    steps = total_timesteps or default_steps
    ids = {kind: dataset_id(env_id, kind, namespace) for kind in KINDS}
    report = CollectReport(env_id)
    todo = _plan(ids, report, force, has_training_run=algo != "scripted" and expert_model is None)
    if not todo:
        metadata = minari.load_dataset(ids["expert"]).storage.metadata
        report.ref_min_score, report.ref_max_score = metadata["ref_min_score"], metadata["ref_max_score"]
        return report

    run_dir = Path(work_dir or Path("logs") / "experts" / f"{env_id}_{algo}_seed{seed}").resolve()
    if algo != "scripted" and expert_model is None:
        check_writable(run_dir, "the expert's work dir (--work-dir)")
    policy, trained = _expert(env_id, algo, expert_model, steps, run_dir, seed, hyperparams, progress_bar, trust_expert_model)
    if trained is not None:  # on-policy algorithms round the budget up to whole rollouts
        report.train_seconds, steps = trained.seconds, trained.model.num_timesteps
    episodes: dict[str, list[EpisodeBuffer]] = {}
    seconds: dict[str, float] = {}
    returns: dict[str, np.ndarray] = {}
    for kind, kind_policy in (("random", None), ("expert", policy)):
        if kind in todo:
            start = time.perf_counter()
            episodes[kind] = rollout_batched(env_id, kind_policy, counts[kind], seed + _SEED_OFFSETS[kind])
            seconds[kind] = time.perf_counter() - start
            returns[kind] = episode_returns(episodes[kind])
        else:
            returns[kind] = stored_returns(ids[kind])
    check_expert(env_id, returns["expert"], returns["random"], allow_weak_expert)
    refs = (float(returns["random"].mean()), float(returns["expert"].mean()))
    report.ref_min_score, report.ref_max_score = refs

    how = {
        "random": "uniform random actions",
        "expert": f"deterministic actions of the {algo} expert",
        "replay": f"every transition of the {algo} expert's training run ({steps} steps), in collection order",
    }
    if "medium" in todo:
        start = time.perf_counter()
        medium_policy, how["medium"] = _medium_policy(env_id, algo, policy, trained, refs, medium_score, medium_epsilon, seed)
        episodes["medium"] = rollout_batched(env_id, medium_policy, counts["medium"], seed + _SEED_OFFSETS["medium"])
        seconds["medium"] = time.perf_counter() - start
    if "replay" in todo:
        if trained is None or trained.recording is None:
            todo.remove("replay")
            print("No replay dataset: the training recording is missing from the expert's work dir.")
        else:
            episodes["replay"], seconds["replay"] = episodes_from_recording(trained.recording), 0.0

    provenance = {"expert": algo, "seed": seed, "command": command or f"collect({env_id!r}, expert={algo!r}, seed={seed})"}
    if algo != "scripted":
        provenance["expert_model"] = str(expert_model) if expert_model else f"{algo} trained for {steps} steps in {run_dir}"
    for kind in todo:
        kind_provenance = {**provenance, "kind": kind, "how": how[kind]}
        if kind != "replay":
            first = seed + _SEED_OFFSETS[kind]
            kind_provenance["episode_seeds"] = f"{first}..{first + counts[kind] - 1}"
        report.datasets[kind] = _write(ids[kind], episodes[kind], env_id, refs, kind_provenance, seconds[kind])
    return report


def _plan(ids: dict[str, str], report: CollectReport, force: bool, has_training_run: bool) -> list[str]:
    """The kinds to write; existing datasets are reported as reused."""
    todo = [kind for kind in KINDS if force or not dataset_exists(ids[kind])]
    if "replay" in todo and not has_training_run:
        print("No replay dataset: a scripted or given expert has no training run to record.")
        todo.remove("replay")
    for kind in KINDS:
        if kind not in todo and dataset_exists(ids[kind]):
            report.datasets[kind] = _existing_report(ids[kind])
            print(f"Reusing {ids[kind]} (pass --force to regenerate)")
    return todo


def _expert(
    env_id: str,
    algo: str,
    expert_model: str | Path | None,
    steps: int,
    run_dir: Path,
    seed: int,
    hyperparams: dict[str, Any],
    progress_bar: bool,
    trust_expert_model: bool = False,
) -> tuple[BatchPolicyFn, TrainedExpert | None]:
    """The expert as a batched policy, and its training run (``None`` for a scripted expert)."""
    if algo == "scripted":
        return scripted_policy(env_id), None
    if expert_model is not None:
        trained = TrainedExpert(load_model(expert_model, algo, env_id, trust=trust_expert_model), None, [], 0.0)
    else:
        trained = train_expert(env_id, algo, steps, run_dir, seed, hyperparams, max(steps // 10, 1000), progress_bar)
    return model_policy(trained.model), trained


def _medium_policy(
    env_id: str,
    algo: str,
    policy: BatchPolicyFn,
    trained: TrainedExpert | None,
    refs: tuple[float, float],
    medium_score: float,
    medium_epsilon: float,
    seed: int,
) -> tuple[BatchPolicyFn, str]:
    """The medium policy and how it was made: the scripted expert with random actions, or the training snapshot
    or random-action mixture of the trained expert closest to ``medium_score``."""
    space = gym.make(env_id).action_space
    assert isinstance(space, gym.spaces.Box)  # check_env refused any other action space
    if algo == "scripted":
        medium = epsilon_random(policy, space, medium_epsilon, seed)
        return medium, f"the scripted expert with a uniform random action with probability {medium_epsilon}"

    def snapshot(path: Path) -> Callable[[], BatchPolicyFn]:
        return lambda: model_policy(load_model(path, algo, env_id))

    def mixture(eps: float) -> Callable[[], BatchPolicyFn]:
        return lambda: epsilon_random(policy, space, eps, seed)

    candidates = {
        f"training snapshot {path.name}": snapshot(path) for path in (trained.snapshots if trained is not None else [])
    }
    for eps in MEDIUM_EPSILONS:
        candidates[f"the expert with a uniform random action with probability {eps}"] = mixture(eps)
    return closest_to_score(candidates, env_id, refs, medium_score, seed + _SEED_OFFSETS["snapshot_eval"])


def _write(
    dataset_id_: str,
    episodes: list[EpisodeBuffer],
    env_id: str,
    refs: tuple[float, float],
    provenance: dict[str, Any],
    seconds: float,
) -> DatasetReport:
    """Write one dataset with its reference scores and provenance, and report it."""
    import warnings

    start = time.perf_counter()
    versions = _versions()
    with warnings.catch_warnings():  # Minari asks for author, email, permalink and eval env: provenance covers it
        warnings.filterwarnings("ignore", message=r".*is set to None.*", category=UserWarning)
        written = write_dataset(
            dataset_id_,
            episodes,
            env_id,
            *refs,
            force=True,
            metadata={"sb3demodice": {**provenance, "versions": versions}},
            algorithm_name=f"sb3-demodice collect ({provenance['expert']} expert)",
            description=f"{env_id} {provenance['kind']} data: {provenance['how']}. Made by `{provenance['command']}`.",
            requirements=[f"{name}=={v}" for name, v in versions.items() if name in ("gymnasium", "mujoco")],
        )
    seconds += time.perf_counter() - start
    mean_return = float(episode_returns(episodes).mean())
    print(f"Wrote {dataset_id_}: {written.total_episodes} episodes, {written.total_steps} steps in {seconds:.1f} s")
    return DatasetReport(dataset_id_, written.total_episodes, written.total_steps, mean_return, False, seconds)
