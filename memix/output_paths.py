"""Checks that an output folder or file can be written, made before any long work starts.

Light (no torch, no numpy), so every command, ``memix demo`` included, can call them first.
"""

from __future__ import annotations

import os
from pathlib import Path

from memix.errors import InputError

__all__ = ["check_given", "check_out_dir", "check_out_file", "missing_folders", "remove_empty"]


def check_given(path: str | os.PathLike[str], flag: str, what: str) -> None:
    """Raise :class:`InputError` for an empty path (``Path("")`` is the current folder, so an
    unset shell variable would otherwise read or write there); ``what`` says what to give."""
    if not os.fspath(path):
        raise InputError(f"{flag}: empty path; give {what}")


def check_out_dir(path: str | os.PathLike[str], flag: str = "--out") -> None:
    """Raise :class:`InputError` unless ``path`` is (or can be created as) a writable folder."""
    check_given(path, flag, "an output folder ('.' for the current one)")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{flag} {path}: exists and is not a folder; give a folder path")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{flag} {path}: cannot create the folder: {exc}") from exc
    if not os.access(p, os.W_OK | os.X_OK):
        raise InputError(f"{flag} {path}: the output folder is not writable")


def check_out_file(path: str | os.PathLike[str], flag: str) -> None:
    """Raise :class:`InputError` unless ``path`` can be written as a file (checked before a
    long run, so that its result is not lost at the end)."""
    check_given(path, flag, "a file name")
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{flag} {path}: is a folder; give a file name")
    check_out_dir(p.parent, flag=f"{flag} {path}: its folder")


def missing_folders(path: str | os.PathLike[str]) -> list[Path]:
    """The folders that creating ``path`` would make: ``path`` first, then its missing parents
    (empty if it exists); what :func:`remove_empty` takes back after a refused command."""
    out = []
    p = Path(path)
    while not p.exists() and p.parent != p:
        out.append(p)
        p = p.parent
    return out


def remove_empty(folders: list[Path]) -> None:
    """Remove each of ``folders`` (deepest first) that exists and is empty; stop at the first
    that holds something (its parents then hold it too)."""
    for folder in folders:
        try:
            folder.rmdir()  # only succeeds when empty
        except FileNotFoundError:
            continue
        except OSError:
            return
