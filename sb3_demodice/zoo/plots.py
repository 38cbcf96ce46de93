"""Learning curves and tables of sweep results, like the paper's Figure 1.

Curves: normalized score against gradient steps, mean and standard error over seeds, one panel per (env, task),
one line per algorithm entry, one legend below the panels. Tables: the final normalized score (mean of the last
evaluations) as mean +- s.e., one table per env.
Inputs are the sweep's JSON results and/or rl-zoo run folders written by ``sb3-demodice train``.
"""

from __future__ import annotations

import json
import textwrap
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from sb3_demodice.common.extras import require
from sb3_demodice.files import whole_file
from sb3_demodice.zoo.sweep import LAST_K, run_result

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Panel order: the paper's tasks first, anything else after, alphabetically.
TASK_ORDER = ("M1", "M2", "M3", "I1", "I2", "I3", "RB")


def _is_result(data: Any) -> bool:
    return isinstance(data, dict) and "eval" in data and "final_normalized_score" in data


def load_results(paths: Iterable[str | Path], last_k: int = LAST_K) -> list[dict[str, Any]]:
    """Every finished result under ``paths``, once per (label, env, task, seed): sweep JSON files, and rl-zoo run
    folders (any folder with ``evaluations.npz``).

    Folders are searched recursively; a run found both ways counts once (keyed by its run folder). A run folder
    without its final model (``<env>.zip``: killed or still running) is left out, and of several finished runs of
    one seed the latest counts.
    """
    found: dict[str, dict[str, Any]] = {}
    described: set[str] = set()  # run folders a result JSON already stands for (absolute run_dir)
    for path in map(Path, paths):
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist: pass result JSON files, a results folder or rl-zoo log folders.")
        files = [path] if path.is_file() else sorted(path.rglob("*.json"))
        for file in files:
            data = json.loads(file.read_text())
            if _is_result(data):
                found.setdefault(str(file.resolve()), data)
                # published results name their run folder relative to a log folder: that names no folder here
                if data.get("run_dir") and Path(data["run_dir"]).is_absolute():
                    described.add(str(Path(data["run_dir"]).resolve()))
        runs = [] if path.is_file() else sorted(p.parent.resolve() for p in path.rglob("evaluations.npz"))
        for run_dir in runs:
            if str(run_dir) in found or str(run_dir) in described:
                continue
            result = run_result(run_dir, last_k)
            if not (run_dir / f"{result['env']}.zip").is_file():
                print(f"Leaving out {run_dir}: it has no final model {result['env']}.zip (killed or still running).")
                continue
            found[str(run_dir)] = {
                **result,
                "label": result["algo"],
                "_mtime": (run_dir / f"{result['env']}.zip").stat().st_mtime,
            }
    if not found:
        raise ValueError(f"No results found in {[str(p) for p in paths]}.")
    per_seed: dict[tuple[Any, ...], dict[str, Any]] = {}
    for result in sorted(found.values(), key=lambda r: r.get("_mtime", 0.0)):
        key = (result.get("label", result["algo"]), result["env"], str(result["task"]), result["seed"])
        if key in per_seed:
            print(f"Counting seed {key[3]} of {key[:3]} once: the latest of its runs ({result.get('run_dir')}).")
        per_seed[key] = result
    return [{k: v for k, v in result.items() if k != "_mtime"} for result in per_seed.values()]


def _task_key(task: str) -> tuple[int, str]:
    return (TASK_ORDER.index(task), task) if task in TASK_ORDER else (len(TASK_ORDER), str(task))


