"""Builds the plant FMUs into the wheel (rig/plant/fmus/), so an installed `rig`
package always knows where its FMU is. The DBC files are package data of `can_dbc`."""

import shutil
import sys
from pathlib import Path

from setuptools import Distribution, setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).parent


class BuildWithFMU(build_py):
    def run(self) -> None:
        super().run()
        if self.editable_mode:  # an editable install uses build/ and can_dbc/ in the checkout
            return
        sys.path.insert(0, str(ROOT))
        from rig.plant.build import build_fmus

        package = Path(self.build_lib) / "rig" / "plant"
        for fmu in build_fmus(package / "fmus").values():
            print(f"built {fmu}")
        shutil.copy(ROOT / "fmu" / "variables.toml", package / "variables.toml")


class WithBinaries(Distribution):
    """The FMUs carry a compiled binary: the wheel is for this platform, not `any`."""

    def has_ext_modules(self) -> bool:
        return True


setup(cmdclass={"build_py": BuildWithFMU}, distclass=WithBinaries)
