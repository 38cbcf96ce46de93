"""sb3_demodice/provenance.py: what a result records of the environment that made it."""

from __future__ import annotations

import torch as th

from sb3_demodice.provenance import package_versions, run_environment


def test_versions_name_installed_packages_only() -> None:
    assert package_versions(["torch", "no-such-package-here"]) == {"torch": th.__version__}


def test_the_record_names_the_cpu_kernels_torch_picked() -> None:
    record = run_environment()
    assert record["cpu_capability"] == th.backends.cpu.get_cpu_capability()
    assert {"sb3-demodice", "stable-baselines3", "torch", "numpy"} <= set(record["versions"])
