"""The paper's claim (Figure 1) at larger budgets: where every BC(beta) fails on M3, DemoDICE reaches the expert.

The v2 grid, on the datasets ``sb3-demodice collect`` writes (sampled expert actions, gated experts):
envs Pendulum-v1, InvertedPendulum-v5, InvertedDoublePendulum-v5, HalfCheetah-v5 (plus Hopper-v5 and Walker2d-v5
where their datasets are stored) x tasks M1, M3 x DemoDICE, ISW-BC, BC(beta) for beta in {0, 0.5, 1}, and
ValueDICE and BCND on M3 only; DemoDICE's two factors (its discriminator penalty and gamma) as variants on M3;
seeds 0-4. Networks and hyperparameters: each env's zoo_configs entry ([64, 64], Table 1 but the actor's learning
rate, 3e-4); ``--wide`` adds the paper's [256, 256] on HalfCheetah-v5 M3 and InvertedDoublePendulum-v5 M3.
Budgets: 300k gradient steps on M3, 100k on M1, 1e6 for DemoDICE and BC(beta=0) on HalfCheetah-v5 M3, an
evaluation (10 episodes) every 10k steps, so every run is also a budget study.

The runs are a :mod:`sb3_demodice.zoo.sweep` sweep (one JSON per run under benchmarks/results/claim/, finished runs
skipped: it resumes where it stopped); the seeds of a cell train as one batched run (``--standalone``: one by one).

    python benchmarks/claim.py --plan                         # member-updates and hours, per algorithm
    python benchmarks/claim.py --envs Pendulum-v1 --tasks M3  # a part of the grid (resumable)
    python benchmarks/claim.py --table                        # claim.md + budget.png from the results
    python benchmarks/claim.py --table --results-dir A --also B  # the same for other folders, written into A
    python benchmarks/claim.py --table --budgets 100k,150k,200k  # the claim table at other budgets
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_demodice.files import replace_marked, write_text_whole
from sb3_demodice.zoo.sweep import LAST_K, RunSpec, Sweep, parse_seeds, run_sweep

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results" / "claim"
ENVS = ("Pendulum-v1", "InvertedPendulum-v5", "InvertedDoublePendulum-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
BC_BETAS = (0, 0.5, 1)
#: Gradient steps per task; an evaluation every EVAL_FREQ.
BUDGET = {"M1": 100_000, "M3": 300_000}
LONG_BUDGET = 1_000_000
LONG_CELL = ("HalfCheetah-v5", "M3", ("demodice", "bc@beta=0"))
EVAL_FREQ = 10_000
#: The budgets of the claim table: a run's score at budget b is the mean of its last LAST_K evaluations up to b
#: (20k and 30k: the earlier grid's budgets).
CHECKPOINTS = (20_000, 30_000, 50_000, 100_000, 300_000, 1_000_000)
WIDE_CELLS = (("HalfCheetah-v5", "M3"), ("InvertedDoublePendulum-v5", "M3"))
WIDE = "policy_kwargs=dict(net_arch=[256, 256])"


def horizon_gamma(env: str) -> float:
    """gamma = 1 - 1/T for the env's time limit T (0.999 for 1000-step episodes, 0.995 for Pendulum-v1's 200)."""
    steps = gym.spec(env).max_episode_steps
    if not steps:
        raise ValueError(f"{env} has no time limit: gamma = 1 - 1/T needs one.")
    return round(1.0 - 1.0 / steps, 6)


#: DemoDICE's factor variants on M3, by name: the ``@key=value`` overrides of each for an env.
VARIANTS: dict[str, Callable[[str], str]] = {
    "penalty=0.1": lambda env: "@discriminator_gradient_penalty=0.1",
    "penalty=0": lambda env: "@discriminator_gradient_penalty=0.0",
    "gamma=1-1/T": lambda env: f"@gamma={horizon_gamma(env)}",
    "penalty=0.1,gamma=1-1/T": lambda env: f"@discriminator_gradient_penalty=0.1@gamma={horizon_gamma(env)}",
    "penalty=0,gamma=1-1/T": lambda env: f"@discriminator_gradient_penalty=0.0@gamma={horizon_gamma(env)}",
    "action-scaled c": lambda env: "@discriminator_action_input=scaled",
    "BC on D^E": lambda env: "@expert_bc_coef=1.0",
    "penalty=0.1,BC on D^E": lambda env: "@discriminator_gradient_penalty=0.1@expert_bc_coef=1.0",
    "penalty=0,gamma=1-1/T,BC on D^E": lambda env: (
        f"@discriminator_gradient_penalty=0.0@gamma={horizon_gamma(env)}@expert_bc_coef=1.0"
    ),
}


#: Options run outside the grid (with ``research.claim_cells``), named in the tables as the grid's variants are.
NAMED_OPTIONS: dict[str, Callable[[str], str]] = {
    "penalty=0.1,episode split": lambda env: "@discriminator_gradient_penalty=0.1@episode_split_every=10000",
    "penalty=0.1,episode split,warm-up": lambda env: (
        "@discriminator_gradient_penalty=0.1@episode_split_every=10000@episode_split_warmup=10000"
    ),
}


def variant_label(algo: str, env: str) -> str:
    """A sweep entry's label with env-specific values named by their rule: ``demodice@gamma=0.999`` ->
    ``demodice (gamma=1-1/T)``; one at the paper's width gets ``[256, 256]`` in its name (``demodice ([256, 256])``,
    ``demodice (penalty=0.1,episode split, [256, 256])``, ``bc@beta=0 [256, 256]``); any other entry stays as it is."""
    if algo.endswith(f"@{WIDE}"):
        base = variant_label(algo.removesuffix(f"@{WIDE}"), env)
        if base == "demodice":
            return "demodice ([256, 256])"
        return f"{base[:-1]}, [256, 256])" if base.startswith("demodice (") else f"{base} [256, 256]"
    for name, overrides in {**VARIANTS, **NAMED_OPTIONS}.items():
        if algo == f"demodice{overrides(env)}":
            return f"demodice ({name})"
    return algo


def cell_algos(env: str, task: str, wide: bool) -> list[tuple[str, int]]:
    """The sweep entries of one (env, task) cell with their budgets."""
    algos = ["demodice", "iswbc", *(f"bc@beta={beta}" for beta in BC_BETAS)]
    if task == "M3":
        algos += ["valuedice", "bcnd", *(f"demodice{variant(env)}" for variant in VARIANTS.values())]
    long = (env, task) == LONG_CELL[:2]
    entries = [(algo, LONG_BUDGET if long and algo in LONG_CELL[2] else BUDGET[task]) for algo in algos]
    if wide and (env, task) in WIDE_CELLS:
        entries += [(f"{algo}@{WIDE}", BUDGET[task]) for algo in ("demodice", "bc@beta=0", "bc@beta=1")]
    return entries


def build_grid(envs: Iterable[str], tasks: Iterable[str], seeds: list[int], wide: bool) -> list[RunSpec]:
    return [
        RunSpec(algo, env, task, seed, n_timesteps=steps, eval_freq=EVAL_FREQ)
        for env in envs
        for task in tasks
        for algo, steps in cell_algos(env, task, wide)
        for seed in seeds
    ]


#: Updates/s of one standalone run at [64, 64], batch 256, one thread, training only, on this project's 2-core CPU
#: when quiet; the batched path's measured speed-up (``benchmarks/results/throughput_batched.json``) multiplies them.
UPDATES_PER_SECOND = {"demodice": 94.0, "iswbc": 171.0, "valuedice": 126.0, "bcnd": 280.0, "bc": 489.0}
BATCHED_K = 8


def batched_speedups(path: Path = ROOT / "results" / "throughput_batched.json") -> dict[str, float]:
    """Aggregate member-updates per CPU-second at K = BATCHED_K over one standalone run, per algorithm measured at
    [64, 64] (CPU time: the ratio does not depend on what else shares the CPU)."""
    if not path.is_file():
        return {}
    rows = json.loads(path.read_text()).get("batched", [])
    return {
        row["algo"].lower(): float(row["K"][str(BATCHED_K)]["ratio_cpu"])
        for row in rows
        if row.get("net_arch") == [64, 64] and str(BATCHED_K) in row.get("K", {})
    }


def plan(grid: list[RunSpec], rates: dict[str, float], workers: int) -> str:
    """The compute plan: runs, member-updates and hours per algorithm (one worker per core), as text."""
    by_algo: dict[str, list[float]] = defaultdict(lambda: [0, 0.0, 0.0])
    for spec in grid:
        rate = rates[spec.base_algo] / (16.0 if WIDE in spec.algo else 1.0)  # [256, 256]: ~16x the flops of [64, 64]
        row = by_algo[spec.base_algo]
        row[0] += 1
        row[1] += spec.n_timesteps or 0
        row[2] += (spec.n_timesteps or 0) / rate / 3600
    lines = ["| algorithm | runs | member-updates | hours (1 core) |", "|---|---|---|---|"]
    for algo, (runs, updates, hours) in sorted(by_algo.items()):
        lines.append(f"| {algo} | {runs:.0f} | {updates / 1e6:.1f}M | {hours:.1f} |")
    total_updates = sum(row[1] for row in by_algo.values())
    total = sum(row[2] for row in by_algo.values())
    lines.append(f"| all | {len(grid)} | {total_updates / 1e6:.1f}M | {total:.1f} ({total / workers:.1f} on {workers}) |")
    return "\n".join(lines)


def score_at(result: dict[str, Any], budget: int, last_k: int = LAST_K) -> float | None:
    """Mean normalized score of the last ``last_k`` evaluations at or before ``budget``; None if the run stopped
    before reaching it."""
    steps = np.asarray(result["eval"]["timesteps"])
    if len(steps) == 0 or steps[-1] < budget:
        return None
    means = np.asarray(result["eval"]["mean_normalized_score"])[steps <= budget]
    return float(means[-last_k:].mean())


#: (mean, s.e., n) of a cell's runs at one budget.
Stat = tuple[float, float, int]


def parse_budgets(text: str) -> tuple[int, ...]:
    """Budgets from ``"20k,150k,1e6,50000"`` (gradient steps, k for thousands), ascending, without repeats."""
    budgets = set()
    for item in filter(None, (part.strip().lower() for part in text.split(","))):
        try:
            steps = float(item[:-1]) * 1000 if item.endswith("k") else float(item)
        except ValueError:
            raise ValueError(
                f"--budgets: {item!r} is not a number of gradient steps; write e.g. 150k, 150000 or 1e6."
            ) from None
        if steps <= 0 or steps % 1000:
            raise ValueError(
                f"--budgets: {item!r} is not a positive multiple of 1000 gradient steps (the table names them in k)."
            )
        budgets.add(int(steps))
    if not budgets:
        raise ValueError("--budgets: no budget given; write e.g. --budgets 50k,100k,300k.")
    return tuple(sorted(budgets))


def cell_stat(runs: list[dict[str, Any]], budget: int) -> Stat | None:
    """(mean, s.e., n) over the seeds that reached ``budget``; None if none did."""
    scores = [s for s in (score_at(run, budget) for run in runs) if s is not None]
    if not scores:
        return None
    se = float(np.std(scores, ddof=1) / np.sqrt(len(scores))) if len(scores) > 1 else 0.0
    return float(np.mean(scores)), se, len(scores)


def bcnd_schedule(result: dict[str, Any]) -> int:
    """The gradient steps a BCND run is scheduled for, K * M * L (its ``n_policies``, ``n_iterations`` and
    ``policy_steps``); its last evaluation's step where ``policy_steps`` is not recorded."""
    conf = result.get("config", {})
    if "policy_steps" in conf:
        return int(conf["n_policies"] * conf["n_iterations"] * conf["policy_steps"])
    return int(result["eval"]["timesteps"][-1])


