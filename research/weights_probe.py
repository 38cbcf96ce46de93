"""Why DemoDICE fails on the M tasks of HalfCheetah-v5 and the inverted pendulums: what Eq. 20's weights feed the actor.

Trains DemoDICE with the env's zoo_configs entry (the grid's settings, ``--set key=value`` to change one) and,
every ``--every`` updates, reports on the union D^U (a fixed random subset of at most 200k rows for the global
figures):

- ``score``: the normalized score of ``--episodes`` episodes, against the task's local references (as the grid);
- ``non_expert_share_t{t}``: the share of the weight held by non-expert rows among the rows at step t of their
  episode (t = 0, 1, 2, 5, 20, 100), with ``non_expert_rows_t{t}`` their share of the rows: at the first steps
  expert and random episodes share their states, and only the weights can tell their actions apart;
- ``reward_gap_t{t}`` and ``nu_gap_t{t}``: at step t, the expert rows' mean advantage minus the non-expert rows',
  split into its reward part r(s, a) and its gamma nu(s') - nu(s) part, over the rows with a finite advantage (a
  transition into the absorbing state has none, and no weight); the weights separate the two groups only as far
  as the sum is large;
- ``log_std``: the actor's log-std (the default policy's is one state-independent vector);
- ``ess``: the effective sample size of the weights, (sum w)^2 / sum w^2, as a fraction of the rows;
- ``non_expert_mean_grad_share``: the share of sum_i w_i |d(-log pi(a_i|s_i)) / d mean| held by non-expert rows,
  i.e. how much of the pull on the actor's mean comes from them (the pull of a row grows as |a - mean| / std^2);
- ``expert_data_share`` (of all the union's real rows, not the sample): the share of the weight held by D^E's own
  rows, with ``expert_data_rows`` their share of the rows, and ``episodes_for_90pct``: the fewest episodes of the
  union that hold 90% of the weight. Eq. 20 clones whatever the weight sits on: if it sits on D^E's one episode,
  DemoDICE learns what BC(beta=1) does, however many expert episodes D^I holds;
- ``weight_share_t{t}``: the share of all the weight held by the rows at step t (of the real rows, as above);
  ``weight_share_first10``: the same for the rows of the first 10 steps together (1% of the rows of 1000-step
  episodes: the push-off from rest on HalfCheetah-v5), ``non_expert_share_first10`` the non-expert rows' part of it;
- ``batch_non_expert_share`` and ``batch_non_expert_rows``: what the actor sees, per training batch: over 200
  batches of ``batch_size`` union rows drawn as training draws them, the mean share of Eq. 20's weight (normalised
  within the batch) held by non-expert rows, and their mean share of the rows; ``reward_gap``: the expert rows' mean
  r minus the non-expert rows' over the whole union (how far c's reward separates the two groups at all).

Results are keyed by env, task, seed, steps, ``--n-expert`` (when not 1) and the ``--set`` overrides.
``--checkpoint`` reads a saved model instead (e.g. one of ``research/claim_cells.py --checkpoints``, whose tasks are
built with task seed 0: pass ``--seed 0``) and reports its figures once, keyed by the file's name and its step.

    python -m research.weights_probe --env HalfCheetah-v5 --steps 100000 --every 10000
    python -m research.weights_probe --env HalfCheetah-v5 --checkpoint CHECKPOINTS/demodice__HalfCheetah-v5__M3__seed0.zip
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.distributions import TanhBijector

from research.absorbing_probe import grid_kwargs, mean_return, steps_in_episode, union_weights
from sb3_demodice import DemoDICE
from sb3_demodice.data.tasks import make_task, normalized_score
from sb3_demodice.data.transitions import SOURCE_EXPERT, Transitions
from sb3_demodice.files import write_text_whole
from sb3_demodice.zoo import experiment as zoo
from sb3_demodice.zoo.sweep import override_value

RESULTS = Path(__file__).parent / "results" / "weights_probe.json"
STEPS_IN_EPISODE = (0, 1, 2, 5, 20, 100)
MAX_ROWS = 200_000
#: The first steps of an episode whose weight is reported together (the push-off from rest).
FIRST_STEPS = 10


def mean_pull(model: DemoDICE, rows: th.Tensor, weights: np.ndarray) -> np.ndarray:
    """w_i * sum_j |d(-log pi(a_i|s_i)) / d mean_j| of the pre-tanh Gaussian on union rows (K,) -> (K,)."""
    buffer = model.union_buffer
    with th.no_grad():
        batch = buffer.rows(rows)  # only these rows in network layout (each full-buffer property is a whole copy)
        mean, log_std = model.policy.actor.dist_params(batch.observations)
        pre_tanh = TanhBijector.atanh(batch.actions.clamp(-1 + 1e-6, 1 - 1e-6))
        pull = ((pre_tanh - mean).abs() * th.exp(-2 * log_std)).sum(dim=1).numpy()
    return weights * pull


def figures(model: DemoDICE, sample: th.Tensor, steps: np.ndarray) -> dict[str, float | list[float]]:
    """The module docstring's figures, without the score; ``sample`` (K,) rows of the union, ``steps`` (N,)."""
    expert = model.union_data.source == SOURCE_EXPERT
    n_real = len(expert)
    # one pass over the whole buffer (the real rows, then the appended absorbing rows); every figure is a ratio of
    # weights, so each group of rows below can take its slice of these
    reward, _, all_weights, adv = union_weights(model)
    weights = all_weights[:n_real]
    out: dict[str, float | list[float]] = {}
    for t in STEPS_IN_EPISODE:
        rows = np.flatnonzero(steps == t)
        out[f"weight_share_t{t}"] = float(weights[rows].sum() / weights.sum())
        if len(rows):
            is_expert, step_weights, step_adv, step_reward = expert[rows], weights[rows], adv[rows], reward[rows]
            out[f"non_expert_share_t{t}"] = float(step_weights[~is_expert].sum() / step_weights.sum())
            out[f"non_expert_rows_t{t}"] = float((~is_expert).mean())
            live = np.isfinite(step_adv)  # -inf: a transition into the absorbing state, which has no weight
            live_expert, live_other = is_expert & live, ~is_expert & live
            if live_expert.any() and live_other.any():  # adv = r + (gamma nu(s') - nu(s)): split the groups' gap
                adv_gap = float(step_adv[live_expert].mean() - step_adv[live_other].mean())
                reward_gap = float(step_reward[live_expert].mean() - step_reward[live_other].mean())
                out[f"reward_gap_t{t}"], out[f"nu_gap_t{t}"] = reward_gap, adv_gap - reward_gap
    push_off = steps < FIRST_STEPS
    out[f"weight_share_first{FIRST_STEPS}"] = float(weights[push_off].sum() / weights.sum())
    out[f"non_expert_share_first{FIRST_STEPS}"] = float(weights[push_off & ~expert].sum() / weights[push_off].sum())
    out["reward_gap"] = float(reward[:n_real][expert].mean() - reward[:n_real][~expert].mean())
    draw = th.Generator().manual_seed(1)
    batches = th.randint(len(all_weights), (200, model.batch_size), generator=draw).numpy()
    batch_expert = np.zeros(batches.shape, dtype=bool)
    real_rows = batches < n_real  # appended absorbing rows count as non-expert
    batch_expert[real_rows] = expert[batches[real_rows]]
    batch_weights = all_weights[batches]
    out["batch_non_expert_share"] = float(((batch_weights * ~batch_expert).sum(1) / batch_weights.sum(1)).mean())
    out["batch_non_expert_rows"] = float((~batch_expert).mean())
    assert isinstance(model.expert_data, Transitions)  # main() passes make_task's
    n_expert_data = len(model.expert_data)  # the union is D^E's rows, then D^I's
    out["expert_data_share"] = float(weights[:n_expert_data].sum() / weights.sum())
    out["expert_data_rows"] = n_expert_data / n_real
    per_episode = np.sort(np.bincount(model.union_data.episode_ids, weights=weights))[::-1]
    out["episodes_for_90pct"] = int(np.searchsorted(np.cumsum(per_episode), 0.9 * per_episode.sum()) + 1)
    rows = sample.numpy()
    sample_weights = all_weights[rows]
    real = rows < n_real  # appended absorbing rows count as non-expert
    sample_expert = np.zeros(len(rows), dtype=bool)
    sample_expert[real] = expert[rows[real]]
    pull = mean_pull(model, sample, sample_weights)
    out["ess"] = float(sample_weights.sum() ** 2 / np.square(sample_weights).sum() / len(sample_weights))
    out["non_expert_mean_grad_share"] = float(pull[~sample_expert].sum() / pull.sum())
    with th.no_grad():
        first = model.union_buffer.rows(th.arange(1)).observations
        out["log_std"] = model.policy.actor.dist_params(first)[1][0].tolist()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--task", default="M3")
    parser.add_argument("--steps", type=int, default=30000)
    parser.add_argument("--every", type=int, default=5000)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-expert", type=int, default=1, help="|D^E| in episodes (the paper's expert-coverage axis)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="override a zoo_configs value (YAML)")
    parser.add_argument("--checkpoint", type=Path, help="a saved DemoDICE to read instead of training one")
    args = parser.parse_args()
    th.set_num_threads(1)
    entry = grid_kwargs(args.env)
    overrides = {key: override_value(value) for key, value in (item.split("=", 1) for item in args.set)}
    expert, imperfect = make_task(args.task, args.env, seed=args.seed, n_expert=args.n_expert)
    reference = zoo.score_reference(args.env, {"task": args.task})
    rows: list[dict[str, Any]] = []

    def where(model: DemoDICE) -> tuple[th.Tensor, np.ndarray]:
        """The fixed sample of union rows (K,) and each union row's step in its episode (N,): the data's, not the
        training's, so computed once, after the buffers exist."""
        sample = th.randperm(len(model.union_buffer), generator=th.Generator().manual_seed(0))[:MAX_ROWS]
        return sample, steps_in_episode(model.union_data.episode_ids)

    def report(model: DemoDICE, sample: th.Tensor, steps: np.ndarray) -> None:
        returns = mean_return(model, args.env, args.episodes)
        score = float(np.mean(normalized_score(returns=returns, **reference)))
        rows.append({"step": model.num_timesteps, "score": score, **figures(model, sample, steps)})
        print(json.dumps({k: np.round(v, 3).tolist() for k, v in rows[-1].items()}), flush=True)

    if args.checkpoint is not None:
        model = DemoDICE.load(args.checkpoint, env=args.env, expert_data=expert, imperfect_data=imperfect)
        model.learn(0, reset_num_timesteps=False)  # builds the buffers; no update
        report(model, *where(model))
        key = f"{args.env}-{args.task}-checkpoint-{args.checkpoint.stem}-step{model.num_timesteps}"
    else:
        model = DemoDICE("MlpPolicy", args.env, expert, imperfect, seed=args.seed, **{**entry, **overrides})
        for i in range(args.steps // args.every):
            model.learn(args.every, reset_num_timesteps=False)
            if i == 0:  # the buffers exist once learn() has run
                sample, steps = where(model)
            report(model, sample, steps)
        suffix = (f"-n_expert{args.n_expert}" if args.n_expert != 1 else "") + "".join(f"-{item}" for item in args.set)
        key = f"{args.env}-{args.task}-seed{args.seed}-steps{args.steps}{suffix}"
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results[key] = rows
    write_text_whole(RESULTS, json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
