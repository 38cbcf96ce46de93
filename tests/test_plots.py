"""Learning-curve figure and markdown table from hand-made sweep results."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from sb3_demodice.cli import main
from sb3_demodice.zoo.plots import curve, curves_figure, load_results, table, table_note


def fake_result(label: str, task: str, seed: int, final: float) -> dict[str, object]:
    scores = np.linspace(0.0, final, 5)[:, None] + np.array([[-1.0, 1.0]])
    return {
        "name": f"{label}__Pendulum-v1__{task}__seed{seed}",
        "label": label,
        "algo": label.split("@")[0],
        "env": "Pendulum-v1",
        "task": task,
        "seed": seed,
        "run_dir": f"/nowhere/{label}/{task}/{seed}",
        "eval": {
            "timesteps": [1000, 2000, 3000, 4000, 5000],
            "normalized_scores": scores.tolist(),
            "mean_normalized_score": scores.mean(axis=1).tolist(),
        },
        "final_normalized_score": final,
    }


@pytest.fixture
def results_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "results"
    folder.mkdir()
    for label, base in (("demodice", 80.0), ("bc@beta=0", 20.0)):
        for task, shift in (("M3", 0.0), ("M1", 10.0)):
            for seed in range(3):
                result = fake_result(label, task, seed, base + shift + 2.0 * seed)
                (folder / f"{result['name']}.json").write_text(json.dumps(result))
    (folder / "unrelated.json").write_text(json.dumps({"not": "a result"}))
    return folder


def test_curve_is_mean_and_standard_error_over_seeds(results_dir: Path) -> None:
    runs = [r for r in load_results([results_dir]) if r["label"] == "demodice" and r["task"] == "M1"]
    steps, mean, se, count = curve(runs)
    assert steps.tolist() == [1000, 2000, 3000, 4000, 5000]
    assert mean[-1] == pytest.approx(92.0)
    assert se[-1] == pytest.approx(2.0 / np.sqrt(3))
    assert count.tolist() == [3] * 5


def extended(result: dict[str, Any], steps: int) -> dict[str, Any]:
    """``result`` evaluated ``steps`` more times, every 1000 steps, each score 100."""
    evaluations = result["eval"]
    more = [evaluations["timesteps"][-1] + 1000 * (k + 1) for k in range(steps)]
    timesteps, means = evaluations["timesteps"] + more, evaluations["mean_normalized_score"] + [100.0] * steps
    return {**result, "eval": {**evaluations, "timesteps": timesteps, "mean_normalized_score": means}}


def test_curve_goes_on_over_the_seeds_that_ran_longer(results_dir: Path) -> None:
    """Seed 0 ran to 7000, seeds 1-2 to 5000: the curve reaches 7000, over seed 0 alone past 5000."""
    runs = [r for r in load_results([results_dir]) if r["label"] == "demodice" and r["task"] == "M1"]
    runs = [extended(run, 2) if run["seed"] == 0 else run for run in runs]
    steps, mean, se, count = curve(runs)
    assert steps.tolist()[-3:] == [5000, 6000, 7000]
    assert count.tolist() == [3, 3, 3, 3, 3, 1, 1]
    assert mean[4] == pytest.approx(92.0) and mean[-1] == pytest.approx(100.0)
    assert se[-1] == 0.0


def test_the_legend_names_the_fainter_part_only_where_a_curve_has_one(results_dir: Path) -> None:
    import matplotlib.pyplot as plt

    results = load_results([results_dir])
    longer = [extended(r, 2) if r["seed"] == 0 and r["label"] == "demodice" else r for r in results]
    legends = []
    for figure_results in (results, longer):
        fig = curves_figure(figure_results)
        legends.append([text.get_text() for text in fig.legends[0].get_texts()])
        plt.close(fig)
    assert legends[0] == ["bc@beta=0", "demodice"]
    assert legends[1] == ["bc@beta=0", "demodice", "fainter lines: fewer seeds"]


def test_table_rows_and_columns(results_dir: Path) -> None:
    lines = table(load_results([results_dir])).splitlines()
    assert lines[0] == "| algorithm | Pendulum-v1 M1 | Pendulum-v1 M3 |"
    assert lines[2] == "| bc@beta=0 | 32.0 ± 1.2 (n=3) | 22.0 ± 1.2 (n=3) |"
    assert lines[3].startswith("| demodice | 92.0 ± 1.2 (n=3) |")


def test_plot_command_writes_png_and_table(results_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png, md = tmp_path / "fig" / "curves.png", tmp_path / "table.md"
    assert main(["plot", str(results_dir), "-o", str(png), "--table", str(md)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| demodice | 92.0 ± 1.2 (n=3)" in md.read_text()
    assert "mean of the last 3 evaluations" in capsys.readouterr().out


def test_one_table_per_env(results_dir: Path) -> None:
    results = load_results([results_dir])
    other = [{**r, "env": "Reacher-v5", "run_dir": r["run_dir"] + "/r"} for r in results if r["task"] == "M3"]
    blocks = table(results + other).split("\n\n")
    assert [b.splitlines()[0] for b in blocks] == [
        "| algorithm | Pendulum-v1 M1 | Pendulum-v1 M3 |",
        "| algorithm | Reacher-v5 M3 |",
    ]
    assert blocks[1].splitlines()[2] == "| bc@beta=0 | 22.0 ± 1.2 (n=3) |"


def test_title_and_legend_fit_a_one_panel_figure(results_dir: Path) -> None:
    import matplotlib.pyplot as plt

    results = load_results([results_dir])
    more = [{**r, "label": f"bc@beta=0.{k}5", "run_dir": f"{r['run_dir']}/{k}"} for r in results for k in range(4)]
    one_panel = [result for result in results + more if result["task"] == "M3"]  # 6 labels
    fig = curves_figure(one_panel, "sb3-demodice on the local suite (zoo_configs budgets), a title longer than a panel")
    fig.canvas.draw()
    title, boxes = fig.get_suptitle(), [fig._suptitle.get_window_extent(), fig.legends[0].get_window_extent()]
    ticks = [label.get_text() for label in fig.axes[0].get_xticklabels() if 1000 <= label.get_position()[0] <= 5000]
    plt.close(fig)
    assert "\n" in title  # wrapped
    assert ticks and all(tick.endswith("k") for tick in ticks)  # gradient steps in thousands: "5k", not "5000"
    for box in boxes:  # the title and the legend lie inside the figure
        assert 0 <= box.x0 < box.x1 <= fig.bbox.width and 0 <= box.y0 < box.y1 <= fig.bbox.height


def test_a_label_longer_than_a_panel_stays_inside_the_figure(results_dir: Path) -> None:
    import matplotlib.pyplot as plt

    results = [result for result in load_results([results_dir]) if result["task"] == "M3"]
    long = "demodice@discriminator_gradient_penalty=0.0@gamma=0.999@learning_rate=3.0e-5"  # wider than one panel
    fig = curves_figure([*results, *({**r, "label": long, "run_dir": f"{r['run_dir']}/long"} for r in results)])
    fig.canvas.draw()
    box = fig.legends[0].get_window_extent()
    plt.close(fig)
    assert 0 <= box.x0 < box.x1 <= fig.bbox.width


def test_the_title_stays_above_every_panel_of_a_many_row_figure(results_dir: Path) -> None:
    """With 5 rows of panels (the reproduction grid's), tight_layout alone let the suptitle overlap the first titles."""
    import matplotlib.pyplot as plt

    results = load_results([results_dir])
    grid = [{**r, "env": f"Env{k}-v0", "run_dir": f"{r['run_dir']}/{k}"} for r in results for k in range(10)]
    fig = curves_figure(grid, "sb3-demodice on the local suite (zoo_configs budgets)")
    fig.canvas.draw()
    title_bottom = fig._suptitle.get_window_extent().y0
    panel_tops = [ax.title.get_window_extent().y1 for ax in fig.axes if ax.get_visible()]
    rows = len({round(ax.get_position().y0, 3) for ax in fig.axes if ax.get_visible()})
    plt.close(fig)
    assert rows >= 3
    assert title_bottom >= max(panel_tops)


def test_cells_with_fingerprinted_runs_are_marked_and_explained(results_dir: Path) -> None:
    results = load_results([results_dir])
    assert "†" not in table(results) and "†" not in table_note(results)
    marked = [{**r, "data": {"expert_data": {"fingerprint": "0" * 16}}} if r["task"] == "M3" and r["seed"] == 0 else r
              for r in results]  # fmt: skip
    lines = table(marked).splitlines()
    assert lines[2] == "| bc@beta=0 | 32.0 ± 1.2 (n=3) | 22.0 ± 1.2 (n=3)† |"
    assert "†: runs that record the content fingerprint" in table_note(marked)


def test_a_killed_run_folder_is_not_an_extra_seed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import collections

    import yaml
    from test_trust import fake_run

    config = yaml.dump(collections.OrderedDict(task="M1", n_timesteps=200))
    finished = fake_run(tmp_path / "logs" / "bc" / "Pendulum-v1_1", config)
    (finished / "Pendulum-v1.zip").write_bytes(b"model")
    fake_run(tmp_path / "logs" / "bc" / "Pendulum-v1_2", config)  # killed: evaluations but no final model
    results = load_results([tmp_path / "logs"])
    assert [r["run_dir"] for r in results] == [str(finished.resolve())]
    assert "Leaving out" in capsys.readouterr().out
    rerun = fake_run(tmp_path / "logs" / "bc" / "Pendulum-v1_3", config)  # the same seed, finished again
    (rerun / "Pendulum-v1.zip").write_bytes(b"model")
    assert [r["run_dir"] for r in load_results([tmp_path / "logs"])] == [str(rerun.resolve())]


def test_results_with_the_same_relative_run_folder_are_different_runs(tmp_path: Path) -> None:
    """Published JSON name their run folder relative to their log folder (no machine paths), so runs of different
    sweeps share names like ``demodice/Pendulum-v1_1``: each JSON is its own run."""
    folder = tmp_path / "results"
    folder.mkdir()
    for seed in range(3):
        result = {**fake_result("demodice", "M3", seed, 80.0), "run_dir": "demodice/Pendulum-v1_1"}
        (folder / f"{result['name']}.json").write_text(json.dumps(result))
    assert sorted(r["seed"] for r in load_results([folder])) == [0, 1, 2]
