"""Foxglove schema codec: ``foxglove.RawImage``, ``CompressedImage``, ``CameraCalibration``,
``FrameTransform`` / ``FrameTransforms``, protobuf-encoded (classes built from the file's own
``FileDescriptorSet`` by mcap-protobuf-support) or JSON-encoded (bytes fields in base64).
"""

from __future__ import annotations

import base64
import json
from collections.abc import Callable
from typing import Any

import numpy as np

from memix_stream.errors import DecodeError
from memix_stream.messages import (
    CALIBRATION,
    COMPRESSED,
    IMAGE,
    TRANSFORM,
    CalibrationMsg,
    CompressedMsg,
    ImageMsg,
    TransformMsg,
)

KIND_OF_SCHEMA = {
    "foxglove.RawImage": IMAGE,
    "foxglove.CompressedImage": COMPRESSED,
    "foxglove.CameraCalibration": CALIBRATION,
    "foxglove.FrameTransform": TRANSFORM,
    "foxglove.FrameTransforms": TRANSFORM,
}


def schema_kind(name: str) -> str | None:
    """Message kind of a Foxglove schema name, else None."""
    return KIND_OF_SCHEMA.get(name)


def _get(m: Any, name: str, default: Any = None) -> Any:
    if isinstance(m, dict):
        return m.get(name, default)
    return getattr(m, name, default)


def _stamp(m: Any, field: str = "timestamp") -> int:
    ts = _get(m, field)
    if ts is None:
        return 0
    return int(_get(ts, "seconds", 0) or 0) * 1_000_000_000 + int(_get(ts, "nanos", 0) or 0)


def _bytes(v: Any) -> bytes:
    if isinstance(v, str):  # JSON encoding: base64
        try:
            return base64.b64decode(v, validate=True)
        except ValueError as exc:
            raise DecodeError(f"bytes field is not valid base64 ({exc})") from None
    return bytes(v or b"")


def _floats(v: Any, n: int | None = None) -> np.ndarray:
    a = np.array(list(v or ()), dtype=np.float64)
    if n is not None and a.size != n:
        raise DecodeError(f"expected {n} numbers, got {a.size}")
    return a


def _transform(t: Any) -> TransformMsg:
    tr, rot = _get(t, "translation") or {}, _get(t, "rotation") or {}
    return TransformMsg(
        _stamp(t),
        str(_get(t, "parent_frame_id", "")),
        str(_get(t, "child_frame_id", "")),
        tuple(float(_get(tr, k, 0.0) or 0.0) for k in "xyz"),
        (
            *(float(_get(rot, k, 0.0) or 0.0) for k in "xyz"),
            float(_get(rot, "w")) if _get(rot, "w") is not None else 1.0,
        ),
    )


def convert(kind: str, schema_name: str, m: Any) -> object:
    """Map a decoded Foxglove message (protobuf object or JSON dict) to a neutral record."""
    if kind == IMAGE:
        return ImageMsg(
            _stamp(m),
            str(_get(m, "frame_id", "")),
            int(_get(m, "height", 0)),
            int(_get(m, "width", 0)),
            str(_get(m, "encoding", "")),
            False,  # Foxglove RawImage multi-byte encodings are little-endian
            int(_get(m, "step", 0)),
            _bytes(_get(m, "data")),
        )
    if kind == COMPRESSED:
        return CompressedMsg(
            _stamp(m),
            str(_get(m, "frame_id", "")),
            str(_get(m, "format", "")),
            _bytes(_get(m, "data")),
        )
    if kind == CALIBRATION:
        return CalibrationMsg(
            _stamp(m),
            str(_get(m, "frame_id", "")),
            int(_get(m, "height", 0)),
            int(_get(m, "width", 0)),
            str(_get(m, "distortion_model", "")),
            _floats(_get(m, "D")),
            _floats(_get(m, "K"), 9),
            _floats(_get(m, "R")) if len(list(_get(m, "R") or ())) == 9 else np.eye(3).ravel(),
            _floats(_get(m, "P")) if len(list(_get(m, "P") or ())) == 12 else np.zeros(12),
        )
    if kind == TRANSFORM:
        if schema_name == "foxglove.FrameTransforms":
            return [_transform(t) for t in (_get(m, "transforms") or ())]
        return [_transform(m)]
    raise DecodeError(f"no Foxglove decoder for message kind {kind!r}")


def make_decoder(
    kind: str,
    schema_id: int,
    schema_name: str,
    schema_encoding: str,
    schema_data: bytes,
    message_encoding: str,
) -> Callable[[bytes | memoryview], object]:
    """A function decoding one channel's payloads to neutral records.

    Raises :class:`DecodeError` if the encoding pair is not protobuf/protobuf or json/*.
    """
    if message_encoding == "protobuf" and schema_encoding == "protobuf":
        from mcap.records import Schema as McapSchema
        from mcap_protobuf.decoder import DecoderFactory

        try:
            fn = DecoderFactory().decoder_for(
                "protobuf",
                McapSchema(id=schema_id, name=schema_name, encoding="protobuf", data=schema_data),
            )
        except Exception as exc:  # protobuf raises assorted errors on a bad descriptor set
            raise DecodeError(
                f"schema {schema_name!r}: cannot load its protobuf descriptors ({exc})"
            ) from None
        if fn is None:
            raise DecodeError(f"schema {schema_name!r}: no protobuf decoder")

        def dec(data: bytes | memoryview) -> object:
            try:
                msg = fn(bytes(data))
            except Exception as exc:  # google.protobuf.message.DecodeError and friends
                raise DecodeError(f"malformed protobuf {schema_name} message ({exc})") from None
            return convert(kind, schema_name, msg)

        return dec
    if message_encoding == "json":

        def dec_json(data: bytes | memoryview) -> object:
            try:
                obj = json.loads(bytes(data))
            except (ValueError, UnicodeDecodeError) as exc:
                raise DecodeError(f"malformed JSON {schema_name} message ({exc})") from None
            if not isinstance(obj, dict):
                raise DecodeError(f"JSON {schema_name} message is not an object")
            return convert(kind, schema_name, obj)

        return dec_json
    raise DecodeError(
        f"schema {schema_name!r} with message encoding {message_encoding!r} / schema encoding "
        f"{schema_encoding!r} is not supported (supported: protobuf, json)"
    )
