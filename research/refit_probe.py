"""Why a DemoDICE actor falls on HalfCheetah-v5: fresh actors trained on a saved model's own weights, with and without
the weight it puts on non-expert rows.

For each ``--checkpoint`` (a model of ``research/claim_cells.py --checkpoints``, tasks built with task seed 0), the
saved critic (c and nu) is frozen and Eq. 20's advantage r + gamma nu(s') - nu(s) is read once on every union row.
Then, for each ``--refit`` kind, the actor is re-initialised (``th.manual_seed`` of the run's seed, every layer's own
init, log-std 0) and trained for ``--steps`` Adam steps at the run's learning rate on uniform union batches of the
run's batch size, each batch's loss Eq. 20's (weights exp(adv / (1 + alpha)) normalised within the batch):

- ``eq20``: the saved weights as they are (DemoDICE's actor step, the critic frozen at its final state);
- ``eq20-expert``: the same weights with the non-expert rows' set to 0 (labels a DemoDICE user does not have): the
  weight's concentration among expert rows kept, its leak onto non-expert rows removed;
- ``expert``: equal weights on the expert rows, 0 elsewhere (BC on every expert row of D^U, the oracle's cloning);
- ``eq20-std-head``: the saved weights as they are, on an actor whose log-std is a head of the network (the official
  code's and SAC's actor, ``state_dependent_std=True``) instead of one vector: whether a state's std can take up the
  non-expert actions' pull instead of the mean;
- ``eq20-sharp``: the saved weights squared (exp(2 adv / (1 + alpha)), no labels): whether sharper weights, which
  cut the non-expert rows' share without telling them apart, do what the mask does. A screen on saved weights, not
  a measured option;
- ``eq20-episodes``: the saved weights on the rows of the episodes that
  :func:`~sb3_demodice.demodice.demodice.split_episodes` keeps (the upper of two groups of episode-mean scores, no
  labels), 0 elsewhere: whether telling episodes apart by their own mean weight does what the mask does. The row's
  ``split`` says how many expert and non-expert episodes it kept;
- ``eq20-episodes+fast`` and ``eq20-episodes+slow`` (Pendulum-v1 only): the saved weights on the split's rows plus
  every other row whose angular velocity |obs[2]| is at least ``FAST`` (``+fast``), or below it (``+slow``, the
  control). A diagnostic that reads the state, not a method: whether the split's cost there comes from the fast
  (spinning) states, where the expert's rows are few and Eq. 20's weight sits mostly on non-expert rows;
- ``eq20-episodes-even-fast`` and ``eq20-episodes-even-slow`` (Pendulum-v1 only): the split's rows with their saved
  weights, except that the kept fast rows (``-even-fast``) or the kept slow rows (``-even-slow``, the control) each
  get the kept rows' mean weight: whether the split's actor needs Eq. 20's weight on the fast states (where the
  swing-up is braked at the top) to be as large as those states' share of the rows;
- ``eq20-warm-episodes``: ``eq20`` for the first :data:`WARM_STEPS` steps, then ``eq20-episodes``: whether an actor
  that first fits every row's weight (the random episodes' fast rows among them) and then the split's rows only
  ends where one that sees the split's rows from its first step does.

``--actor-net-arch`` and ``--actor-learning-rate`` give the fresh actor another width (a new actor of that layout,
log-std a vector) or Adam step size than the run's; the row's kind is then named with them (:func:`refit_key`), e.g.
``eq20@net_arch=[64, 64]``: whether an actor's falls on fixed weights come from its width or its step size.

If ``eq20`` falls as the saved actor does and ``eq20-expert`` does not, the falls come from the non-expert rows'
weight; if both fall and ``expert`` does not, from where the weight sits among expert rows; if all three fall, from
the cloning itself. Reported at each of ``--eval-at`` (and for the saved actor, as ``saved``): ``returns`` of
``--episodes`` deterministic episodes from env seeds 0, 1, ..., their ``max_abs_pitch`` (torso, ``obs[1]``),
``score`` (their mean normalized score against the expert dataset's reference, as the claim's), ``running``
(episodes above 6,000: the expert's gait held to the end) and ``batch_non_expert_share`` (the mean share of a
batch's weight on non-expert rows over the refit's batches so far). Once per checkpoint, as ``leak``: where the saved
weights' non-expert share sits, by step of the episode and (HalfCheetah) on tipped states (:func:`leak_figures`);
as ``ess``: how many of a batch's rows its weights rest on (:func:`batch_ess`); as ``ess_by_kind``, the same for the
weights of ``eq20-expert``, ``expert`` and ``eq20-episodes`` (where the weight sits among the rows each one keeps:
``expert`` spreads it evenly over the expert rows, so its ``ess_share`` is their share of a batch); on Pendulum-v1,
as ``fast_by_kind``, the share of those weights (and of the even-fast and even-slow ones) on the fast rows
(:func:`fast_share`).

    MINARI_DATASETS_PATH=... python -m research.refit_probe --checkpoint A.zip --steps 300000 --eval-at 100000,300000
"""

