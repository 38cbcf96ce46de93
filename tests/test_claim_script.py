"""benchmarks/claim.py: the v2 grid, the score at a budget, and the claim table's verdicts."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest


@pytest.fixture(scope="module")
def claim(load_benchmark: Callable[[str], ModuleType]) -> ModuleType:
    return load_benchmark("claim")


def result(env: str, label: str, seed: int, scores: list[float], task: str = "M3", expert: str = "e0") -> dict[str, Any]:
    steps = [10_000 * (i + 1) for i in range(len(scores))]
    return {
        "env": env, "task": task, "algo": label.split("@")[0], "label": label, "seed": seed,
        "eval": {"timesteps": steps, "mean_normalized_score": scores}, "final_normalized_score": scores[-1],
        "data": {"expert_data": {"fingerprint": expert}, "imperfect_data": {"fingerprint": "i0"}},
    }  # fmt: skip


def test_grid_has_the_cells_budgets_and_variants(claim: ModuleType) -> None:
    grid = claim.build_grid(["HalfCheetah-v5", "Pendulum-v1"], ["M1", "M3"], [0, 1], wide=False)
    algos = {(s.env, s.task, s.algo): s.n_timesteps for s in grid if s.seed == 0}
    assert algos["HalfCheetah-v5", "M3", "demodice"] == 1_000_000 and algos["HalfCheetah-v5", "M3", "bc@beta=0"] == 1_000_000
    assert algos["HalfCheetah-v5", "M3", "bc@beta=1"] == 300_000 and algos["Pendulum-v1", "M1", "demodice"] == 100_000
    assert ("Pendulum-v1", "M1", "valuedice") not in algos and ("Pendulum-v1", "M3", "bcnd") in algos
    # gamma = 1 - 1/T from each env's time limit
    assert ("Pendulum-v1", "M3", "demodice@gamma=0.995") in algos and ("HalfCheetah-v5", "M3", "demodice@gamma=0.999") in algos
    assert claim.variant_label("demodice@gamma=0.995", "Pendulum-v1") == "demodice (gamma=1-1/T)"
    assert claim.variant_label("bc@beta=0", "Pendulum-v1") == "bc@beta=0"
    bc_term = "demodice@discriminator_gradient_penalty=0.0@gamma=0.999@expert_bc_coef=1.0"
    assert ("HalfCheetah-v5", "M3", bc_term) in algos
    assert claim.variant_label(bc_term, "HalfCheetah-v5") == "demodice (penalty=0,gamma=1-1/T,BC on D^E)"
    official_bc = "demodice@discriminator_gradient_penalty=0.1@expert_bc_coef=1.0"
    assert ("Pendulum-v1", "M3", official_bc) in algos
    assert claim.variant_label(official_bc, "Pendulum-v1") == "demodice (penalty=0.1,BC on D^E)"
    assert claim.variant_label(f"demodice@{claim.WIDE}", "HalfCheetah-v5") == "demodice ([256, 256])"
    split = "demodice@discriminator_gradient_penalty=0.1@episode_split_every=10000"  # named, but not in the grid
    assert claim.variant_label(split, "HalfCheetah-v5") == "demodice (penalty=0.1,episode split)"
    wide_split = claim.variant_label(f"{split}@{claim.WIDE}", "Pendulum-v1")
    assert wide_split == "demodice (penalty=0.1,episode split, [256, 256])"
    assert claim.variant_label(f"bc@beta=0.5@{claim.WIDE}", "Pendulum-v1") == "bc@beta=0.5 [256, 256]"
    warm = claim.variant_label(f"{split}@episode_split_warmup=10000", "InvertedPendulum-v5")
    assert warm == "demodice (penalty=0.1,episode split,warm-up)"
    assert not any("episode_split_every" in s.algo for s in grid)
    wide = claim.build_grid(["HalfCheetah-v5"], ["M3"], [0], wide=True)
    assert sum(claim.WIDE in s.algo for s in wide) == 3
    assert all(spec.eval_freq == 10_000 for spec in grid)


def test_score_at_a_budget_averages_the_last_evaluations_up_to_it(claim: ModuleType) -> None:
    run = result("Pendulum-v1", "demodice", 0, [0.0, 10.0, 20.0, 30.0, 40.0, 50.0])
    assert claim.score_at(run, 50_000) == pytest.approx(30.0)  # evaluations at 30k, 40k, 50k
    assert claim.score_at(run, 60_000) == pytest.approx(40.0)
    assert claim.score_at(run, 100_000) is None  # the run stopped before


def test_claim_table_verdicts(claim: ModuleType) -> None:
    results = [
        *(result("Pendulum-v1", "demodice", s, [90.0] * 10) for s in range(3)),
        *(result("Pendulum-v1", "bc@beta=0", s, [40.0] * 10) for s in range(3)),
        *(result("Pendulum-v1", "bc@beta=1", s, [10.0] * 10) for s in range(3)),
        *(result("Reacher-v5", "demodice", s, [90.0] * 10) for s in range(2)),
        *(result("Reacher-v5", "bc@beta=0", s, [85.0] * 10) for s in range(2)),
        *(result("Hopper-v5", "demodice", s, [70.0] * 10) for s in range(2)),
        *(result("Hopper-v5", "bc@beta=0.5", s, [30.0] * 10) for s in range(2)),
        *(result("Hopper-v5", "demodice (penalty=0)", s, [95.0] * 10) for s in range(2)),
    ]
    rows = {tuple(cell.strip() for cell in line.split("|")[1:3]): line for line in claim.claim_table(results).splitlines()}
    pendulum = rows["Pendulum-v1", "100k"]
    assert "| holds |" in pendulum and "40.0 ± 0.0 (n=3) beta=0" in pendulum
    assert "| BC does not fail |" in rows["Reacher-v5", "100k"]
    assert ("Hopper-v5", "20k") in rows and ("Hopper-v5", "30k") in rows  # the earlier grid's budgets
    hopper = rows["Hopper-v5", "50k"]
    assert "| fails |" in hopper and "penalty=0 95.0 ± 0.0 (n=2, holds)" in hopper  # BC fails: the variant's own verdict
    assert "holds)" not in rows["Reacher-v5", "100k"] and "fails)" not in rows["Reacher-v5", "100k"]
    assert ("Pendulum-v1", "300k") not in rows  # no run reached it


def test_bcnd_is_read_at_the_end_of_its_schedule(claim: ModuleType) -> None:
    short = [result("Pendulum-v1", "bcnd", s, [20.0] * 3) for s in range(2)]  # K * M * L = 30k
    long = [result("Pendulum-v1", "bcnd@policy_steps=4000", s, [float(i) for i in range(10)]) for s in range(2)]
    for run in short + long:
        run["config"] = {"n_policies": 5, "n_iterations": 5, "policy_steps": 1200 if run["label"] == "bcnd" else 4000}
    results = [*short, *long, *(result("Pendulum-v1", "bc@beta=0", s, [40.0] * 10) for s in range(2))]
    rows = {line.split("|")[2].strip(): line.split("|")[7].strip() for line in claim.claim_table(results).splitlines()[2:]}
    assert rows["30k"] == "20.0 ± 0.0 (n=2)"  # the 100k schedule's 30k evaluations are not BCND at 30k
    assert rows["50k"] == "-"  # no schedule ends there, though the 100k one passed it
    assert rows["100k"] == "8.0 ± 0.0 (n=2)"  # its evaluations at 80k, 90k and 100k


def test_claim_table_at_the_budgets_asked_for(claim: ModuleType) -> None:
    assert claim.parse_budgets("150k, 50000,1e6,150k,") == (50_000, 150_000, 1_000_000)
    for bad, why in (("15.5k", "multiple of 1000"), ("ten", "not a number"), ("-50k", "multiple of 1000"), (",", "no budget")):
        with pytest.raises(ValueError, match=why):
            claim.parse_budgets(bad)
    results = [
        *(result("Pendulum-v1", "demodice", s, [90.0] * 15) for s in range(2)),
        *(result("Pendulum-v1", "bc@beta=0", s, [40.0] * 15) for s in range(2)),
    ]
    budgets = [line.split("|")[2].strip() for line in claim.claim_table(results, budgets=(150_000, 200_000)).splitlines()[2:]]
    assert budgets == ["150k"]  # no run reached 200k


def test_readme_summary_shows_both_settings_and_their_verdicts(claim: ModuleType) -> None:
    results = [
        *(result("HalfCheetah-v5", "demodice", s, [5.0] * 3) for s in range(3)),
        *(result("HalfCheetah-v5", "demodice@discriminator_gradient_penalty=0.0", s, [88.0] * 3) for s in range(3)),
        *(result("HalfCheetah-v5", "bc@beta=1", s, [40.0] * 3) for s in range(3)),
        *(result("Pendulum-v1", "demodice", s, [85.0] * 10) for s in range(2)),
        *(result("Pendulum-v1", "bc@beta=0", s, [30.0] * 3 + [70.0] * 7) for s in range(2)),
        *(result("Reacher-v5", "bc@beta=0", s, [90.0] * 3) for s in range(2)),  # no DemoDICE run: no row
    ]
    for r in results:
        r["label"] = claim.variant_label(r["label"], r["env"])
    rows = {line.split("|")[1].strip(): line for line in claim.summary_table(results, budget=30_000).splitlines()[2:]}
    assert sorted(rows) == ["HalfCheetah-v5", "Pendulum-v1"]
    assert rows["HalfCheetah-v5"].endswith(
        "| 5.0 ± 0.0 (n=3) | 88.0 ± 0.0 (n=3) | 40.0 ± 0.0 (n=3) beta=1 | fails (Table 1); holds (penalty=0) "
        "| 30k: 5.0 vs 40.0 beta=1, fails |"
    )
    # at 30k BC fails and the claim holds; BC runs on to 100k and does not fail there
    assert rows["Pendulum-v1"].endswith(
        "| - | 30.0 ± 0.0 (n=2) beta=0 | holds (Table 1) | 100k: 85.0 vs 70.0 beta=0, BC does not fail |"
    )


def test_a_cell_of_two_data_sets_is_refused(claim: ModuleType) -> None:
    results = [result("HalfCheetah-v5", "demodice", 0, [5.0] * 3), result("HalfCheetah-v5", "bc@beta=1", 0, [40.0] * 3)]
    assert "HalfCheetah-v5" in claim.claim_table(results)
    results.append(result("HalfCheetah-v5", "bc@beta=0", 0, [5.0] * 3, expert="e1"))
    with pytest.raises(ValueError, match="HalfCheetah-v5 M3 runs trained on 2 data sets.*own results folder"):
        claim.claim_table(results)
    assert "Pendulum-v1" in claim.claim_table([*results[:2], result("Pendulum-v1", "demodice", 0, [80.0] * 3, expert="e1")])


def test_table_reads_the_other_folders_into_the_first(claim: ModuleType, tmp_path: Path) -> None:
    first, other = tmp_path / "first", tmp_path / "other"
    for folder, label in ((first, "demodice"), (other, "bc@beta=1")):
        folder.mkdir()
        run = result("HalfCheetah-v5", label, 0, [5.0 if label == "demodice" else 40.0] * 3)
        run |= {"name": f"{label}__HalfCheetah-v5__M3__seed0", "n_timesteps": 30_000, "last_k": 3}
        (folder / f"{label}.json").write_text(json.dumps(run))
    claim.write_outputs(first, [other])
    table = (first / "claim.md").read_text()
    assert "| HalfCheetah-v5 | 30k | 5.0 ± 0.0 (n=1) | 40.0 ± 0.0 (n=1) beta=1 |" in table
    assert not (other / "claim.md").exists() and (first / "budget.png").exists()
