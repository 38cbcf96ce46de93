"""What a result was made with: the installed versions of the packages it depends on, and the CPU kernels torch
picked. Two runs of one seed on the same data agree to the bit only where these agree; where they differ, float
rounding differs, and a training run's single evaluations can drift apart by several points."""

from __future__ import annotations

import contextlib
import importlib.metadata
from collections.abc import Iterable
from typing import Any

#: The packages a training result depends on.
RUN_PACKAGES = ("sb3-demodice", "stable-baselines3", "rl_zoo3", "torch", "gymnasium", "minari", "mujoco", "numpy")


def package_versions(names: Iterable[str] = RUN_PACKAGES) -> dict[str, str]:
    """The installed version of each of ``names`` that is installed, e.g. ``{"torch": "2.13.0+cpu", ...}``."""
    versions = {}
    for name in names:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            versions[name] = importlib.metadata.version(name)
    return versions


def cpu_capability() -> str:
    """The vector instruction set of torch's CPU kernels on this machine (``"AVX2"``, ``"AVX512"``, ``"DEFAULT"``...)."""
    import torch as th

    return str(th.backends.cpu.get_cpu_capability())


def run_environment() -> dict[str, Any]:
    """A result's record of what made it: ``{"versions": package_versions(), "cpu_capability": cpu_capability()}``."""
    return {"versions": package_versions(), "cpu_capability": cpu_capability()}
