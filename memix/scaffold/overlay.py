"""Fresh virtual environments layered over the current one, for offline install tests.

``python -m venv --system-site-packages`` exposes the *base* interpreter's packages, not those
of the environment memix runs in (where torch usually lives). An overlay venv instead gets a
``.pth`` file that runs ``site.addsitedir`` on the current environment's site-packages, so
torch, pydantic and the editable memix install are importable (editable finders included)
while anything ``pip install``-ed into the overlay lands in the overlay only. Used by the tests
of ``memix new-plugin`` and of the example plugins; handy for plugin authors too.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

__all__ = ["create_overlay_venv", "overlay_env"]


def create_overlay_venv(path: str | os.PathLike[str]) -> Path:
    """Create an overlay venv at ``path`` (no pip of its own) and return its python.

    ``python -m pip`` works inside it through the parent environment's pip.
    """
    root = Path(path)
    venv.EnvBuilder(with_pip=False, symlinks=os.name != "nt").create(root)
    python = root / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    out = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    )
    # the parent's own site-packages and, for a parent venv made with
    # --system-site-packages, the base interpreter's ones after it
    parents = [sysconfig.get_paths()["purelib"]]
    parents += [p for p in sys.path if p.endswith("-packages") and p not in parents]
    lines = "".join(f"import site; site.addsitedir({p!r})\n" for p in parents)
    (Path(out.stdout.strip()) / "_memix_overlay_parent.pth").write_text(lines, encoding="utf-8")
    return python


def overlay_env(python: Path) -> dict[str, str]:
    """Environment variables to run commands of the overlay venv (its ``bin`` first on PATH)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = f"{python.parent}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(python.parent.parent)
    env["PIP_NO_INDEX"] = "1"  # offline: everything comes from the parent environment
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    return env


if __name__ == "__main__":  # pragma: no cover
    print(create_overlay_venv(sys.argv[1]))
