"""research/bc_term_curves.py: one line per run, named by its settings and seed, other questions' runs left out."""

from __future__ import annotations

import json
from pathlib import Path

from research import bc_term_curves


def write(folder: Path, label: str, seed: int, env: str = "HalfCheetah-v5", algo: str = "demodice") -> None:
    result = {
        "env": env, "task": "M3", "algo": algo, "label": label, "seed": seed,
        "eval": {"timesteps": [10_000, 20_000], "mean_normalized_score": [90.0, 5.0]},
    }  # fmt: skip
    (folder / f"{label}__{env}__M3__seed{seed}.json").write_text(json.dumps(result))


def test_lines_are_named_by_settings_and_seed(tmp_path: Path) -> None:
    write(tmp_path, "demodice", 0)
    write(tmp_path, "demodice@discriminator_gradient_penalty=0.0@gamma=0.999@expert_bc_coef=1.0", 1)
    write(tmp_path, "demodice@learning_rate=3.0e-5", 0)  # another question
    write(tmp_path, "demodice@pretrain_discriminator_steps=30000", 0)  # another question
    write(tmp_path, "bc@beta=1", 0, algo="bc")
    write(tmp_path, "demodice", 0, env="Pendulum-v1")
    names = sorted(map(bc_term_curves.line_name, bc_term_curves.runs([tmp_path], "HalfCheetah-v5", "M3")))
    assert names == ["Table 1, seed 0", "penalty 0.0, gamma 0.999, BC on D^E 1.0, seed 1"]
