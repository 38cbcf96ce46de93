"""Where a saved Pendulum-v1 DemoDICE actor fails: does it not swing up, or swing up and spin past the top?

For each ``--checkpoint`` (a model of ``research/claim_cells.py --checkpoints``, tasks built with task seed 0), the
deterministic episodes of the claim's evaluation (``--episodes`` from one vector env seeded 1000 + the run's seed, as
``claim_cells`` evaluates), and per episode: ``returns``, ``max_abs_velocity`` (the largest |theta-dot|, ``obs[2]``;
Pendulum-v1 clips it at 8) and ``end_abs_velocity`` (its mean over the last :data:`END` steps: near 0 when the
pendulum is held up, large when it still spins). ``spinning`` counts the episodes that end above :data:`SPIN` rad/s.
Once per model, ``expert_rows_fast`` and ``non_expert_rows_fast``: the share of D^U's expert and non-expert rows
with |theta-dot| >= :data:`research.refit_probe.FAST` (:func:`research.refit_probe.fast`; labels serve the report
only).

    MINARI_DATASETS_PATH=... python -m research.pendulum_spin --checkpoint A.zip --checkpoint B.zip
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from research.actor_probe import saved_models
from research.refit_probe import fast
from sb3_demodice import DemoDICE
from sb3_demodice.data.transitions import SOURCE_EXPERT
from sb3_demodice.files import write_text_whole

RESULTS = Path(__file__).parent / "results" / "pendulum_spin.json"
#: The steps at an episode's end over which ``end_abs_velocity`` is averaged.
END = 50
#: An episode ending above this mean |theta-dot| (rad/s) still spins; one held up ends near 0.
SPIN = 3.0


def spin_figures(velocities: list[np.ndarray]) -> dict[str, Any]:
    """Per episode, its angular velocities (T,) each -> ``max_abs_velocity``, ``end_abs_velocity`` and ``spinning``."""
    peak = [round(float(np.abs(v).max()), 2) for v in velocities]
    end = [round(float(np.abs(v[-END:]).mean()), 2) for v in velocities]
    return {"max_abs_velocity": peak, "end_abs_velocity": end, "spinning": int(sum(e > SPIN for e in end))}


def episodes(model: DemoDICE, n: int) -> tuple[list[float], list[np.ndarray]]:
    """``n`` deterministic episodes as ``claim_cells`` evaluates them: (returns, each episode's theta-dot (T,))."""
    venv = make_vec_env("Pendulum-v1", n_envs=1, seed=1000 + (0 if model.seed is None else model.seed))
    obs = np.asarray(venv.reset())  # (1, 3): cos, sin, theta-dot
    returns, velocities = [], []
    for _ in range(n):
        total, trace, done = 0.0, [], False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            trace.append(float(obs[0, 2]))
            next_obs, reward, dones, _ = venv.step(action)
            obs = np.asarray(next_obs)
            total, done = total + float(reward[0]), bool(dones[0])  # a done step's obs is the next episode's reset
        returns.append(round(total, 1))
        velocities.append(np.asarray(trace))
    venv.close()
    return returns, velocities


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, action="append", required=True)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    th.set_num_threads(1)
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    for path, model in saved_models(args.checkpoint, "Pendulum-v1", "M3"):
        union = model.union_data
        is_fast, expert = fast(union.observations), union.source == SOURCE_EXPERT
        returns, velocities = episodes(model, args.episodes)
        row = {
            "step": model.num_timesteps,
            "returns": returns,
            **spin_figures(velocities),
            "expert_rows_fast": round(float(is_fast[expert].mean()), 4),
            "non_expert_rows_fast": round(float(is_fast[~expert].mean()), 4),
        }
        results[path.stem] = row
        print(json.dumps({path.stem: row}), flush=True)
        write_text_whole(args.out, json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