def bcnd_stat(labels: dict[str, list[dict[str, Any]]], budget: int) -> Stat | None:
    """BCND at ``budget``: its runs (``bcnd`` and ``bcnd@...`` labels) whose schedule ends there. BCND's budget is
    its schedule (M iterations of K * L steps), so a run's score midway through a longer schedule is not BCND at a
    smaller budget."""
    runs = [run for label, group in labels.items() if label.split("@")[0] == "bcnd" for run in group]
    return cell_stat([run for run in runs if bcnd_schedule(run) == budget], budget)


def verdict(demodice: Stat | None, best_bc: Stat | None) -> str:
    """The claim at one budget: where the best BC(beta) is below 60 (BC fails), DemoDICE must reach 80 and lead by 20."""
    if demodice is None or best_bc is None:
        return "not run"
    if best_bc[0] >= 60:
        return "BC does not fail"
    return "holds" if demodice[0] >= 80 and demodice[0] >= best_bc[0] + 20 else "fails"


def _fmt(stat: Stat | None, remark: str = "") -> str:
    """``mean ± s.e. (n=k)``, with ``remark`` inside the brackets after the count (``(n=5, holds)``); "-" for None."""
    return "-" if stat is None else f"{stat[0]:.1f} ± {stat[1]:.1f} (n={stat[2]}{f', {remark}' if remark else ''})"