from __future__ import annotations

import argparse
import fcntl
import json
import math
import os
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn

from research.absorbing_probe import steps_in_episode
from research.actor_probe import rollout_figures, saved_models
from research.weights_probe import mean_pull
from sb3_demodice import DemoDICE
from sb3_demodice.common.losses import self_normalized_weights, weighted_log_likelihood
from sb3_demodice.common.policies import SquashedGaussianActor
from sb3_demodice.data.storage import dataset_id
from sb3_demodice.data.tasks import normalized_score
from sb3_demodice.data.transitions import SOURCE_EXPERT
from sb3_demodice.demodice.demodice import split_episodes
from sb3_demodice.files import whole_file, write_text_whole

RESULTS = Path(__file__).parent / "results" / "refit_probe.json"
REFITS = (
    "eq20",
    "eq20-expert",
    "expert",
    "eq20-std-head",
    "eq20-sharp",
    "eq20-episodes",
    "eq20-episodes+fast",
    "eq20-episodes+slow",
    "eq20-episodes-even-fast",
    "eq20-episodes-even-slow",
    "eq20-warm-episodes",
)
#: ``eq20-warm-episodes``' first refit steps, on every row's weight, before it keeps the split's rows only: as a run
#: whose first split came after one interval (``episode_split_every``) of Eq. 20's weights.
WARM_STEPS = 10_000
#: The refit kinds whose weights' :func:`batch_ess` each checkpoint's row records (``ess_by_kind``).
ESS_KINDS = ("eq20-expert", "expert", "eq20-episodes")
#: Pendulum-v1's angular velocity (rad/s, at most 8) from which ``eq20-episodes+fast`` adds a row to the split's.
FAST = 3.0
#: A HalfCheetah-v5 episode above this return ran the expert's gait to the end (the expert's episodes score ~6,700).
RUNNING = 6000.0


def reinitialise(actor: nn.Module, seed: int) -> None:
    """Every layer of ``actor`` back to its own initialisation under ``th.manual_seed(seed)``, a log-std vector to 0."""
    th.manual_seed(seed)
    for module in actor.modules():
        if isinstance(module, nn.Linear):
            module.reset_parameters()
    for name, parameter in actor.named_parameters(recurse=False):
        if name == "log_std":
            nn.init.zeros_(parameter)


def refit_scores(adv: th.Tensor, expert: th.Tensor, kind: str, kept: th.Tensor, fast: th.Tensor | None = None) -> th.Tensor:
    """The scores each union row's weight exponentiates, adv / (1 + alpha) already applied: (N,), (N,) bool,
    kind, (N,) bool, (N,) bool or None -> (N,).

    ``eq20`` (and ``eq20-std-head``) keeps them, ``eq20-expert`` sets the non-expert rows' to -inf, ``expert`` gives 0
    on expert rows, -inf elsewhere (a batch's weights are then uniform over its expert rows), ``eq20-sharp`` doubles
    them (squares the weights), ``eq20-episodes`` sets to -inf those of the rows not ``kept`` (:func:`split_rows`),
    ``eq20-episodes+fast`` (``+slow``) those neither kept nor ``fast`` (nor slow: ``~fast``; :func:`fast_rows`),
    ``eq20-episodes-even-fast`` (``-even-slow``) keeps ``eq20-episodes``' scores but gives the kept fast (slow) rows
    the log of the kept rows' mean weight, so each of them weighs what a kept row weighs on average.
    """
    if kind in ("eq20", "eq20-std-head"):
        return adv
    if kind == "eq20-expert":
        return th.where(expert, adv, -th.inf)
    if kind == "expert":
        return th.where(expert, 0.0, -th.inf)
    if kind == "eq20-sharp":
        return 2.0 * adv
    if kind in ("eq20-episodes", "eq20-warm-episodes"):  # the latter after its first WARM_STEPS (refit)
        return th.where(kept, adv, -th.inf)
    if kind in ("eq20-episodes+fast", "eq20-episodes+slow", "eq20-episodes-even-fast", "eq20-episodes-even-slow"):
        if fast is None:
            raise ValueError(f"refit kind {kind!r} needs the fast rows (Pendulum-v1 only)")
        chosen = fast if kind.endswith("fast") else ~fast
        if "+" in kind:
            return th.where(kept | chosen, adv, -th.inf)
        mean_weight = th.logsumexp(adv[kept], 0) - math.log(int(kept.sum()))
        return th.where(kept & chosen, mean_weight, th.where(kept, adv, -th.inf))
    raise ValueError(f"unknown refit kind {kind!r}; use one of {REFITS}")


