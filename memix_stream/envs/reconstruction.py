"""Compatibility import path: ``ReconstructionEnv`` moved to :mod:`memix.envs.reconstruction`.

``from memix_stream.envs.reconstruction import ReconstructionEnv`` keeps working (with a
``DeprecationWarning``) when memix is installed. The class is resolved on attribute access,
so importing this module imports nothing of memix: the stream library stays the lowest layer.
"""

from __future__ import annotations

from typing import Any

_MOVED = ("ReconstructionEnv", "MODES")


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        import importlib
        import warnings

        warnings.warn(
            f"memix_stream.envs.reconstruction.{name} moved to memix.envs.reconstruction",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module("memix.envs.reconstruction"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
