"""Gymnasium finds memix's environments without ``import memix_stream`` or ``import memix``.

Gymnasium 1.x has no plugin mechanism (the ``gymnasium.envs`` entry-point group of gym 0.26 –
gymnasium 0.29 was removed in 1.0): an id is known only once the module that registers it has
been imported. memix therefore installs ``memix-gymnasium.pth`` next to its packages; at
interpreter start-up it imports this module, which only adds a finder to ``sys.meta_path``
(standard library only, nothing of memix, no cost until ``gymnasium`` is imported). When
``gymnasium.envs`` has been executed, the finder registers

* ``memix/StreamReplay-v0`` → ``memix_stream.envs.replay:StreamReplayEnv``
* ``memix/Reconstruction-v0`` → ``memix.envs.reconstruction:ReconstructionEnv``

as lazy ``module:Class`` strings, so ``gymnasium.make("memix/Reconstruction-v0", ...)`` works
in a fresh interpreter and imports memix only then. A failure here never breaks gymnasium's
import (the ids are then registered by ``import memix.envs`` as before).
"""

from __future__ import annotations

import sys
from importlib.machinery import PathFinder  # loaded at start-up anyway: costs nothing

# Annotations stay strings (no `typing`, no `importlib.abc`): every interpreter of the
# environment imports this module, so it imports nothing that start-up does not load already.

ENVIRONMENTS = {
    "memix/StreamReplay-v0": "memix_stream.envs.replay:StreamReplayEnv",
    "memix/Reconstruction-v0": "memix.envs.reconstruction:ReconstructionEnv",
}
"""Gymnasium id → lazy entry point; the same strings :mod:`memix.envs` registers."""

_HOOKED = "gymnasium.envs"


def register(registration: object) -> None:
    """Register :data:`ENVIRONMENTS` with ``registration`` (``gymnasium.envs.registration``);
    ids already registered are left alone."""
    for env_id, entry_point in ENVIRONMENTS.items():
        if env_id not in registration.registry:
            registration.register(id=env_id, entry_point=entry_point)


class GymnasiumHook:
    """A ``sys.meta_path`` finder: wraps the loader of ``gymnasium.envs`` so :func:`register`
    runs right after it."""

    def find_spec(self, name: str, path: object = None, target: object = None) -> object:
        if name != _HOOKED:
            return None
        sys.meta_path[:] = [f for f in sys.meta_path if f is not self]  # once is enough
        spec = PathFinder.find_spec(name, path)
        loader = None if spec is None else spec.loader
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        original = loader.exec_module

        def exec_module(module: object) -> None:
            original(module)
            try:  # noqa: SIM105 (contextlib would be one more import at every start-up)
                register(sys.modules[f"{_HOOKED}.registration"])
            except Exception:  # never break gymnasium; `import memix.envs` still registers
                pass

        loader.exec_module = exec_module  # type: ignore[method-assign]
        return spec


def install() -> None:
    """Add the hook (what ``memix-gymnasium.pth`` does); registers at once if gymnasium is
    already imported. Idempotent."""
    if _HOOKED in sys.modules:
        registration = sys.modules.get(f"{_HOOKED}.registration")
        if registration is not None:
            register(registration)
        return
    if not any(isinstance(f, GymnasiumHook) for f in sys.meta_path):
        sys.meta_path.insert(0, GymnasiumHook())
