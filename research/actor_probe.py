"""What a saved DemoDICE actor does, on the data and in the env: the actor-side view of a score's fall.

For each ``--checkpoint`` (a model of ``research/claim_cells.py --checkpoints``, whose tasks are built with task
seed 0), on the rows of D^U labelled expert (the expert episodes of D^I and D^E's), each action scaled as training
sees it:

- ``expert_mse``: the mean over rows and action dimensions of (tanh(mean(s)) - a)^2, the deterministic action's
  error on the expert's states; ``expert_nll``: -log pi(a|s), per row, as the actor loss has it (unweighted);
- ``expert_saturated``: the share of recorded expert action entries with |a| > 0.99, and ``policy_saturated`` the
  share of the actor's deterministic entries with |tanh(mean)| > 0.99 on the same states;
- ``mean_at_clamp``: the share of mean entries at the +-7 clamp on those states (no gradient reaches them there);
- ``expert_mse_t{t}``: ``expert_mse`` on the expert rows at step t of their episode (t = 0, 1, 2, 5, 20, 100), where
  the start states are shared by expert and random episodes and only the weights tell their actions apart;

and in the env, ``--episodes`` deterministic and as many sampled episodes from the start states of env seed 0:
``returns`` and ``sampled_returns`` per episode, and, for the deterministic ones, ``max_abs_pitch`` (the torso's
largest |angle|, ``obs[1]`` of HalfCheetah; above pi/2 it is on its back), ``first_flip_step`` (the first step
with |angle| > pi/2, or -1) and ``rollout_saturated`` (the share of action entries with |a| > 0.99 along its own
states); ``kicked_returns``: episodes whose first ``--kick`` actions are sampled and the rest deterministic, i.e.
the deterministic policy started from where a little noise takes it rather than from rest; and, on HalfCheetah
(whose observation is the simulator state less the x position, which its dynamics do not depend on),
``from_expert_reward_per_step``: deterministic episodes of 1000 steps started in D^E's own states at steps 100, 300,
500, 700 and 900 of its episode, as reward per step, against ``expert_reward_per_step``, D^E's own: whether the
actor holds the expert's gait once in it.

``--refit-start N`` then tests the start as the cause: N Adam steps (learning rate 3e-4, batches of 256) of plain
BC on the expert rows of D^U's first 50 steps of each episode only (labels a DemoDICE user does not have: a
diagnostic, not a method), and the deterministic figures again, as ``refit_returns``, ``refit_expert_mse_t*`` and
``refit_from_expert_reward_per_step``; ``--refit-rows later`` does the same steps on the expert rows from step 50 on
instead (more BC on expert labels, without the start), as ``control_*``, and ``--refit-rows expert-data`` on D^E's
own first 50 rows (what a user has: one episode's start), as ``de_refit_*``, and ``--refit-rows start-weighted``
on all of D^U's rows of the first 50 steps, drawn in proportion to Eq. 20's weights (no labels: the start given
its share of the weight, with the method's own choice among its rows), as ``w_refit_*``, and ``--refit-rows
mixed`` on batches half drawn from D^U by Eq. 20's weights, half from D^E (DemoDICE's actor step with a BC term on
D^E beside it, no labels), as ``mix_refit_*``.

    MINARI_DATASETS_PATH=... python -m research.actor_probe --env HalfCheetah-v5 --checkpoint A.zip --checkpoint B.zip
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from research.absorbing_probe import steps_in_episode, union_weights
from sb3_demodice import DemoDICE
from sb3_demodice.common.policies import MEAN_MAX
from sb3_demodice.data.tasks import make_task
from sb3_demodice.data.transitions import SOURCE_EXPERT, Transitions
from sb3_demodice.files import write_text_whole

RESULTS = Path(__file__).parent / "results" / "actor_probe.json"


def data_figures(model: DemoDICE) -> dict[str, float]:
    """The actor against the expert's recorded actions on the union's expert rows (see the module docstring)."""
    rows = th.as_tensor(np.flatnonzero(model.union_data.source == SOURCE_EXPERT))
    batch = model.union_buffer.rows(rows)
    actor = model.policy.actor
    with th.no_grad():
        mean, _ = actor.dist_params(batch.observations)
        nll = -actor.log_prob(batch.observations, batch.actions)
    action = th.tanh(mean)
    error = (action - batch.actions).square().mean(dim=1).numpy()
    at_step = steps_in_episode(model.union_data.episode_ids)[rows.numpy()]
    return {
        "expert_rows": len(rows),
        "expert_mse": float(error.mean()),
        "expert_nll": float(nll.mean()),
        "expert_saturated": float((batch.actions.abs() > 0.99).float().mean()),
        "policy_saturated": float((action.abs() > 0.99).float().mean()),
        "mean_at_clamp": float((mean.abs() >= MEAN_MAX - 1e-6).float().mean()),
        **{f"expert_mse_t{t}": float(error[at_step == t].mean()) for t in (0, 1, 2, 5, 20, 100)},
    }


ROLLOUT_MODES = ("deterministic", "sampled", "kicked")


def rollout_figures(
    model: DemoDICE, env_id: str, episodes: int, kick: int, modes: tuple[str, ...] = ROLLOUT_MODES
) -> dict[str, Any]:
    """Deterministic, sampled and kicked episodes (those of ``modes``) from env seeds 0, 1, ... (the module docstring)."""
    out: dict[str, Any] = {{"deterministic": "returns"}.get(mode, f"{mode}_returns"): [] for mode in modes}
    out.update({key: [] for key in ("max_abs_pitch", "first_flip_step", "rollout_saturated")})
    env = gym.make(env_id)
    for mode in modes:
        th.manual_seed(0)
        for episode in range(episodes):
            obs, _ = env.reset(seed=episode)
            total, pitch, flip, saturated, steps, done = 0.0, 0.0, -1, 0.0, 0, False
            while not done:
                deterministic = mode == "deterministic" or (mode == "kicked" and steps >= kick)
                action, _ = model.predict(obs, deterministic=deterministic)
                pitch = max(pitch, abs(float(obs[1])))
                if flip < 0 and abs(float(obs[1])) > math.pi / 2:
                    flip = steps
                saturated += float((np.abs(action) > 0.99).mean())
                obs, reward, terminated, truncated, _ = env.step(action)
                total, steps, done = total + float(reward), steps + 1, terminated or truncated
            out[{"deterministic": "returns"}.get(mode, f"{mode}_returns")].append(round(total, 1))
            if mode == "deterministic":
                out["max_abs_pitch"].append(round(pitch, 2))
                out["first_flip_step"].append(flip)
                out["rollout_saturated"].append(round(saturated / steps, 3))
    env.close()
    return out


def place_at(env: gym.Env, observation: np.ndarray) -> np.ndarray:
    """Put a reset HalfCheetah env in the state ``observation`` (obs_dim,) shows, at x = 0, and return its observation.

    HalfCheetah's observation is qpos without the x position, then qvel; its dynamics do not depend on x.
    """
    simulator: Any = env.unwrapped
    n_qpos = simulator.model.nq
    simulator.set_state(np.r_[0.0, observation[: n_qpos - 1]], observation[n_qpos - 1 :])
    return simulator._get_obs()


def from_expert_figures(model: DemoDICE, env_id: str) -> dict[str, Any]:
    """Deterministic episodes started in D^E's states (HalfCheetah only; see the module docstring)."""
    data = model.expert_data
    assert isinstance(data, Transitions)  # main() passes make_task's
    env = gym.make(env_id)
    per_step = []
    for start in (100, 300, 500, 700, 900):
        env.reset(seed=start)
        obs, total = place_at(env, data.observations[start]), 0.0
        for _ in range(1000):
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, *_ = env.step(action)
            total += float(reward)
        per_step.append(round(total / 1000, 2))
    env.close()
    return {"from_expert_reward_per_step": per_step, "expert_reward_per_step": round(float(data.rewards.mean()), 2)}