def eq20_scores(model: DemoDICE) -> th.Tensor:
    """Eq. 20's adv / (1 + alpha) on every union buffer row (size,), from the saved critic: one pass, read once per model."""
    return model.union_scores()


def split_rows(model: DemoDICE, scores: th.Tensor) -> tuple[th.Tensor, dict[str, int]]:
    """:func:`split_episodes` on the union buffer's rows: (size,) scores from :func:`eq20_scores` -> (the kept rows
    (size,) bool, how many expert and non-expert episodes of the union it kept, of how many)."""
    buffer, union = model.union_buffer, model.union_data
    kept = split_episodes(scores.numpy(), buffer.episode_ids)
    n = len(union)
    episodes, first = np.unique(union.episode_ids, return_index=True)
    expert_episode = union.source[first] == SOURCE_EXPERT
    kept_episode = np.zeros(episodes.max() + 1, dtype=bool)
    kept_episode[union.episode_ids[kept[:n]]] = True
    kept_episode = kept_episode[episodes]
    figures = {
        "expert_kept": int((kept_episode & expert_episode).sum()),
        "expert_episodes": int(expert_episode.sum()),
        "non_expert_kept": int((kept_episode & ~expert_episode).sum()),
        "non_expert_episodes": int((~expert_episode).sum()),
    }
    return th.as_tensor(kept), figures


def fast(observations: np.ndarray) -> np.ndarray:
    """Pendulum-v1 rows whose angular velocity |obs[2]| is at least :data:`FAST`: (N, 3) -> (N,) bool."""
    return np.abs(observations[:, 2]) >= FAST


def fast_rows(model: DemoDICE, env_id: str) -> th.Tensor | None:
    """:func:`fast` on the union buffer's rows: (size,) bool, or None on any other env than Pendulum-v1."""
    if env_id != "Pendulum-v1":
        return None
    union = model.union_data
    pad = np.zeros(len(model.union_buffer) - len(union), dtype=bool)  # absorbing rows (Pendulum-v1 has none)
    return th.as_tensor(np.r_[fast(union.observations), pad])


def uniform_batches(model: DemoDICE, scores: th.Tensor, batches: int) -> Iterator[tuple[th.Tensor, th.Tensor]]:
    """``batches`` uniform union batches of the run's batch size, drawn from a generator seeded 0 (the same draws for
    every figure of a model): each batch's row indices (B,) and Eq. 20 weights (B,), normalised to mean 1 in it.
    ``scores``: (size,) from :func:`eq20_scores`."""
    generator = th.Generator().manual_seed(0)
    for _ in range(batches):
        idx = th.randint(len(scores), (model.batch_size,), generator=generator)
        yield idx, self_normalized_weights(scores[idx])


