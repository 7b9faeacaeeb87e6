"""Build step that pyproject.toml cannot express: install ``memix-gymnasium.pth``.

The ``.pth`` file must sit at the top of site-packages (no package directory), so it is
copied there by an extra ``build`` sub-command, for wheels and for editable installs alike.
All other metadata lives in pyproject.toml. Why the file exists: ``_memix_gymnasium.py``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import Command, setup
from setuptools.command.build import build

PTH = "memix-gymnasium.pth"


class build_gymnasium_pth(Command):
    """Copy memix-gymnasium.pth to the root of the wheel (``build_lib``, or for an editable
    install the unpacked wheel, which setuptools exposes as ``install_lib``)."""

    description = "install the .pth that registers memix's Gymnasium environments"
    user_options: list = []  # noqa: RUF012 (distutils API)

    def initialize_options(self) -> None:
        self.build_lib = None
        self.editable_mode = False
        self._output = None

    def finalize_options(self) -> None:
        self.set_undefined_options("build", ("build_lib", "build_lib"))

    def run(self) -> None:
        root = self.build_lib
        if self.editable_mode:
            root = self.get_finalized_command("install").install_lib
        Path(root).mkdir(parents=True, exist_ok=True)
        self._output = str(Path(root, PTH))
        shutil.copyfile(Path(__file__).with_name(PTH), self._output)

    def get_outputs(self) -> list[str]:
        return [self._output] if self._output else []


class Build(build):
    sub_commands = [*build.sub_commands, ("build_gymnasium_pth", None)]  # noqa: RUF012


setup(cmdclass={"build": Build, "build_gymnasium_pth": build_gymnasium_pth})
