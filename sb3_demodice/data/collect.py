"""``collect``: the paper's expert / random / medium / replay datasets of any continuous-action env, written as real
Minari datasets on this machine (``sb3-demodice collect``). Storage (ids, the atomic writer) is in
:mod:`sb3_demodice.data.storage`, rollouts in :mod:`sb3_demodice.data.rollouts`."""

from __future__ import annotations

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
from sb3_demodice.provenance import package_versions

if TYPE_CHECKING:
    from minari.data_collector import EpisodeBuffer

# --- the paper's datasets for any env: expert, random, medium, replay -------------------------------------------------

#: The datasets ``collect`` writes per env, in writing order.
KINDS = ("random", "expert", "medium", "replay")

#: Each kind's rollouts use their own block of episode seeds, so datasets never share initial states by accident.
_SEED_OFFSETS = {"random": 100_000, "expert": 200_000, "medium": 300_000, "snapshot_eval": 400_000, "gate": 600_000}

#: How ``collect`` draws the trained expert's actions: ``"sampled"`` from its stochastic policy (SB3's
#: ``predict(deterministic=False)``, as Minari's generation scripts and D4RL do), or ``"deterministic"`` (its mean).
EXPERT_ACTIONS = ("sampled", "deterministic")


@dataclass(frozen=True)
class EnvDefaults:
    """Per-env defaults of ``collect``, chosen so each env of the local suite regenerates on a 2-core CPU: minutes
    for each small env, about 45 minutes of one core for HalfCheetah-v5 (its SAC expert ~37, the datasets ~6).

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
    # Minari's own recipe (its generation scripts: SB3's SAC defaults, [256, 256], learning_starts=10000; Minari
    # trains its expert 10M steps, its medium 200k). Deterministic returns (100 episodes, seed 0): -4.40 at 60k, -4.03
    # at 120k, -3.85 at 210k, -3.76 at 300k, -3.70 at 360k, the first to pass the gate (~2 h on a shared core); SAC
    # [64, 64] reached -4.30 at 200k, -4.17 at 400k
    "Reacher-v5": EnvDefaults("sac", {"sac": (360_000, {"learning_starts": 10_000})}),
    # rl_zoo3's tuned SAC for HalfCheetah (hyperparams/sac.yml, HalfCheetah-v4: SB3's defaults with 10k random warm-up
    # steps, learning_starts=10000); the zoo trains 1M steps, 160k reach the gate (REFERENCE_RETURNS) in ~75 min of
    # one core at ~35 steps/s
    "HalfCheetah-v5": EnvDefaults("sac", {"sac": (160_000, {"learning_starts": 10_000})}),
    # SAC ([64, 64]) returns 9359.8 after 40k steps here (reward_threshold 9100); datasets included, ~10 min
    "InvertedDoublePendulum-v5": EnvDefaults("sac", {"sac": (40_000, _SMALL_SAC)}),
    # gymnasium's heuristic pilot (box2d extra); its episodes end on landing or crashing, ~200 steps (random ~110)
    "LunarLanderContinuous-v3": EnvDefaults("scripted"),
}


#: The return an expert must reach (deterministic evaluation) before ``collect`` writes any data, and where the
#: figure comes from. Envs not listed use their gymnasium ``reward_threshold`` where they have one.
REFERENCE_RETURNS: dict[str, tuple[float, str]] = {
    # no reward_threshold; the swing-up from any start costs ~150 (the scripted expert's 410 episodes: -151.6)
    "Pendulum-v1": (-200.0, "a swing-up from any start, about -150, with room for the starts' spread"),
    "InvertedPendulum-v5": (950.0, "gymnasium's reward_threshold (the maximum is 1000)"),
    "InvertedDoublePendulum-v5": (9100.0, "gymnasium's reward_threshold (the maximum is about 9360)"),
    "Reacher-v5": (-3.75, "gymnasium's reward_threshold"),
    "HalfCheetah-v5": (
        5000.0,
        "above gymnasium's reward_threshold 4800; SB3's SAC reaches ~6000 in 160k steps, Minari's and D4RL's experts "
        "return ~10-12k",
    ),
    "LunarLanderContinuous-v3": (200.0, "gymnasium's reward_threshold"),
}

#: Deterministic evaluation episodes of the expert gate: 100, the convention behind Gym's thresholds ("solved" is a
#: mean over 100 consecutive episodes); 10 are too few on envs whose returns spread, e.g. Reacher-v5's s.e. ~0.5.
N_GATE_EPISODES = 100


def reference_return(env_id: str) -> tuple[float, str] | None:
    """The return an expert of ``env_id`` must reach and its source, or ``None`` where none is known."""
    if env_id in REFERENCE_RETURNS:
        return REFERENCE_RETURNS[env_id]
    threshold = gym.spec(env_id).reward_threshold
    return None if threshold is None else (float(threshold), "gymnasium's reward_threshold")


def expert_gate(env_id: str, returns: np.ndarray, how_to_improve: str, accept_weak: bool) -> None:
    """Refuse an expert whose mean deterministic return is below :func:`reference_return` (before any data exist).

    :param returns: (E,) returns of the expert's deterministic evaluation episodes
    :param how_to_improve: what makes a stronger expert, for the error message (e.g. the ``-n`` to pass)
    """
    reference = reference_return(env_id)
    reached = float(returns.mean())
    if reference is None:
        print(f"{env_id}: expert return {reached:.1f} (no reference return known for this env: not gated)")
        return
    expected, source = reference
    print(f"{env_id}: expert return {reached:.1f} +- {returns.std():.1f}, reference {expected:g} ({source})")
    if reached >= expected:
        return
    message = (
        f"The expert on {env_id} reached a mean return of {reached:.1f} ({len(returns)} deterministic episodes), "
        f"below the {expected:g} expected of an expert ({source}). {how_to_improve}, or pass --accept-weak-expert to "
        "write the datasets with this expert anyway."
    )
    if not accept_weak:
        raise DataError(message)
    print(f"WARNING: {message}")


def check_expert(env_id: str, expert_returns: np.ndarray, random_returns: np.ndarray, accept_weak: bool) -> None:
    """Print the recorded expert's return against random; refuse an expert less than 2 random-stds better."""
    expert, random, spread = float(expert_returns.mean()), float(random_returns.mean()), float(random_returns.std())
    print(f"{env_id}: recorded expert return {expert:.1f} +- {expert_returns.std():.1f}, random {random:.1f} +- {spread:.1f}")
    if expert - random <= 2.0 * max(spread, 1e-6):
        message = (
            f"The expert on {env_id} ({expert:.1f}) is not clearly better than random ({random:.1f} +- {spread:.1f}): "
            "train longer (-n), use another --expert/--expert-model, or pass --accept-weak-expert."
        )
        if not accept_weak:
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
) -> tuple[BatchPolicyFn, str, str]:
    """The candidate policy whose normalized return (``n_eval`` episodes) is closest to ``medium_score`` (D4RL: ~1/3).

    :param candidates: name -> a function making the policy (snapshots are loaded only when evaluated)
    :return: the policy, its name, and its name with the normalized return it scored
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
    return best[1], best[2], f"{best[2]} (normalized return {100 * best[0]:.1f} on {n_eval} episodes)"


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


#: The packages a dataset's metadata records the versions of.
DATA_PACKAGES = ("sb3-demodice", "stable-baselines3", "gymnasium", "minari", "mujoco", "torch", "numpy")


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
    accept_weak_expert: bool = False,
    progress_bar: bool = True,
    command: str | None = None,
    expert_actions: str = "sampled",
    trust_expert_model: bool = False,
) -> CollectReport:
    """Write the paper's four datasets of ``env_id`` as local Minari datasets ``<namespace>/<env>/<kind>-v0``.

    ``expert``: rollouts of the expert, its actions sampled from its policy (``expert_actions``). ``random``: uniform
    random actions. ``medium``: of the training snapshots and the expert with random actions (probabilities
    :data:`MEDIUM_EPSILONS`), the one closest to ``medium_score`` of the way from random to expert (scripted experts:
    the expert with probability ``medium_epsilon`` of a random action). ``replay``: every transition the expert's
    training collected (trained experts only). Every dataset carries ``ref_min_score`` (random mean return) and
    ``ref_max_score`` (the expert dataset's mean return). Before anything is written the expert must reach its
    :func:`reference_return` (:func:`expert_gate`). Existing datasets are reused unless ``force``; the expert is
    trained in ``work_dir`` with resumable checkpoints and reused from ``work_dir/expert.zip``.

    :param env_id: a gymnasium id with a Box action space
    :param expert: ``"sac"``, ``"ppo"`` or ``"scripted"`` (default: :data:`ENV_DEFAULTS`, else SAC)
    :param expert_model: an SB3 ``.zip`` to use instead of training (no replay dataset then)
    :param total_timesteps: the expert's training budget (default: :data:`ENV_DEFAULTS`)
    :param seed: training seed; rollout seeds are ``seed`` + a per-kind offset
    :param n_expert: expert episodes; ``n_random``, ``n_medium`` likewise (defaults: :class:`EnvDefaults`)
    :param accept_weak_expert: write the datasets even when the expert misses its reference return or is not
        clearly better than random
    :param command: the command line recorded in the metadata
    :param expert_actions: ``"sampled"`` (default, as Minari and D4RL) or ``"deterministic"``: how the trained
        expert and the medium policies act while recorded (a scripted expert is always deterministic)
    :param trust_expert_model: load ``expert_model`` with SB3's ``load``, which runs the code pickled in it; by
        default it is loaded without unpickling (:func:`~sb3_demodice.safe_load.safe_load`)
    """
    import minari

    check_env(env_id)
    check_namespace(namespace)
    check_writable(datasets_root(), "the Minari datasets folder (MINARI_DATASETS_PATH)")
    if expert_actions not in EXPERT_ACTIONS:
        raise DataError(f"Unknown expert_actions '{expert_actions}': use one of {', '.join(map(repr, EXPERT_ACTIONS))}.")
    defaults = ENV_DEFAULTS.get(env_id, EnvDefaults())
    algo = expert or defaults.expert
    if algo not in ("scripted", *ALGORITHMS):
        raise DataError(f"Unknown expert '{algo}': use one of 'scripted', {', '.join(map(repr, ALGORITHMS))}.")
    if algo == "scripted":
        expert_actions = "deterministic"  # a scripted controller has no action distribution to sample from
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
    policies, trained = _expert(
        env_id, algo, expert_model, steps, run_dir, seed, hyperparams, progress_bar, trust_expert_model
    )
    if trained is not None:  # on-policy algorithms round the budget up to whole rollouts
        report.train_seconds, steps = trained.seconds, trained.model.num_timesteps
    evaluation = _evaluate_expert(env_id, policies, seed + _SEED_OFFSETS["gate"])
    expert_gate(env_id, evaluation["deterministic"], _how_to_improve(env_id, algo, expert_model, steps), accept_weak_expert)
    policy = policies[expert_actions]

    episodes: dict[str, list[EpisodeBuffer]] = {}
    seconds: dict[str, float] = {}
    returns: dict[str, np.ndarray] = {}
    for kind, kind_policy in (("random", None), ("expert", policy)):
        if kind in todo:
            start = time.perf_counter()
            episodes[kind] = rollout_batched(
                env_id,
                kind_policy,
                counts[kind],
                seed + _SEED_OFFSETS[kind],
                progress=f"{kind} episodes" if progress_bar else None,
            )
            seconds[kind] = time.perf_counter() - start
            returns[kind] = episode_returns(episodes[kind])
        else:
            returns[kind] = stored_returns(ids[kind])
    check_expert(env_id, returns["expert"], returns["random"], accept_weak_expert)
    refs = (float(returns["random"].mean()), float(returns["expert"].mean()))
    report.ref_min_score, report.ref_max_score = refs

    name = f"the {algo} expert" if algo == "scripted" else f"the SB3 {algo.upper()} expert"
    how = {
        "random": "uniform random actions",
        "expert": f"{expert_actions} actions of {name}",
        "replay": f"every transition of {name}'s training run ({steps} steps, exploration actions), in collection order",
    }
    algorithm_names = {
        "random": "uniform random policy",
        "expert": f"{env_id} scripted expert" if algo == "scripted" else f"SB3 {algo.upper()} ({expert_actions} actions)",
        "replay": f"SB3 {algo.upper()} training run",
    }
    if "medium" in todo:
        start = time.perf_counter()
        medium_policy, how["medium"], algorithm_names["medium"] = _medium_policy(
            env_id, algo, policy, trained, refs, medium_score, medium_epsilon, seed, expert_actions
        )
        episodes["medium"] = rollout_batched(
            env_id,
            medium_policy,
            counts["medium"],
            seed + _SEED_OFFSETS["medium"],
            progress="medium episodes" if progress_bar else None,
        )
        seconds["medium"] = time.perf_counter() - start
    if "replay" in todo:
        if trained is None or trained.recording is None:
            todo.remove("replay")
            print("No replay dataset: the training recording is missing from the expert's work dir.")
        else:
            episodes["replay"], seconds["replay"] = episodes_from_recording(trained.recording), 0.0

    provenance = {
        "expert": algo,
        "seed": seed,
        "command": command or f"collect({env_id!r}, expert={algo!r}, seed={seed}, expert_actions={expert_actions!r})",
        "expert_actions": expert_actions,
        "expert_evaluation": {
            **{mode: float(r.mean()) for mode, r in evaluation.items()},
            "episodes": N_GATE_EPISODES,
            "reference_return": reference_return(env_id),
        },
    }
    if algo != "scripted":
        provenance["expert_model"] = str(expert_model) if expert_model else f"{algo} trained for {steps} steps in {run_dir}"
    for kind in todo:
        kind_provenance = {**provenance, "kind": kind, "how": how[kind], "algorithm_name": algorithm_names[kind]}
        if kind != "replay":
            first = seed + _SEED_OFFSETS[kind]
            kind_provenance["episode_seeds"] = f"{first}..{first + counts[kind] - 1}"
        report.datasets[kind] = _write(ids[kind], episodes[kind], env_id, refs, kind_provenance, seconds[kind])
    return report


def _evaluate_expert(env_id: str, policies: dict[str, BatchPolicyFn], seed: int) -> dict[str, np.ndarray]:
    """(N_GATE_EPISODES,) returns of each of the expert's action modes (one for a scripted expert), same seeds."""
    returns = {mode: episode_returns(rollout_batched(env_id, p, N_GATE_EPISODES, seed)) for mode, p in policies.items()}
    means = ", ".join(f"{mode} {r.mean():.1f}" for mode, r in returns.items())
    print(f"{env_id} expert, mean return of {N_GATE_EPISODES} evaluation episodes: {means}")
    return returns


def _how_to_improve(env_id: str, algo: str, expert_model: str | Path | None, steps: int) -> str:
    """The advice of the expert gate's error: a longer budget for a trained expert."""
    if algo == "scripted":
        return f"The scripted expert is fixed: train one instead (sb3-demodice collect {env_id} --expert sac)"
    if expert_model is not None:
        return "Pass a stronger --expert-model, or train one (leave --expert-model out)"
    return (
        f"Train longer: sb3-demodice collect {env_id} -n {2 * steps} trains this expert on from step {steps} "
        "(same --work-dir and --seed)"
    )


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
) -> tuple[dict[str, BatchPolicyFn], TrainedExpert | None]:
    """The expert as batched policies per action mode, and its training run (``None`` for a scripted expert)."""
    if algo == "scripted":
        return {"deterministic": scripted_policy(env_id)}, None
    if expert_model is not None:
        trained = TrainedExpert(load_model(expert_model, algo, env_id, trust=trust_expert_model), None, [], 0.0)
    else:
        trained = train_expert(
            env_id, algo, steps, run_dir, seed, hyperparams, max(steps // 10, 1000), progress_bar, max(steps // 20, 1000)
        )
    policies = {mode: model_policy(trained.model, deterministic=mode == "deterministic") for mode in EXPERT_ACTIONS}
    return policies, trained


def _medium_policy(
    env_id: str,
    algo: str,
    policy: BatchPolicyFn,
    trained: TrainedExpert | None,
    refs: tuple[float, float],
    medium_score: float,
    medium_epsilon: float,
    seed: int,
    expert_actions: str,
) -> tuple[BatchPolicyFn, str, str]:
    """The medium policy, how it was made, and its Minari ``algorithm_name``: the scripted expert with random actions,
    or the training snapshot or random-action mixture of the trained expert closest to ``medium_score``; snapshots act
    like the expert (``expert_actions``)."""
    space = gym.make(env_id).action_space
    assert isinstance(space, gym.spaces.Box)  # check_env refused any other action space
    if algo == "scripted":
        medium = epsilon_random(policy, space, medium_epsilon, seed)
        how = f"the scripted expert with a uniform random action with probability {medium_epsilon}"
        return medium, how, f"{env_id} scripted expert, epsilon-random ({medium_epsilon})"
    deterministic = expert_actions == "deterministic"

    def snapshot(path: Path) -> Callable[[], BatchPolicyFn]:
        return lambda: model_policy(load_model(path, algo, env_id), deterministic)

    def mixture(eps: float) -> Callable[[], BatchPolicyFn]:
        return lambda: epsilon_random(policy, space, eps, seed)

    candidates = {
        f"training snapshot {path.stem}": snapshot(path) for path in (trained.snapshots if trained is not None else [])
    }
    for eps in MEDIUM_EPSILONS:
        candidates[f"the expert with a uniform random action with probability {eps}"] = mixture(eps)
    medium, name, how = closest_to_score(candidates, env_id, refs, medium_score, seed + _SEED_OFFSETS["snapshot_eval"])
    algorithm_name = f"SB3 {algo.upper()} {name.removeprefix('the ')} ({expert_actions} actions)"
    return medium, f"{expert_actions} actions of {how}", algorithm_name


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
    versions = package_versions(DATA_PACKAGES)
    n_steps = sum(len(episode.actions) for episode in episodes)
    print(f"Writing {dataset_id_}: {len(episodes)} episodes, {n_steps} steps ...", flush=True)
    with warnings.catch_warnings():  # Minari asks for an author email: the package has none
        warnings.filterwarnings("ignore", message=r"`author_email` is set to None.*", category=UserWarning)
        written = write_dataset(
            dataset_id_,
            episodes,
            env_id,
            *refs,
            force=True,
            metadata={"sb3demodice": {**provenance, "versions": versions}},
            algorithm_name=provenance["algorithm_name"],
            description=(
                f"{env_id} {provenance['kind']} data: {provenance['how']}. ref_min_score is the random policy's mean "
                f"return, ref_max_score the expert data's. Made by `{provenance['command']}` (sb3-demodice "
                f"{versions.get('sb3-demodice', '?')})."
            ),
            requirements=[f"{name}=={v}" for name, v in versions.items() if name in ("gymnasium", "mujoco")],
        )
    seconds += time.perf_counter() - start
    mean_return = float(episode_returns(episodes).mean())
    print(f"Wrote {dataset_id_}: {written.total_episodes} episodes, {written.total_steps} steps in {seconds:.1f} s")
    return DatasetReport(dataset_id_, written.total_episodes, written.total_steps, mean_return, False, seconds)
