"""memix_stream: MCAP-logged image streams replayed one frame per step.

``memix_stream.open(path)`` reads a stream (memix profile, Foxglove schemas or ROS 2 bags),
``memix_stream.Recorder(path)`` writes one, ``memix_stream.synth.generate(...)`` renders a
procedural scene. Importing this package registers the Gymnasium environment
``memix/StreamReplay-v0`` (``memix/Reconstruction-v0``, a backbone over a stream, is memix's:
:mod:`memix.envs`). The package imports nothing of memix.
"""

from memix_stream.errors import (
    DecodeError,
    StreamCorruptError,
    StreamError,
    StreamFormatError,
    StreamWarning,
    TopicNotFoundError,
    UnsupportedEncodingError,
)
from memix_stream.reader import Frame, Stream, StreamTopics, open
from memix_stream.recorder import Recorder

__all__ = [
    "DecodeError",
    "Frame",
    "Recorder",
    "Stream",
    "StreamCorruptError",
    "StreamError",
    "StreamFormatError",
    "StreamTopics",
    "StreamWarning",
    "TopicNotFoundError",
    "UnsupportedEncodingError",
    "open",
]

from memix_stream.envs import register as _register_envs

_register_envs()

_SUBMODULES = ("synth", "convert", "info", "envs")


def __getattr__(name: str):  # lazy submodules: memix_stream.synth.generate(...) etc.
    if name in _SUBMODULES:
        import importlib

        return importlib.import_module(f"memix_stream.{name}")
    raise AttributeError(f"module 'memix_stream' has no attribute {name!r}")
