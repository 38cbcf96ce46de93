"""Whether Eq. 20's weights tell D^U's episodes apart once averaged over each episode, on saved DemoDICE models.

For each ``--checkpoint`` (a model of ``research/claim_cells.py --checkpoints``, tasks built with task seed 0), Eq. 20's
score adv / (1 + alpha) is read on every union row with the saved critic (:func:`research.refit_probe.eq20_scores`).
Reported, per model (labels used for the report only):

- ``expert_lowest_mean`` and ``non_expert_highest_mean``: the lowest episode-mean score among expert-labelled
  episodes and the highest among the others (rows into the absorbing state, of weight 0, left out of a mean);
  ``separated``: whether the first is above the second;
- the non-expert rows' mean share of a batch's weight (500 uniform batches of the model's size, weights normalised
  within each batch, as the actor sees them) when each row's score is: its own (``eq20``), its episode's mean
  (``episode_mean``), the mean over an 11- or 101-row window of its episode (``window_5``, ``window_50``), or its own on
  the rows of the episodes :func:`~sb3_demodice.demodice.demodice.split_episodes` keeps and -inf elsewhere
  (``split``);
- ``split_kept``: how many of the expert and of the other episodes that split keeps.

``--fresh-label L --fresh-seeds 0,1`` adds models as ``claim_cells --label L`` builds its members, before any update
(c and nu at their initialisation): the split the ``episode_split_every`` option makes at its first actor update.

    MINARI_DATASETS_PATH=... python -m research.episode_means --env HalfCheetah-v5 --checkpoint A.zip --checkpoint B.zip
    MINARI_DATASETS_PATH=... python -m research.episode_means --env Pendulum-v1 \
        --fresh-label demodice@discriminator_gradient_penalty=0.1@episode_split_every=10000 --fresh-seeds 0,1,2,3,4
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from research.actor_probe import saved_models
from research.claim_cells import member_config, task_data
from research.refit_probe import eq20_scores, merge_row
from sb3_demodice import DemoDICE
from sb3_demodice.common.losses import self_normalized_weights
from sb3_demodice.data.transitions import SOURCE_EXPERT
from sb3_demodice.demodice.demodice import split_episodes
from sb3_demodice.zoo.sweep import RunSpec

RESULTS = Path(__file__).parent / "results" / "episode_means.json"


def window_means(scores: np.ndarray, episode_ids: np.ndarray, half: int) -> np.ndarray:
    """Each row's mean finite score over rows t - half .. t + half of its own episode: (N,), (N,) consecutive ids -> (N,).

    A window with no finite score gives -inf."""
    out = np.full(len(scores), -np.inf)
    starts = np.flatnonzero(np.r_[True, episode_ids[1:] != episode_ids[:-1]])
    for start, end in zip(starts, np.r_[starts[1:], len(scores)], strict=True):
        finite = np.isfinite(scores[start:end])
        sums = np.r_[0.0, np.cumsum(np.where(finite, scores[start:end], 0.0))]
        counts = np.r_[0, np.cumsum(finite)]
        t = np.arange(end - start)
        lo, hi = np.clip(t - half, 0, end - start), np.clip(t + half + 1, 0, end - start)
        n = counts[hi] - counts[lo]
        out[start:end] = np.where(n > 0, (sums[hi] - sums[lo]) / np.maximum(n, 1), -np.inf)
    return out


def batch_share(scores: np.ndarray, non_expert: np.ndarray, batch_size: int, batches: int = 500) -> float:
    """The non-expert rows' mean share of a uniform batch's weight exp(score), normalised within the batch."""
    tensor, mask = th.as_tensor(scores, dtype=th.float32), th.as_tensor(non_expert)
    generator, share = th.Generator().manual_seed(0), 0.0
    for _ in range(batches):
        idx = th.randint(len(tensor), (batch_size,), generator=generator)
        weights = self_normalized_weights(tensor[idx]) / batch_size
        share += float(weights[mask[idx]].sum()) / batches
    return share


def episode_figures(model: DemoDICE) -> dict[str, Any]:
    """The module docstring's figures for one model whose buffers are built."""
    buffer, union = model.union_buffer, model.union_data
    scores = eq20_scores(model).numpy().astype(np.float64)
    n, episode_ids = len(union), buffer.episode_ids
    non_expert = (buffer.source != SOURCE_EXPERT).numpy()
    _, episode = np.unique(episode_ids, return_inverse=True)
    finite = np.isfinite(scores)
    means = np.bincount(episode, np.where(finite, scores, 0.0)) / np.maximum(np.bincount(episode, finite), 1)
    expert_episode = np.bincount(episode, ~non_expert) > 0
    kept = split_episodes(scores, episode_ids)
    kept_episode = np.bincount(episode, kept) > 0
    kinds = {
        "eq20": scores,
        "episode_mean": np.where(finite, means[episode], -np.inf),
        **{
            # an absorbing row (after row n) keeps its own score
            f"window_{half}": np.where(finite, np.r_[window_means(scores[:n], union.episode_ids, half), scores[n:]], -np.inf)
            for half in (5, 50)
        },
        "split": np.where(kept, scores, -np.inf),
    }
    figures: dict[str, Any] = {
        "expert_lowest_mean": round(float(means[expert_episode].min()), 2),
        "non_expert_highest_mean": round(float(means[~expert_episode].max()), 2),
    }
    figures["separated"] = figures["expert_lowest_mean"] > figures["non_expert_highest_mean"]
    figures["split_kept"] = {
        "expert": int((kept_episode & expert_episode).sum()),
        "expert_episodes": int(expert_episode.sum()),
        "non_expert": int((kept_episode & ~expert_episode).sum()),
        "non_expert_episodes": int((~expert_episode).sum()),
    }
    for name, kind_scores in kinds.items():
        figures[name] = round(batch_share(kind_scores, non_expert, model.batch_size), 4)
    return figures


