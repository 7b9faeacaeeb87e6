"""Exceptions raised by memix_stream. Every message names the file it is about."""

from __future__ import annotations


class StreamError(Exception):
    """Base class of every memix_stream error."""


class StreamFormatError(StreamError):
    """The file is not a usable MCAP file (bad magic, unreadable header)."""


class StreamCorruptError(StreamError):
    """The file is damaged (truncated, flipped bytes) at a known byte position.

    Attributes:
        path: the file.
        position: byte offset in the file where the damage was found.
        frame: index of the first frame that cannot be read, when known.
    """

    def __init__(self, message: str, *, path: str, position: int, frame: int | None = None):
        super().__init__(message)
        self.path = path
        self.position = position
        self.frame = frame


class TopicNotFoundError(StreamError):
    """A required topic is missing; the message lists the topics that are present."""


class UnsupportedEncodingError(StreamError):
    """A channel uses a message encoding or an image encoding memix_stream cannot decode."""


class DecodeError(StreamError):
    """A message could not be decoded (malformed CDR/protobuf, bad image bytes)."""


class StreamWarning(UserWarning):
    """Something in a stream was read by a documented rule rather than as written (for
    example duplicate image timestamps, of which the first is kept)."""
