"""memix: inference-time state-update policies for recurrent streaming 3D reconstruction.

Importing :mod:`memix` is cheap (no torch): the public names below are resolved lazily.

* :data:`hookimpl` — the marker plugins use for their hook implementations.
* :func:`load_policy` — a policy from a YAML file, a preset name, or YAML text.
* :func:`attach` — attach a policy to a model instance (see :mod:`memix.attach`); returns an
  :class:`AttachHandle`.
* :class:`UpdateSession` — the update engine itself (see :mod:`memix.session`).
* :func:`get_registries` — the process-wide component registries.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from memix.attach import AttachHandle, attach  # torch-free; eager so the name beats the submodule
from memix.hookspecs import hookimpl

__version__ = "0.1.0"

_LAZY = {
    "load_policy": ("memix.policy", "load_policy"),
    "UpdatePolicy": ("memix.policy", "UpdatePolicy"),
    "PolicyError": ("memix.errors", "PolicyError"),
    "MemixError": ("memix.errors", "MemixError"),
    "get_registries": ("memix.registry", "get_registries"),
    "UpdateSession": ("memix.session", "UpdateSession"),
}

if TYPE_CHECKING:
    from memix.errors import MemixError, PolicyError
    from memix.policy import UpdatePolicy, load_policy
    from memix.registry import get_registries
    from memix.session import UpdateSession


def __getattr__(name: str) -> Any:
    try:
        module_name, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'memix' has no attribute {name!r}") from None
    import importlib

    value = getattr(importlib.import_module(module_name), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])


__all__ = [
    "AttachHandle",
    "MemixError",
    "PolicyError",
    "UpdatePolicy",
    "UpdateSession",
    "__version__",
    "attach",
    "get_registries",
    "hookimpl",
    "load_policy",
]
