"""Weights shipped with the plugin, by name.

``cut3r-synth-tiny`` is the package data file ``weights/cut3r-synth-tiny.safetensors``: a tiny
CUT3R-architecture network (5.2 M parameters, 64×48 input, patch 8, S = 64 state tokens) trained
on ``memix stream synth`` scenes (scene seeds ≥ 10 000) by
``plugins/memix-plugin-cut3r/training/train.py``. Its configuration is stored in the file's
metadata and is also the named configuration ``cut3r-synth-tiny``.

``cut3r-synth-state`` (``weights/cut3r-synth-state.safetensors``, issue #28) has the same
architecture, fine-tuned from ``cut3r-synth-tiny`` with the pose retriever's memory ablated
(its write blocks are zero, so its memory never changes) on windows of up to 96 frames:
its poses come through the recurrent state, so state-update rules matter for it (the
never-write control is 27 % worse on ATE at 200 frames on the held-out scenes). Its depth
is slightly worse than ``cut3r-synth-tiny``'s, which stays the default. Model card:
``weights/cut3r-synth-state.md``.

A name is accepted wherever a weights path is: ``--weights cut3r-synth-tiny`` in ``memix run /
eval / bench / check / demo``, ``Cut3rAdapter().build(weights="cut3r-synth-tiny")``, the
environments.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DEFAULT_WEIGHTS", "NAMED_WEIGHTS", "resolve_weights", "shipped_weights"]

NAMED_WEIGHTS: dict[str, str] = {
    "cut3r-synth-tiny": "cut3r-synth-tiny.safetensors",
    "cut3r-synth-state": "cut3r-synth-state.safetensors",
}
"""Weights name → file name under the package's ``weights/`` folder."""

DEFAULT_WEIGHTS = "cut3r-synth-tiny"
"""What ``memix run / eval / bench / check --backbone cut3r`` load without --weights/--config."""


def shipped_weights(name: str = DEFAULT_WEIGHTS) -> Path:
    """Path of the shipped weights ``name`` (package data of memix-plugin-cut3r).

    Raises:
        KeyError: ``name`` is not a shipped weights name.
        FileNotFoundError: the package was installed without its weights file.
    """
    from importlib.resources import files

    if name not in NAMED_WEIGHTS:
        raise KeyError(f"no shipped CUT3R weights named {name!r}; valid: {list(NAMED_WEIGHTS)}")
    path = Path(str(files("memix_cut3r") / "weights" / NAMED_WEIGHTS[name]))
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: the shipped CUT3R weights are missing; reinstall memix-plugin-cut3r "
            "or train them with plugins/memix-plugin-cut3r/training/train.py"
        )
    return path


def resolve_weights(weights: str | os.PathLike[str] | None) -> str | None:
    """A weights argument as a path: a shipped name becomes its file (an existing file of the
    same name wins); paths and None are returned unchanged."""
    if weights is None:
        return None
    text = os.fspath(weights)
    if text in NAMED_WEIGHTS and not os.path.exists(text):
        return str(shipped_weights(text))
    return text
