"""Gymnasium environments (registered by ``import memix_stream``).

* ``memix/StreamReplay-v0`` → :class:`memix_stream.envs.replay.StreamReplayEnv`
* ``memix/Reconstruction-v0`` → :class:`memix_stream.envs.reconstruction.ReconstructionEnv`
"""

from __future__ import annotations

REPLAY_ID = "memix/StreamReplay-v0"
RECONSTRUCTION_ID = "memix/Reconstruction-v0"


def register() -> None:
    """Register both ids with Gymnasium (idempotent)."""
    import gymnasium

    if REPLAY_ID not in gymnasium.envs.registry:
        gymnasium.register(id=REPLAY_ID, entry_point="memix_stream.envs.replay:StreamReplayEnv")
    if RECONSTRUCTION_ID not in gymnasium.envs.registry:
        gymnasium.register(
            id=RECONSTRUCTION_ID, entry_point="memix_stream.envs.reconstruction:ReconstructionEnv"
        )
