"""Per-seed learning curves of DemoDICE with and without the BC term on D^E (``expert_bc_coef``), one line per run.

Reads claim-format JSON (``research.claim_cells``) from the folders given, keeps one env and task, and names each
line by its label's settings and seed, so two seeds of one setting stay two lines (a mean would hide a late fall):

    python -m research.bc_term_curves research/results/bc_term research/results/hc_start research/results/frozen_c \
        --env HalfCheetah-v5 --out research/results/bc_term/halfcheetah.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from sb3_demodice.files import whole_file

#: Short names of the ``@key=value`` overrides in a label, in the order they are shown.
SHORT = {
    "discriminator_gradient_penalty": "penalty",
    "gamma": "gamma",
    "learning_rate": "actor lr",
    "expert_bc_coef": "BC on D^E",
}


def setting_name(result: dict[str, Any]) -> str:
    """``demodice@discriminator_gradient_penalty=0.0@expert_bc_coef=1.0`` -> ``penalty 0.0, BC on D^E 1.0``; a label
    without overrides is ``Table 1``."""
    overrides = dict(part.split("=", 1) for part in result["label"].split("@")[1:])
    return ", ".join(f"{SHORT.get(key, key)} {value}" for key, value in overrides.items()) or "Table 1"


def line_name(result: dict[str, Any]) -> str:
    """A run's line in the figure: its :func:`setting_name` and seed, ``penalty 0.0, BC on D^E 1.0, seed 1``."""
    return f"{setting_name(result)}, seed {result['seed']}"


#: Runs whose label sets one of these are left out: they answer other questions (the actor's learning rate, c frozen).
SKIP = ("learning_rate", "pretrain_discriminator_steps")


def runs(folders: list[Path], env: str, task: str) -> list[dict[str, Any]]:
    """The DemoDICE runs of ``env`` and ``task`` in ``folders`` but those that set a :data:`SKIP` key."""
    found = []
    for folder in folders:
        for path in sorted(folder.glob("*.json")):
            result = json.loads(path.read_text())
            if result.get("env") != env or result.get("task") != task or result.get("algo") != "demodice":
                continue
            if any(f"@{key}=" in result["label"] for key in SKIP):
                continue
            found.append(result)
    return found


def figure(found: list[dict[str, Any]], out: Path, title: str) -> Path:
    """One panel, a line per run (:func:`line_name`): a color per setting, a line style per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = sorted({setting_name(run) for run in found})
    styles: tuple[Any, ...] = ("-", "--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)))  # seeds 0-4 apart
    fig, ax = plt.subplots(figsize=(9, 4.8))
    for run in sorted(found, key=line_name):
        color = plt.get_cmap("tab10")(settings.index(setting_name(run)) % 10)
        steps, scores = run["eval"]["timesteps"], run["eval"]["mean_normalized_score"]
        ax.plot(steps, scores, color=color, linestyle=styles[run["seed"] % len(styles)], label=line_name(run), marker=".")
    for level in (0.0, 100.0):
        ax.axhline(level, color="gray", linestyle=":", linewidth=0.8)
    ax.set_xlabel("gradient steps")
    ax.set_ylabel("normalized score (10 episodes)")
    ax.set_title(title, fontsize="medium")
    ax.legend(fontsize="small", loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    fig.tight_layout()
    with whole_file(out) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--env", required=True)
    parser.add_argument("--task", default="M3")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    found = runs(args.folders, args.env, args.task)
    if not found:
        raise SystemExit(f"No DemoDICE run of {args.env} {args.task} in {', '.join(map(str, args.folders))}.")
    print(figure(found, args.out, f"{args.env} {args.task}: DemoDICE with and without a BC term on D^E, per seed"))


if __name__ == "__main__":
    main()