def leak_figures(model: DemoDICE, scores: th.Tensor, env_id: str, batches: int = 500) -> dict[str, float]:
    """Where Eq. 20's weight on non-expert rows sits, in the quantity the actor sees: over ``batches`` uniform union
    batches, the mean share of a batch's weight (normalised within it) held by non-expert rows at steps 0-9, 10-99
    and 100+ of their episode, and, on HalfCheetah, by non-expert rows whose torso is tipped past 1 rad (``obs[1]``),
    on Pendulum-v1 by non-expert and by expert rows whose angular velocity |obs[2]| is at least :data:`FAST`;
    ``non_expert`` by all of them, and ``non_expert_mean_pull`` their share of the pull on the saved actor's mean
    (:func:`research.weights_probe.mean_pull`: a row pulls as w |a - mean| / std^2, so a non-expert action far from
    the mean pulls harder than its weight); ``*_rows``: each group's share of the union's rows. ``scores``: (size,)
    from :func:`eq20_scores`.
    """
    union, buffer = model.union_data, model.union_buffer
    n = len(union)
    pad = np.zeros(len(buffer) - n, dtype=bool)  # the appended absorbing rows belong to no group
    step = steps_in_episode(union.episode_ids)
    non_expert = union.source != SOURCE_EXPERT
    groups = {
        "non_expert_t0_9": non_expert & (step < 10),
        "non_expert_t10_99": non_expert & (step >= 10) & (step < 100),
        "non_expert_t100_": non_expert & (step >= 100),
    }
    if env_id.startswith("HalfCheetah"):
        groups["non_expert_tipped"] = non_expert & (np.abs(union.observations[:, 1]) > 1.0)
    if env_id == "Pendulum-v1":
        is_fast = fast(union.observations)
        groups["non_expert_fast"], groups["expert_fast"] = non_expert & is_fast, ~non_expert & is_fast
    masks = {name: th.as_tensor(np.r_[mask, pad]) for name, mask in groups.items()}
    shares = dict.fromkeys([*groups, "non_expert", "non_expert_mean_pull"], 0.0)
    every_non_expert = buffer.source != SOURCE_EXPERT  # as the refits count it, an absorbing row by its episode
    for idx, weights in uniform_batches(model, scores, batches):
        weights = weights / model.batch_size
        for name, mask in masks.items():
            shares[name] += float(weights[mask[idx]].sum()) / batches
        pull = mean_pull(model, idx, weights.numpy())
        shares["non_expert"] += float(weights[every_non_expert[idx]].sum()) / batches
        shares["non_expert_mean_pull"] += float(pull[every_non_expert[idx].numpy()].sum() / pull.sum()) / batches
    rows = {f"{name}_rows": round(float(mask.mean()), 4) for name, mask in groups.items()}
    return {**{name: round(share, 4) for name, share in shares.items()}, **rows}


def batch_ess(model: DemoDICE, scores: th.Tensor, batches: int = 500) -> dict[str, float]:
    """How many rows a batch's Eq. 20 weights rest on: over ``batches`` uniform union batches (B rows each), the
    effective sample size (sum w)^2 / sum w^2 as a share of B (mean, and its 10th percentile), and the largest single
    row's share of a batch's weight (mean). ``scores``: (size,) from :func:`eq20_scores`."""
    ess, top = [], []
    for _, weights in uniform_batches(model, scores, batches):
        ess.append(float(weights.sum() ** 2 / (weights**2).sum()) / model.batch_size)
        top.append(float(weights.max() / weights.sum()))
    return {"ess_share": round(float(np.mean(ess)), 4), "ess_share_p10": round(float(np.quantile(ess, 0.1)), 4),
            "top_row_share": round(float(np.mean(top)), 4)}  # fmt: skip


def fast_share(model: DemoDICE, scores: th.Tensor, fast: th.Tensor, batches: int = 500) -> dict[str, float]:
    """How much of a batch's weight the fast rows hold (Pendulum-v1): over ``batches`` uniform union batches, the mean
    share of the weight on ``fast`` rows (``weight``) and their mean share of the rows with any weight (``rows``).
    ``scores``: (size,) a refit kind's (:func:`refit_scores`); ``fast``: (size,) bool (:func:`fast_rows`)."""
    weight = rows = 0.0
    weighted = th.isfinite(scores)
    for idx, weights in uniform_batches(model, scores, batches):
        weight += float(weights[fast[idx]].sum() / weights.sum()) / batches
        rows += float((fast[idx] & weighted[idx]).sum() / weighted[idx].sum()) / batches
    return {"weight": round(weight, 4), "rows": round(rows, 4)}


