"""Gymnasium environments of memix; importing this package registers both ids.

* ``memix/StreamReplay-v0`` → :class:`memix_stream.envs.replay.StreamReplayEnv` (a stream
  replayed frame by frame; lives with the stream library, which registers it itself too).
* ``memix/Reconstruction-v0`` → :class:`memix.envs.reconstruction.ReconstructionEnv` (a
  backbone with an attached policy over a stream; core, since it needs the registries).

Registration stores ``"module:Class"`` strings only: nothing heavy (torch, a backbone, the
reader) is imported until ``gymnasium.make``. With memix installed, Gymnasium also finds both
ids without any import (see :mod:`memix.envs.autoregister`).
"""

from __future__ import annotations

from memix_stream.envs import REPLAY_ID
from memix_stream.envs import register as register_replay

RECONSTRUCTION_ID = "memix/Reconstruction-v0"
RECONSTRUCTION_ENTRY_POINT = "memix.envs.reconstruction:ReconstructionEnv"

__all__ = ["RECONSTRUCTION_ID", "REPLAY_ID", "register"]


def register() -> None:
    """Register ``memix/StreamReplay-v0`` and ``memix/Reconstruction-v0`` (idempotent)."""
    import gymnasium

    register_replay()
    if RECONSTRUCTION_ID not in gymnasium.envs.registry:
        gymnasium.register(id=RECONSTRUCTION_ID, entry_point=RECONSTRUCTION_ENTRY_POINT)


register()