#: ``--refit-rows``: the union's rows each refit trains on, and the prefix of its figures.
REFITS = {"start": "refit", "later": "control", "expert-data": "de_refit", "start-weighted": "w_refit", "mixed": "mix_refit"}


def refit(model: DemoDICE, steps: int, rows_kind: str, first: int = 50) -> None:
    """Plain BC of the actor, in place, on the expert rows among the first ``first`` steps of their episodes
    (``start``), on those after them (``later``), on D^E's first ``first`` rows (``expert-data``), or on all the
    union's rows of the first ``first`` steps drawn in proportion to Eq. 20's weights (``start-weighted``); ``mixed``
    draws half of each batch from all the union's rows by Eq. 20's weights (DemoDICE's own actor step) and half
    uniformly from D^E (a BC(beta=1) term beside it)."""
    at_step = steps_in_episode(model.union_data.episode_ids)
    expert = model.union_data.source == SOURCE_EXPERT
    n_expert_data = len(model.expert_data)  # type: ignore[arg-type]  # the union holds D^E's rows first
    if rows_kind == "expert-data":
        chosen = (np.arange(len(at_step)) < n_expert_data) & (at_step < first)
    elif rows_kind == "start-weighted":
        chosen = at_step < first
    elif rows_kind == "mixed":
        chosen = np.ones(len(at_step), dtype=bool)
    else:
        chosen = expert & ((at_step < first) if rows_kind == "start" else (at_step >= first))
    rows = th.as_tensor(np.flatnonzero(chosen))
    # the rows' draw probabilities: uniform, or Eq. 20's weights (the real rows' part of the buffer's)
    weighted = rows_kind in ("start-weighted", "mixed")
    probs = th.as_tensor(union_weights(model)[2][: len(at_step)][rows.numpy()]) if weighted else None
    actor = model.policy.actor
    optimizer = th.optim.Adam(actor.parameters(), lr=3e-4)
    generator = th.Generator().manual_seed(0)
    for _ in range(steps):
        drawn = (
            rows[th.randint(len(rows), (256,), generator=generator)]
            if probs is None
            else rows[th.multinomial(probs, 256, True, generator=generator)]
        )
        if rows_kind == "mixed":
            drawn = th.cat([drawn[:128], th.randint(n_expert_data, (128,), generator=generator)])
        batch = model.union_buffer.rows(drawn)
        loss = -actor.log_prob(batch.observations, batch.actions).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()