def data_of(result: dict[str, Any]) -> tuple[str, str] | None:
    """The (D^E, D^I) fingerprints a run trained on; None for a run that does not record them."""
    data = result.get("data")
    if not data:
        return None
    return data["expert_data"]["fingerprint"], data["imperfect_data"]["fingerprint"]


def cells_of(results: list[dict[str, Any]], task: str) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """env -> label (variants named by their rule, :func:`variant_label`) -> the runs on ``task``.

    Raises ValueError if the runs of one cell trained on different data (their fingerprints differ): a table row
    compares methods on one data set."""
    cells: dict[str, dict[str, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    seen: dict[str, set[tuple[str, str]]] = defaultdict(set)
    for result in results:
        if result["task"] == task:
            cells[result["env"]][variant_label(result.get("label", result["algo"]), result["env"])].append(result)
            if (data := data_of(result)) is not None:
                seen[result["env"]].add(data)
    for env, data_sets in seen.items():
        if len(data_sets) > 1:
            names = ", ".join(f"D^E {expert} / D^I {imperfect}" for expert, imperfect in sorted(data_sets))
            raise ValueError(
                f"The {env} {task} runs trained on {len(data_sets)} data sets ({names}): one table compares methods on "
                "one data set. Keep each data set's runs in their own results folder and build a table per folder."
            )
    return cells


def best_bc(labels: dict[str, list[dict[str, Any]]], budget: int) -> tuple[Stat, str] | None:
    """The BC(beta) with the highest mean at ``budget`` and its label; None if none reached it."""
    bcs = [
        (stat, label) for label, runs in labels.items() if label.startswith("bc@beta=") and (stat := cell_stat(runs, budget))
    ]
    return max(bcs, key=lambda item: item[0][0], default=None)


def claim_table(results: list[dict[str, Any]], task: str = "M3", budgets: Sequence[int] = CHECKPOINTS) -> str:
    """Per env and each of ``budgets``: DemoDICE (paper settings) and its variants vs the best BC(beta), ISW-BC,
    ValueDICE, BCND."""
    cells = cells_of(results, task)
    header = "| env | budget | DemoDICE | best BC(beta) | ISW-BC | ValueDICE | BCND | claim | DemoDICE variants |"
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for env in sorted(cells):
        labels = cells[env]
        for budget in budgets:
            demodice = cell_stat(labels.get("demodice", []), budget)
            best = best_bc(labels, budget)
            others = [cell_stat(labels.get(name, []), budget) for name in ("iswbc", "valuedice")] + [bcnd_stat(labels, budget)]
            bc_fails = best[0] if best is not None and best[0][0] < 60 else None  # then each variant gets a verdict
            variants = [
                f"{label[len('demodice (') : -1]} {_fmt(stat, verdict(stat, bc_fails) if bc_fails else '')}"
                for label, runs in sorted(labels.items())
                if label.startswith("demodice (") and (stat := cell_stat(runs, budget))
            ]
            if demodice is None and best is None and not variants:
                continue
            best_text = "-" if best is None else f"{_fmt(best[0])} {best[1].removeprefix('bc@')}"
            row = [env, f"{budget // 1000}k", _fmt(demodice), best_text, *map(_fmt, others)]
            row += [verdict(demodice, best[0] if best else None), "; ".join(variants) or "-"]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


#: The README's short claim table and docs/reproduction-v2.md's full one, regenerated by ``--table`` from the
#: published results folder.
SUMMARY_BEGIN = "<!-- claim-summary:begin (generated by benchmarks/claim.py --table) -->"
SUMMARY_END = "<!-- claim-summary:end -->"
TABLE_BEGIN = "<!-- claim-table:begin (generated by benchmarks/claim.py --table) -->"
TABLE_END = "<!-- claim-table:end -->"
SUMMARY_BUDGET = 30_000


def longest_budget(labels: dict[str, list[dict[str, Any]]]) -> str:
    """The largest budget of :data:`CHECKPOINTS` that Table 1's DemoDICE and a BC(beta) both reached: their means,
    the best BC(beta)'s label and the verdict there, e.g. ``300k: 90.8 vs 51.5 beta=0.5, holds``; "-" if none."""
    for budget in reversed(CHECKPOINTS):
        paper, top = cell_stat(labels.get("demodice", []), budget), best_bc(labels, budget)
        if paper is not None and top is not None:
            best, label = top
            return f"{budget // 1000}k: {paper[0]:.1f} vs {best[0]:.1f} {label.removeprefix('bc@')}, {verdict(paper, best)}"
    return "-"


def summary_table(results: list[dict[str, Any]], budget: int = SUMMARY_BUDGET, task: str = "M3") -> str:
    """Per env at ``budget``: DemoDICE at the paper's settings and without the discriminator penalty, the best
    BC(beta), and the claim's verdict for each DemoDICE; then both at the longest budget run (README size)."""
    cells = cells_of(results, task)
    lines = [
        f"| env ({task}, {budget // 1000}k updates) | DemoDICE (Table 1) | DemoDICE (penalty=0) | best BC(beta) | claim "
        "| longest budget: DemoDICE (Table 1) vs best BC(beta), claim |",
        "|---|---|---|---|---|---|",
    ]
    for env in sorted(cells):
        labels = cells[env]
        paper = cell_stat(labels.get("demodice", []), budget)
        no_penalty = cell_stat(labels.get("demodice (penalty=0)", []), budget)
        top = best_bc(labels, budget)
        if paper is None or top is None:
            continue
        best, best_label = top
        verdicts = verdict(paper, best) + (" (Table 1)" if best[0] < 60 else "")
        if no_penalty is not None and verdict(no_penalty, best) != verdict(paper, best):
            verdicts += f"; {verdict(no_penalty, best)} (penalty=0)"
        row = [env, _fmt(paper), _fmt(no_penalty), f"{_fmt(best)} {best_label.removeprefix('bc@')}", verdicts]
        row.append(longest_budget(labels))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def write_outputs(results_dir: Path, also: Sequence[Path] = (), budgets: Sequence[int] = CHECKPOINTS) -> None:
    """claim.md (the claim table on M3 and M1 at ``budgets``) and budget.png (every cell's curves) in ``results_dir``,
    from its runs and those in the folders ``also`` (the README's and docs' tables are updated from the published
    folder alone)."""
    from sb3_demodice.zoo.plots import load_results, plot_curves

    results = load_results([results_dir, *also])
    for result in results:
        result["label"] = variant_label(result.get("label", result["algo"]), result["env"])
    tasks = [task for task in ("M3", "M1") if any(result["task"] == task for result in results)]
    text = "\n\n".join(f"### {task}\n\n{claim_table(results, task, budgets)}" for task in tasks)
    note = (
        f"Score at a budget: mean of the last {LAST_K} evaluations up to it, mean ± s.e. over the seeds that reached it. "
        "Claim: where the best BC(beta) is below 60, DemoDICE (the paper's settings) reaches 80 and leads it by 20. "
        "BCND at a budget: its runs whose schedule (M iterations of K x L steps) ends there."
    )
    variants_note = " Where it is below 60, each DemoDICE variant's verdict by the same rule is in its brackets."
    write_text_whole(results_dir / "claim.md", f"{text}\n\n{note}{variants_note}\n")
    figure = plot_curves(results, results_dir / "budget.png", "Normalized score against gradient steps (v2 grid)")
    long_env = LONG_CELL[0]  # the budget study's env alone, its curves readable at full length
    if any(result["env"] == long_env and result["eval"]["timesteps"][-1] > 30_000 for result in results):
        plot_curves(
            [result for result in results if result["env"] == long_env],
            results_dir / "budget_halfcheetah.png",
            f"{long_env}: normalized score against gradient steps",
        )
    updated = []
    if results_dir.resolve() == RESULTS.resolve() and not also:
        pages = [
            (ROOT.parent / "README.md", f"{summary_table(results)}\n\n{note}", SUMMARY_BEGIN, SUMMARY_END),
            (ROOT.parent / "docs" / "reproduction-v2.md", f"{text}\n\n{note}{variants_note}", TABLE_BEGIN, TABLE_END),
        ]
        updated = [path.name for path, block, begin, end in pages if replace_marked(path, block, begin, end)]
    print(f"{text}\n\n{note}{variants_note}\nfigure: {figure}\nupdated: {', '.join(updated) or 'nothing'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default=",".join(ENVS))
    parser.add_argument("--tasks", default="M1,M3")
    parser.add_argument("--seeds", default="0-4")
    parser.add_argument("--algos", default=None, help="only these sweep entries (comma-separated), e.g. demodice,bc@beta=0")
    parser.add_argument("--wide", action="store_true", help="add [256, 256] runs on HalfCheetah-v5 and IDP M3")
    parser.add_argument("--results-dir", type=Path, default=RESULTS)
    parser.add_argument(
        "--also", type=Path, action="append", default=[], help="with --table: another results folder read into the table"
    )
    parser.add_argument("-f", "--log-folder", type=Path, default=Path("logs/claim"), help="rl-zoo log folders")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--standalone", action="store_true", help="one run per seed instead of one batched run per cell")
    parser.add_argument("--plan", action="store_true", help="print the compute plan; run nothing")
    parser.add_argument("--table", action="store_true", help="only rebuild claim.md and budget.png from the JSON")
    parser.add_argument(
        "--budgets",
        default=",".join(f"{budget // 1000}k" for budget in CHECKPOINTS),
        help="the claim table's budgets, e.g. 50k,150k,1e6 (default: %(default)s)",
    )
    args = parser.parse_args()
    try:
        budgets = parse_budgets(args.budgets)
    except ValueError as error:
        parser.error(str(error))
    if args.table:
        write_outputs(args.results_dir, args.also, budgets)
        return
    grid = build_grid(args.envs.split(","), args.tasks.split(","), parse_seeds(args.seeds), args.wide)
    if args.algos:
        grid = [spec for spec in grid if spec.algo in args.algos.split(",")]
    if args.plan:
        speedups = batched_speedups()
        rates = {
            algo: rate * (1.0 if args.standalone else speedups.get(algo, 1.0)) for algo, rate in UPDATES_PER_SECOND.items()
        }
        print(plan(grid, rates, args.workers))
        return
    sweep = Sweep(grid, args.results_dir, args.log_folder)
    written = run_sweep(sweep, workers=args.workers, batched=not args.standalone)
    print(f"{len(written)} runs done, {len(sweep.skipped)} skipped (finished before); results in {args.results_dir}")
    write_outputs(args.results_dir, budgets=budgets)


if __name__ == "__main__":
    main()
