"""Gymnasium environment of the stream library (registered by ``import memix_stream``).

* ``memix/StreamReplay-v0`` → :class:`memix_stream.envs.replay.StreamReplayEnv`

``memix/Reconstruction-v0`` (a backbone with a policy over a stream) is memix's, not the
stream library's: :mod:`memix.envs` registers it. ``memix_stream.envs.reconstruction`` stays
as a compatibility import path for its class.
"""

from __future__ import annotations

REPLAY_ID = "memix/StreamReplay-v0"
REPLAY_ENTRY_POINT = "memix_stream.envs.replay:StreamReplayEnv"


def register() -> None:
    """Register ``memix/StreamReplay-v0`` with Gymnasium (idempotent)."""
    import gymnasium

    if REPLAY_ID not in gymnasium.envs.registry:
        gymnasium.register(id=REPLAY_ID, entry_point=REPLAY_ENTRY_POINT)
