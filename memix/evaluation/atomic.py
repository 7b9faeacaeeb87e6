"""Atomic file output for the evaluation commands: re-exports :mod:`memix.atomic` (the writers
moved there so that :mod:`memix.metrics` and :mod:`memix.diagnostics_io` share them)."""

from __future__ import annotations

from memix.atomic import atomic_path, atomic_write, write_json, write_text

__all__ = ["atomic_path", "atomic_write", "write_json", "write_text"]
