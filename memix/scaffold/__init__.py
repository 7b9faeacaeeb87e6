"""``memix new-plugin``: write a pip-installable backbone plugin skeleton.

The skeleton (``memix-plugin-<name>/``) holds a pyproject with the ``memix`` entry point, a
hook file whose contract methods are documented, a stand-in recurrent model so everything
runs at once, and a test that runs :func:`memix.testing.check_adapter` on the adapter. The
templates are the ``*.tmpl`` files beside this module; placeholders are ``__NAME__``
(registry name), ``__PKG__`` (import package), ``__DIST__`` (distribution), ``__CAMEL__``
(class-name stem) and ``__MEMIX_VERSION__``.
"""

from __future__ import annotations

import keyword
import os
import re
import shutil
import tempfile
from importlib import resources
from pathlib import Path

from memix.errors import MemixError

__all__ = ["PLUGIN_FILES", "ScaffoldError", "generate_plugin", "validate_name"]

_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")

PLUGIN_FILES: dict[str, str] = {
    "pyproject.toml": "pyproject.toml.tmpl",
    "README.md": "README.md.tmpl",
    "src/__PKG__/__init__.py": "__init__.py.tmpl",
    "src/__PKG__/plugin.py": "plugin.py.tmpl",
    "src/__PKG__/adapter.py": "adapter.py.tmpl",
    "src/__PKG__/model.py": "model.py.tmpl",
    "src/__PKG__/streaming.py": "streaming.py.tmpl",
    "src/__PKG__/py.typed": None,  # type: ignore[dict-item]
    "tests/test_adapter.py": "test_adapter.py.tmpl",
}
"""Output path (relative to the plugin directory) → template file name (None: empty file)."""


class ScaffoldError(MemixError):
    """Invalid plugin name or an output directory that already exists."""


def validate_name(name: str) -> str:
    """Check a backbone name: lower_snake, a valid identifier, not a Python keyword.

    Raises:
        ScaffoldError: naming what is wrong and what a valid name looks like.
    """
    if not _NAME_RE.match(name) or keyword.iskeyword(name):
        raise ScaffoldError(
            f"invalid plugin name {name!r}: use lower_snake_case starting with a letter "
            "(letters, digits, underscores), e.g. 'mymodel' or 'my_model'"
        )
    return name


def _placeholders(name: str) -> dict[str, str]:
    from memix import __version__

    camel = "".join(part.capitalize() for part in name.split("_"))
    return {
        "__DIST__": f"memix-plugin-{name.replace('_', '-')}",
        "__PKG__": f"memix_{name}",
        "__CAMEL__": camel,
        "__NAME__": name,
        "__MEMIX_VERSION__": ".".join(__version__.split(".")[:2]),
    }


def _render(text: str, values: dict[str, str]) -> str:
    for key, value in values.items():
        text = text.replace(key, value)
    return text


def generate_plugin(name: str, directory: str | os.PathLike[str] = ".") -> Path:
    """Write the skeleton of plugin ``name`` into ``directory/memix-plugin-<name>``.

    The files are first written to a temporary sibling directory that is renamed into
    place, so a failure never leaves a half-written plugin.

    Returns:
        The plugin directory.

    Raises:
        ScaffoldError: invalid name, or the target already exists.
    """
    values = _placeholders(validate_name(name))
    parent = Path(directory).resolve()
    target = parent / values["__DIST__"]
    if os.path.lexists(target):  # a dangling link too: the rename would replace it
        raise ScaffoldError(f"{target} already exists; choose another --dir or remove it")
    if parent.exists() and not parent.is_dir():
        raise ScaffoldError(f"--dir {directory}: is not a folder; give a folder to write into")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScaffoldError(f"--dir {directory}: cannot create the folder ({exc})") from None
    templates = resources.files("memix.scaffold") / "template"
    tmp = Path(tempfile.mkdtemp(prefix=f".{values['__DIST__']}-", dir=parent))
    try:
        for out_path, template in PLUGIN_FILES.items():
            path = tmp / _render(out_path, values)
            path.parent.mkdir(parents=True, exist_ok=True)
            text = "" if template is None else (templates / template).read_text("utf-8")
            path.write_text(_render(text, values), encoding="utf-8")
        if os.path.lexists(target):  # appeared meanwhile: rename would replace an empty one
            raise ScaffoldError(f"{target} already exists; choose another --dir or remove it")
        tmp.rename(target)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError):
            raise ScaffoldError(f"{target}: cannot write the plugin ({exc})") from None
        raise
    return target
