"""Per-channel decoders: schema name + message encoding → a function giving neutral records."""

from __future__ import annotations

from collections.abc import Callable

from memix_stream import foxglove, ros2
from memix_stream.errors import DecodeError, UnsupportedEncodingError
from memix_stream.mcap_io import Channel, McapIndex

SUPPORTED_ENCODINGS = ("cdr", "protobuf", "json")


def channel_kind(index: McapIndex, ch: Channel) -> str | None:
    """Message kind (image, compressed, calibration, transform) a channel carries, or None."""
    schema = index.schemas.get(ch.schema_id)
    if schema is None:
        return None
    return ros2.schema_kind(schema.name) or foxglove.schema_kind(schema.name)


def schema_name(index: McapIndex, ch: Channel) -> str:
    s = index.schemas.get(ch.schema_id)
    return s.name if s is not None else "(no schema)"


def make_decoder(index: McapIndex, ch: Channel) -> Callable[[bytes | memoryview], object]:
    """A decoder for ``ch``'s payloads; raises :class:`UnsupportedEncodingError` if none fits."""
    schema = index.schemas.get(ch.schema_id)
    kind = channel_kind(index, ch)
    if schema is None or kind is None:
        raise UnsupportedEncodingError(
            f"{index.path}: topic {ch.topic!r} has schema {schema_name(index, ch)!r}, which is not "
            "an image, calibration or transform type"
        )
    if ros2.schema_kind(schema.name) is not None:
        if ch.message_encoding != "cdr":
            raise UnsupportedEncodingError(
                f"{index.path}: topic {ch.topic!r} ({schema.name}): unsupported message encoding "
                f"{ch.message_encoding!r} (ROS 2 types must use 'cdr')"
            )
        return lambda data: ros2.decode(kind, data)
    try:
        return foxglove.make_decoder(
            kind, schema.id, schema.name, schema.encoding, schema.data, ch.message_encoding
        )
    except DecodeError as exc:
        raise UnsupportedEncodingError(f"{index.path}: topic {ch.topic!r}: {exc}") from None