def group(results: Iterable[dict[str, Any]]) -> dict[tuple[str, str], dict[str, list[dict[str, Any]]]]:
    """(env, task) -> label -> the results of each seed, panels in paper order."""
    grouped: dict[tuple[str, str], dict[str, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for result in results:
        grouped[(result["env"], str(result["task"]))][result.get("label", result["algo"])].append(result)
    return {key: dict(grouped[key]) for key in sorted(grouped, key=lambda k: (k[0], _task_key(k[1])))}


def mean_se(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error over axis 0 (s.e. 0 for a single seed)."""
    n = values.shape[0]
    se = values.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(values.shape[1:])
    return values.mean(axis=0), se


def curve(runs: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gradient steps (T,), mean (T,), s.e. (T,) and seed count (T,) of the normalized score, as far as the longest run.

    Each step's mean and s.e. are over the runs evaluated at it, so where some seeds ran longer than others the curve
    goes on over those alone (its count drops).
    """
    by_step: dict[int, list[float]] = defaultdict(list)
    for run in runs:
        for step, score in zip(run["eval"]["timesteps"], run["eval"]["mean_normalized_score"], strict=True):
            by_step[int(step)].append(float(score))
    steps = sorted(by_step)
    stats = np.array([mean_se(np.array(by_step[step])) for step in steps])  # (T, 2): mean and s.e. per step
    return np.array(steps, dtype=np.int64), stats[:, 0], stats[:, 1], np.array([len(by_step[step]) for step in steps])


#: Opacity of a curve's part where fewer seeds reached than at its start, and that part's legend entry.
FEWER_SEEDS_ALPHA, FEWER_SEEDS_LABEL = 0.4, "fainter lines: fewer seeds"


#: Characters of the figure title per inch of figure width (matplotlib's "large" suptitle, ~14 pt).
TITLE_CHARS_PER_INCH = 8
#: Height of one line of that title, in inches (14 pt plus line spacing).
TITLE_INCHES_PER_LINE = 0.28
#: A legend entry's width: its line and padding, plus its label at this many inches per character (small font).
LEGEND_ENTRY_INCHES, LEGEND_INCHES_PER_CHAR = 0.7, 0.07
#: The narrowest figure, in inches (matplotlib's default width): a one-panel figure's long x axis stays readable.
MIN_WIDTH_INCHES = 6.4
#: Height of one legend row, in inches (small font plus spacing).
LEGEND_INCHES_PER_ROW = 0.22


def _thousands(value: float, _position: int) -> str:
    """A tick label in thousands of gradient steps: 150000 -> "150k"."""
    return f"{value / 1000:g}k" if value else "0"


def curves_figure(results: list[dict[str, Any]], title: str | None = None) -> Figure:
    """The learning-curve figure: one panel per (env, task), a line per label with its s.e. band, one legend below.

    The title is wrapped, and the legend given as many columns as fit, so a one-panel figure cuts neither off.
    """
    matplotlib = require("plots", "matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import ticker

    panels = group(results)
    labels = sorted({label for lines in panels.values() for label in lines})
    curves = {(key, label): curve(runs) for key, lines in panels.items() for label, runs in lines.items()}
    # whether some curve goes on over fewer seeds than it starts with (the legend then says what its fainter part is)
    fewer_seeds = any(count[-1] < count[0] for _, _, _, count in curves.values())
    names = [*labels, FEWER_SEEDS_LABEL] if fewer_seeds else labels
    # one color and line style per label: tab10's colors, then again dashed, then dotted (30 distinct lines)
    dashes: tuple[Literal["-", "--", ":"], ...] = ("-", "--", ":")
    styles = {label: (plt.get_cmap("tab10")(i % 10), dashes[i // 10 % 3]) for i, label in enumerate(labels)}
    cols = min(len(panels), 4)
    rows = -(-len(panels) // cols)
    # the legend gets as many columns as its longest label allows, and the figure grows by its rows (and widens to
    # the longest label where one column would not fit)
    entry = LEGEND_ENTRY_INCHES + LEGEND_INCHES_PER_CHAR * max(map(len, names))
    width = max(4.2 * cols, entry + 0.3, MIN_WIDTH_INCHES)
    ncol = max(1, min(len(names), 5, int(width / entry)))
    legend_height = LEGEND_INCHES_PER_ROW * -(-len(names) // ncol) + 0.15
    height = 3.3 * rows + 0.6 + legend_height
    fig, axes = plt.subplots(rows, cols, figsize=(width, height), squeeze=False, sharey=True)
    for index, (ax, ((env, task), lines)) in enumerate(zip(axes.flat, panels.items(), strict=False)):
        seeds = sorted({len(runs) for runs in lines.values()})
        for label in sorted(lines):
            steps, mean, se, count = curves[((env, task), label)]
            color, dash = styles[label]
            last_full = int(np.flatnonzero(count == count[0])[-1])  # every seed reached it; what follows is fainter
            ax.plot(steps[: last_full + 1], mean[: last_full + 1], color=color, linestyle=dash, label=label)
            if last_full + 1 < len(steps):
                fewer = slice(last_full, None)  # joined to the full part at its last step
                ax.plot(steps[fewer], mean[fewer], color=color, linestyle=dash, alpha=FEWER_SEEDS_ALPHA)
            ax.fill_between(steps, mean - se, mean + se, color=color, alpha=0.2, linewidth=0)
        for level in (0.0, 100.0):
            ax.axhline(level, color="gray", linestyle=":", linewidth=0.8)
        ax.set_title(f"{env} {task} (seeds: {'/'.join(map(str, seeds))})", fontsize="medium")
        ax.set_xlabel("gradient steps")
        ax.xaxis.set_major_formatter(ticker.FuncFormatter(_thousands))  # "150k", not "150000", so labels never touch
        if index % cols == 0:
            ax.set_ylabel("normalized score")
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    # one legend for the figure, below the panels, so no line is hidden behind it
    handles = [plt.Line2D([], [], color=color, linestyle=dash, linewidth=2) for color, dash in styles.values()]
    if fewer_seeds:
        handles.append(plt.Line2D([], [], linestyle="none"))  # a note, not a line: no color to mistake for a label's
    fig.legend(handles, names, loc="lower center", ncol=ncol, fontsize="small", frameon=False)
    top = 1.0
    if title:
        wrapped = textwrap.fill(title, width=int(TITLE_CHARS_PER_INCH * fig.get_figwidth()))
        fig.suptitle(wrapped)
        # tight_layout does not move the panels below a suptitle: keep its lines' height free at the top
        top -= (TITLE_INCHES_PER_LINE * (wrapped.count("\n") + 1) + 0.1) / fig.get_figheight()
    fig.tight_layout(rect=(0, legend_height / height, 1, top))
    return fig


def plot_curves(results: list[dict[str, Any]], out: str | Path, title: str | None = None) -> Path:
    """Write :func:`curves_figure` to ``out`` (PNG, PDF, ... by suffix)."""
    import matplotlib.pyplot as plt

    fig = curves_figure(results, title)
    out = Path(out)
    with whole_file(out) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return out


#: Marks a table cell with a run that records its data's fingerprint (see :func:`table_note`).
FINGERPRINTED = "†"


def table(results: list[dict[str, Any]]) -> str:
    """Markdown tables of final normalized scores, one per env: a row per label, a column per task, mean +- s.e. (n).

    A cell is marked :data:`FINGERPRINTED` where any of its runs records the fingerprint of its data (``data``).
    """
    panels = group(results)
    blocks = []
    for env in dict.fromkeys(env for env, _ in panels):
        columns = {key: lines for key, lines in panels.items() if key[0] == env}
        labels = sorted({label for lines in columns.values() for label in lines})
        header = ["algorithm", *(f"{env} {task}" for _, task in columns)]
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for label in labels:
            cells = [label]
            for runs_by_label in columns.values():
                runs = runs_by_label.get(label, [])
                if runs:
                    mean, se = mean_se(np.array([[run["final_normalized_score"]] for run in runs]))
                    mark = FINGERPRINTED if any(run.get("data") for run in runs) else ""
                    cells.append(f"{mean[0]:.1f} ± {se[0]:.1f} (n={len(runs)}){mark}")
                else:
                    cells.append("-")
            lines.append("| " + " | ".join(cells) + " |")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def table_note(results: list[dict[str, Any]], last_k: int = LAST_K) -> str:
    """The line under a :func:`table`: how many evaluations each final score averages (``last_k`` where unrecorded)."""
    counts = sorted({result.get("last_k", last_k) for result in results})
    note = f"Final normalized score: mean of the last {'/'.join(map(str, counts))} evaluations; mean ± s.e. over seeds."
    if any(result.get("data") for result in results):
        note += (
            f" {FINGERPRINTED}: runs that record the content fingerprint of their data (`data` in the JSON); runs of "
            "unmarked cells predate that record."
        )
    return note
