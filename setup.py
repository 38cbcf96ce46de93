"""Build step: a wheel carries the top-level zoo_configs/ inside the package (sb3_demodice/zoo_configs/).

Metadata lives in setup.cfg. A source checkout and an editable install read zoo_configs/ where it is.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

CONFIGS = Path(__file__).resolve().parent / "zoo_configs"


class BuildWithConfigs(build_py):
    """build_py that also copies zoo_configs/*.yml into the built package."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        target = Path(self.build_lib) / "sb3_demodice" / "zoo_configs"
        target.mkdir(parents=True, exist_ok=True)
        for config in sorted(CONFIGS.glob("*.yml")):
            shutil.copyfile(config, target / config.name)


setup(cmdclass={"build_py": BuildWithConfigs})