def all_figures(model: DemoDICE, env_id: str, episodes: int, kick: int) -> dict[str, Any]:
    """The data, rollout and (on HalfCheetah) from-expert figures of the module docstring."""
    out = {**data_figures(model), **rollout_figures(model, env_id, episodes, kick)}
    if env_id.startswith("HalfCheetah"):
        out.update(from_expert_figures(model, env_id))
    return out


def saved_models(paths: Sequence[Path], env_id: str, task: str) -> Iterator[tuple[Path, DemoDICE]]:
    """Each saved model of ``research/claim_cells.py --checkpoints`` at ``paths``, on ``task`` built with task seed 0
    (as the runs were), with its buffers built and no update made."""
    if not paths:
        return
    expert, imperfect = make_task(task, env_id, seed=0)
    for path in paths:
        model = DemoDICE.load(path, env=env_id, expert_data=expert, imperfect_data=imperfect)
        model.learn(0, reset_num_timesteps=False)  # builds the buffers; no update
        yield path, model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--task", default="M3")
    parser.add_argument("--checkpoint", type=Path, action="append", required=True)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--kick", type=int, default=10, help="sampled actions at the start of a kicked episode")
    parser.add_argument("--refit-start", type=int, default=0, metavar="N", help="then N steps of BC on the starts")
    parser.add_argument("--refit-rows", choices=sorted(REFITS), default="start", help="which rows the refit trains on")
    args = parser.parse_args()
    th.set_num_threads(1)
    for path, model in saved_models(args.checkpoint, args.env, args.task):
        row = {"checkpoint": path.name, "step": model.num_timesteps, **all_figures(model, args.env, args.episodes, args.kick)}
        if args.refit_start:
            refit(model, args.refit_start, args.refit_rows)
            prefix = REFITS[args.refit_rows]
            row[f"{prefix}_steps"] = args.refit_start
            again = all_figures(model, args.env, args.episodes, args.kick)
            keep = ("returns", "expert_mse_t0", "expert_mse_t100", "expert_mse", "from_expert_reward_per_step")
            row.update({f"{prefix}_{key}": again[key] for key in keep if key in again})
        row = {k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}
        print(json.dumps(row), flush=True)
        results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
        key = f"{args.env}-{args.task}-{path.stem}-step{model.num_timesteps}"
        results[key] = {**results.get(key, {}), **row}
        write_text_whole(RESULTS, json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