def evaluate(model: DemoDICE, env_id: str, episodes: int) -> dict[str, Any]:
    """Deterministic episodes from env seeds 0..episodes-1: returns, pitch, score and the running count."""
    rolled = rollout_figures(model, env_id, episodes, kick=0, modes=("deterministic",))
    returns = np.asarray(rolled["returns"])
    return {
        "returns": rolled["returns"],
        "max_abs_pitch": rolled["max_abs_pitch"],
        "score": round(float(normalized_score(dataset_id(env_id, "expert"), returns).mean()), 1),  # the claim's reference
        "running": int((returns > RUNNING).sum()),
    }


def refit_key(kind: str, net_arch: list[int] | None = None, learning_rate: float | None = None) -> str:
    """The name a refit's figures are stored under: ``kind``, then ``@net_arch=[...]`` and ``@lr=...`` where the fresh
    actor's width or step size is not the run's."""
    return (
        kind
        + (f"@net_arch={net_arch}" if net_arch is not None else "")
        + (f"@lr={learning_rate:g}" if learning_rate is not None else "")
    )


def refit(
    model: DemoDICE,
    adv: th.Tensor,
    masks: tuple[th.Tensor, th.Tensor, th.Tensor | None],
    kind: str,
    steps: int,
    eval_at: list[int],
    env_id: str,
    episodes: int,
    net_arch: list[int] | None = None,
    learning_rate: float | None = None,
) -> dict[str, Any]:
    """A fresh actor trained on ``kind``'s weights (module docstring); its figures at each step of ``eval_at``.

    ``adv`` (size,): :func:`eq20_scores`; ``masks``: the union buffer's expert-labelled rows, the rows
    :func:`split_rows` keeps and :func:`fast_rows`, (size,) bool each (the last None off Pendulum-v1). ``net_arch``
    and ``learning_rate``: the fresh actor's hidden layers and Adam step size where not the run's (None).
    """
    buffer, policy = model.union_buffer, model.policy
    saved_actor = policy.actor
    if kind == "eq20-std-head" or net_arch is not None:  # predict() reads policy.actor: the new actor stands in here
        policy.actor = SquashedGaussianActor(
            policy.net_obs_dim,
            policy.action_dim,
            policy.net_arch["pi"] if net_arch is None else net_arch,
            policy.activation_fn,
            kind == "eq20-std-head",
        )
    actor = policy.actor
    scores = refit_scores(adv, masks[0], kind, masks[1], masks[2])
    first_scores = adv if kind == "eq20-warm-episodes" else scores  # for the first WARM_STEPS steps
    seed = 0 if model.seed is None else model.seed
    reinitialise(actor, seed)
    lr = model.actor_lr_schedule(1.0) if learning_rate is None else learning_rate  # the run's, unless given
    optimizer = th.optim.Adam(actor.parameters(), lr=lr)
    generator = th.Generator().manual_seed(seed)
    out: dict[str, Any] = {}
    name, non_expert_share, start = refit_key(kind, net_arch, learning_rate), 0.0, time.perf_counter()
    for step in range(1, steps + 1):
        step_scores = first_scores if step <= WARM_STEPS else scores
        idx = th.randint(len(buffer), (model.batch_size,), generator=generator)
        while th.isinf(step_scores[idx]).all():  # no row of this batch has weight (only with the masked kinds): again
            idx = th.randint(len(buffer), (model.batch_size,), generator=generator)
        batch_scores, batch = step_scores[idx], buffer.rows(idx)
        weights = self_normalized_weights(batch_scores)
        non_expert_share += float(weights[batch.source != SOURCE_EXPERT].sum()) / len(weights)
        loss = weighted_log_likelihood(actor.log_prob(batch.observations, batch.actions), weights)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step in eval_at:
            figures = {**evaluate(model, env_id, episodes), "batch_non_expert_share": round(non_expert_share / step, 4)}
            out[str(step)] = figures
            print(
                json.dumps({"refit": name, "step": step, "seconds": round(time.perf_counter() - start), **figures}), flush=True
            )
    policy.actor = saved_actor
    return out


def merge_row(out: Path, key: str, row: dict[str, Any]) -> None:
    """Write ``row`` under ``key`` into the JSON ``out``, read again first under a lock on its folder: another process
    may be adding its rows."""
    folder = os.open(out.parent, os.O_RDONLY)
    try:
        fcntl.flock(folder, fcntl.LOCK_EX)
        results = json.loads(out.read_text()) if out.exists() else {}
        results[key] = row
        write_text_whole(out, json.dumps(results, indent=1))
    finally:
        os.close(folder)  # releases the lock


