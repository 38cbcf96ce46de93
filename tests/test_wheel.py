"""The built wheel carries what an installed package needs outside a checkout: zoo_configs/, embedded data, py.typed."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_wheel_ships_the_zoo_configs(tmp_path: Path) -> None:
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(ROOT)],
        check=True,
        cwd=tmp_path,
    )
    (wheel,) = tmp_path.glob("sb3_demodice-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {f"sb3_demodice/zoo_configs/{path.name}" for path in (ROOT / "zoo_configs").glob("*.yml")}
    assert shipped and shipped <= names
    assert {"sb3_demodice/py.typed", "sb3_demodice/embedded/pendulum/expert.npz"} <= names
    assert not any(name.startswith(("tests/", "benchmarks/", "research/")) for name in names)
