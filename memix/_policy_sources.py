"""Where a policy comes from: the presets shipped with memix, and what a path names.

Helpers of :func:`memix.policy.load_policy` (which re-exports :func:`list_presets` and
:func:`preset_path`); every refusal is a :class:`memix.errors.PolicyError` naming the path.
"""

from __future__ import annotations

import stat
from importlib import resources
from pathlib import Path
from typing import Any

from memix import _policy_check as check
from memix.errors import PolicyError


def _presets_dir() -> Any:
    return resources.files("memix").joinpath("presets")


def list_presets() -> list[str]:
    """Names of the presets shipped with memix, sorted."""
    return sorted(
        p.name[: -len(".yaml")] for p in _presets_dir().iterdir() if p.name.endswith(".yaml")
    )


def preset_path(name: str) -> Path:
    """The file of preset ``name``.

    Raises:
        PolicyError: no such preset (the message lists presets, with a did-you-mean).
    """
    path = _presets_dir().joinpath(f"{name}.yaml")
    if not path.is_file():
        raise PolicyError(
            f"no policy file or preset named {name!r}.{check._did_you_mean(name, list_presets())}"
            f" Presets: {', '.join(list_presets())} (`memix policy list`).",
            source=name,
        )
    return Path(str(path))


_SPECIAL_KINDS = {
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFIFO: "a named pipe",
    stat.S_IFSOCK: "a socket",
}


def path_kind(path: Path) -> str | None:
    """``"file"``, ``"folder"``, a description of another kind of file, or None (no such path
    or not a usable name, e.g. too long)."""
    try:
        mode = path.stat().st_mode
    except (OSError, ValueError):
        return None
    if stat.S_ISREG(mode):
        return "file"
    if stat.S_ISDIR(mode):
        return "folder"
    return _SPECIAL_KINDS.get(stat.S_IFMT(mode), "not a regular file")


def looks_like_yaml(text: str) -> bool:
    """Whether a string that names no file or preset is meant as YAML text: it has a newline,
    a ``": "``, or starts with ``{`` or ``[`` (so ``"3\\n"`` is refused as a non-mapping policy,
    not looked up as a preset called ``3``)."""
    stripped = text.strip()
    return "\n" in text or stripped.startswith(("{", "[")) or ": " in stripped


def refuse_path(path: Path, kind: str | None) -> None:
    """Raise the :class:`PolicyError` for a path that is not a readable policy file."""
    presets = ", ".join(list_presets())
    if kind == "folder":
        raise PolicyError(
            f"{path}: is a folder, not a policy file; give a .yaml file or a preset name "
            f"({presets})",
            source=str(path),
        )
    if kind is not None:
        raise PolicyError(
            f"{path}: is not a regular file (it is {kind}); give a policy .yaml file or a "
            f"preset name ({presets})",
            source=str(path),
        )
    raise PolicyError(f"{path}: no such policy file", source=str(path))