#: The figure's bars: the saved actor, then each refit kind, with their colors.
BARS = {
    "saved": "tab:gray",
    "eq20": "tab:red",
    "eq20-expert": "tab:green",
    "expert": "tab:blue",
    "eq20-std-head": "tab:orange",
    "eq20-sharp": "tab:purple",
    "eq20-episodes": "tab:olive",
}


def plot(results: dict[str, Any], png: Path) -> None:
    """Episodes running (of each evaluation's episodes) and episodes below 500, per seed and kind: a bar for the mean
    over a kind's evaluations (the saved actor has one), a dot for each evaluation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(results.values(), key=lambda row: row["checkpoint"])
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    width = 0.8 / len(BARS)
    for panel, (ax, counted) in enumerate(
        zip(axes, (lambda r: int(r["running"]), lambda r: sum(x < 500 for x in r["returns"])), strict=True)
    ):
        for j, (kind, color) in enumerate(BARS.items()):
            for i, row in enumerate(rows):
                if kind not in row:
                    continue
                evaluations = [row[kind]] if kind == "saved" else list(row[kind].values())
                counts = [counted(e) for e in evaluations]
                x = i + (j - (len(BARS) - 1) / 2) * width
                ax.bar(
                    x, np.mean(counts), width, color=color, alpha=0.6, label=kind if i == 0 or kind not in rows[0] else None
                )
                ax.plot([x] * len(counts), counts, "o", color=color, markersize=3)
        ax.set_xticks(range(len(rows)), [f"seed {row['checkpoint'].rsplit('seed', 1)[-1].split('.')[0]}" for row in rows])
        ax.set_ylabel(
            ("episodes above 6,000 (running)", "episodes below 500 (fallen)")[panel]
            + f" of {len(rows[0]['saved']['returns'])}"
        )
    handles, labels = axes[0].get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    fig.legend(unique.values(), unique.keys(), loc="lower center", ncol=len(unique), frameon=False)
    fig.suptitle(
        "HalfCheetah-v5 M3, penalty 0.1: fresh actors on a saved model's Eq. 20 weights (dots: 100k, 200k, 300k steps)"
    )
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    with whole_file(png) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def plot_steps(results: dict[str, Any], png: Path) -> None:
    """Each refit's score against its steps, one panel per saved model (``results``' rows), one line per refit kind;
    the saved actor's score as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    refitted = [row for row in results.values() if any(kind.startswith(REFITS) for kind in row)]
    rows = sorted(refitted, key=lambda row: row["checkpoint"])
    columns = min(3, len(rows))
    lines = -(-len(rows) // columns)
    kinds = sorted({kind for row in rows for kind in row if kind.startswith(REFITS)})
    legend_columns = min(3, len(kinds) + 1)
    legend_inches = 0.25 * -(-(len(kinds) + 1) // legend_columns)  # a row of the legend per legend_columns lines
    height = 3.4 * lines + legend_inches
    fig, axes = plt.subplots(lines, columns, figsize=(4.6 * columns, height), sharey=True, squeeze=False)
    colors = {kind: plt.get_cmap("tab10")(i % 10) for i, kind in enumerate(kinds)}
    for ax, row in zip(np.ravel(axes), rows, strict=False):
        for kind in kinds:
            if kind in row:
                steps = sorted(row[kind], key=int)
                ax.plot([int(step) / 1000 for step in steps], [row[kind][step]["score"] for step in steps], "o-", ms=3,
                        color=colors[kind], label=f"{kind} (the run's actor)" if kind in REFITS else kind)  # fmt: skip
        ax.axhline(row["saved"]["score"], color="gray", ls="--", lw=1, label="saved actor")
        label, *_, seed = row["checkpoint"].removesuffix(".zip").split("__")  # <label>__<env>__<task>__seed<n>
        ax.set_title(textwrap.fill(f"{label}, {seed}, at {row['step'] // 1000}k", 60), fontsize=8)
        ax.set_xlabel("refit steps (k)")
        ax.set_ylabel("normalized score")
    for ax in np.ravel(axes)[len(rows) :]:
        ax.set_visible(False)
    handles = {label: handle for ax in np.ravel(axes) for handle, label in zip(*ax.get_legend_handles_labels(), strict=True)}
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=legend_columns, frameon=False, fontsize=8)
    fig.suptitle("Fresh actors on a saved model's frozen Eq. 20 weights: score against refit steps")
    fig.tight_layout(rect=(0, (legend_inches + 0.1) / height, 1, 1))
    with whole_file(png) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--task", default="M3")
    parser.add_argument("--checkpoint", type=Path, action="append", default=[])
    parser.add_argument("--refit", default=",".join(REFITS), help=f"comma-separated kinds among {REFITS}")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--eval-at", default="100000,300000", help="comma-separated steps at which to evaluate")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=RESULTS, help="the JSON the rows are merged into")
    parser.add_argument("--plot", type=Path, metavar="PNG", help="then draw the JSON's rows (module docstring) here")
    parser.add_argument("--plot-steps", type=Path, metavar="PNG", help="then draw each refit's score against its steps")
    parser.add_argument("--actor-net-arch", metavar="64,64", help="the fresh actor's hidden layers (default: the run's)")
    parser.add_argument("--actor-learning-rate", type=float, help="the fresh actor's Adam step size (default: the run's)")
    args = parser.parse_args()
    net_arch = [int(width) for width in args.actor_net_arch.split(",")] if args.actor_net_arch else None
    lr = args.actor_learning_rate
    kinds = [kind for kind in args.refit.split(",") if kind]  # --refit '': the saved actor's figures only
    unknown = sorted(set(kinds) - set(REFITS))
    if unknown:
        parser.error(f"--refit {','.join(unknown)}: unknown; use some of {','.join(REFITS)}")
    eval_at = sorted({int(step) for step in args.eval_at.split(",")} | {args.steps})
    th.set_num_threads(1)
    if not args.checkpoint and args.plot is None and args.plot_steps is None:
        parser.error("nothing to do: give --checkpoint (a model to probe), --plot or --plot-steps (draw the JSON's rows)")
    for path, model in saved_models(args.checkpoint, args.env, args.task):
        key = f"{args.env}-{args.task}-{path.stem}-step{model.num_timesteps}"
        results = json.loads(args.out.read_text()) if args.out.exists() else {}
        row = results.get(key, {"checkpoint": path.name, "step": model.num_timesteps})
        adv, expert_rows = eq20_scores(model), model.union_buffer.source == SOURCE_EXPERT
        kept, row["split"] = split_rows(model, adv)
        print(json.dumps({"split": path.name, **row["split"]}), flush=True)
        if "leak" not in row:
            row["leak"] = leak_figures(model, adv, args.env)
            print(json.dumps({"leak": path.name, **row["leak"]}), flush=True)
        if "ess" not in row:
            row["ess"] = batch_ess(model, adv)
            print(json.dumps({"ess": path.name, **row["ess"]}), flush=True)
        if "ess_by_kind" not in row:
            row["ess_by_kind"] = {kind: batch_ess(model, refit_scores(adv, expert_rows, kind, kept)) for kind in ESS_KINDS}
            print(json.dumps({"ess_by_kind": path.name, **row["ess_by_kind"]}), flush=True)
        fast = fast_rows(model, args.env)
        if fast is not None and "fast_by_kind" not in row:
            row["fast_by_kind"] = {
                kind: fast_share(model, refit_scores(adv, expert_rows, kind, kept, fast), fast)
                for kind in (*ESS_KINDS, "eq20-episodes-even-fast", "eq20-episodes-even-slow")
            }
            print(json.dumps({"fast_by_kind": path.name, **row["fast_by_kind"]}), flush=True)
        if "saved" not in row:
            row["saved"] = evaluate(model, args.env, args.episodes)
            print(json.dumps({"saved": path.name, **row["saved"]}), flush=True)
        merge_row(args.out, key, row)
        masks = (expert_rows, kept, fast)
        for kind in kinds:
            figures = refit(model, adv, masks, kind, args.steps, eval_at, args.env, args.episodes, net_arch, lr)
            name = refit_key(kind, net_arch, lr)
            row[name] = {**row.get(name, {}), **figures}
            merge_row(args.out, key, row)
    if args.plot is not None:
        plot(json.loads(args.out.read_text()), args.plot)
    if args.plot_steps is not None:
        plot_steps(json.loads(args.out.read_text()), args.plot_steps)


if __name__ == "__main__":
    main()