def fresh_models(env_id: str, task: str, label: str, seeds: list[int]) -> Iterator[tuple[str, DemoDICE]]:
    """(name, model) for each seed: a DemoDICE member as ``claim_cells --label label`` builds it (task seed 0, the
    grid's settings with the label's), its buffers built and no update made."""
    expert, imperfect = task_data(env_id, task)
    for seed in seeds:
        spec = RunSpec(label, env_id, task, seed)
        if spec.base_algo != "demodice":
            raise SystemExit(f"--fresh-label {label}: not a DemoDICE label")
        model = DemoDICE("MlpPolicy", env_id, expert, imperfect, seed=seed, **member_config("demodice", spec))
        model.learn(0)  # builds the buffers; no update
        yield spec.name, model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--task", default="M3")
    parser.add_argument("--checkpoint", type=Path, action="append", default=[])
    parser.add_argument("--fresh-label", help="a DemoDICE label of claim_cells: its members before any update")
    parser.add_argument("--fresh-seeds", default="", help="comma-separated seeds of --fresh-label's members")
    parser.add_argument("--out", type=Path, default=RESULTS, help="the JSON the rows are merged into")
    args = parser.parse_args()
    seeds = [int(seed) for seed in args.fresh_seeds.split(",") if seed]
    if bool(seeds) != bool(args.fresh_label):
        parser.error("--fresh-label and --fresh-seeds go together")
    if not args.checkpoint and not seeds:
        parser.error("nothing to do: give --checkpoint, or --fresh-label with --fresh-seeds")
    th.set_num_threads(1)
    saved = ((path.stem, path.name, model) for path, model in saved_models(args.checkpoint, args.env, args.task))
    fresh = ((name, None, model) for name, model in fresh_models(args.env, args.task, args.fresh_label, seeds))
    for name, checkpoint, model in itertools.chain(saved, fresh if seeds else ()):  # one model in memory at a time
        row = {"checkpoint": checkpoint, "step": model.num_timesteps, **episode_figures(model)}
        merge_row(args.out, f"{args.env}-{args.task}-{name}-step{model.num_timesteps}", row)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
