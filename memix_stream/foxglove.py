"""Foxglove schema codec: ``foxglove.RawImage``, ``CompressedImage``, ``CameraCalibration``,
``FrameTransform`` / ``FrameTransforms``, protobuf-encoded (classes built from the file's own
``FileDescriptorSet`` by mcap-protobuf-support) or JSON-encoded (bytes fields in base64).
"""

from __future__ import annotations

import base64
import json
import math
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


def _obj(v: Any, name: str) -> Any:
    """``v`` as the value of a sub-message field ``name``: ``{}`` when absent; a JSON value
    that is not an object (``[0, 0, 0, 1]`` for a rotation) is a :class:`DecodeError`, never
    read as all defaults (an identity rotation, a zero timestamp)."""
    if v is None:
        return {}
    if not isinstance(v, dict) and not hasattr(v, "DESCRIPTOR"):  # neither JSON nor protobuf
        raise DecodeError(f"field {name!r} is {v!r}, expected an object")
    return v


def _int(m: Any, name: str, default: int = 0) -> int:
    """Integer field ``name`` (a JSON number may be written as 4.0, never 4.5 or "4")."""
    v = _get(m, name)
    if v is None:
        return default
    if (
        isinstance(v, bool)
        or not isinstance(v, (int, float, np.integer))
        or not math.isfinite(v)  # JSON Infinity / NaN: int() would raise OverflowError
        or v != int(v)
    ):
        raise DecodeError(f"field {name!r} is {v!r}, expected an integer")
    return int(v)


def _str(m: Any, name: str) -> str:
    v = _get(m, name)
    if v is None:
        return ""
    if not isinstance(v, str):
        raise DecodeError(f"field {name!r} is {v!r}, expected a string")
    return v


def _stamp(m: Any, field: str = "timestamp") -> int:
    """Nanoseconds of a Time field: protobuf ``seconds``/``nanos``, JSON ``sec``/``nsec``."""
    ts = _get(m, field)
    if ts is None:
        return 0
    ts = _obj(ts, field)
    if isinstance(ts, dict):  # JSON encoding
        sec = _int(ts, "sec", _int(ts, "seconds"))
        return sec * 1_000_000_000 + _int(ts, "nsec", _int(ts, "nanos"))
    return _int(ts, "seconds") * 1_000_000_000 + _int(ts, "nanos")


def _bytes(m: Any, name: str = "data") -> bytes:
    v = _get(m, name)
    if isinstance(v, str):  # JSON encoding: base64
        try:
            return base64.b64decode(v, validate=True)
        except ValueError as exc:
            raise DecodeError(f"field {name!r} is not valid base64 ({exc})") from None
    if isinstance(v, (bytes, bytearray, memoryview)) or v is None:
        return bytes(v or b"")
    if isinstance(v, list):  # JSON written as a list of byte values
        try:
            return bytes(v)
        except (TypeError, ValueError):
            pass
    raise DecodeError(f"field {name!r} is not bytes (base64 text or a list of 0..255)")


def _floats(m: Any, name: str, n: int | None = None) -> np.ndarray:
    v = _get(m, name)
    try:
        a = np.array(list(v or ()), dtype=np.float64)
    except (TypeError, ValueError):
        raise DecodeError(f"field {name!r} is {v!r}, expected a list of numbers") from None
    if a.ndim != 1 or (n is not None and a.size != n):
        raise DecodeError(f"field {name!r} has {a.size} numbers, expected {n}")
    return a


def _float(m: Any, name: str, default: float) -> float:
    v = _get(m, name)
    if v is None:
        return default
    if isinstance(v, bool) or not isinstance(v, (int, float, np.number)):
        raise DecodeError(f"field {name!r} is {v!r}, expected a number")
    return float(v)


def _sub(m: Any, name: str) -> Any:
    """Sub-message ``name``; ``{}`` (all defaults) when absent. A protobuf message that never
    set it reads as zeros, so an unset rotation would be the invalid quaternion (0, 0, 0, 0)."""
    if hasattr(m, "HasField") and not m.HasField(name):
        return {}
    return _obj(_get(m, name), name)


def _transform(t: Any) -> TransformMsg:
    tr, rot = _sub(t, "translation"), _sub(t, "rotation")  # unset rotation = identity
    return TransformMsg(
        _stamp(t),
        _str(t, "parent_frame_id"),
        _str(t, "child_frame_id"),
        (_float(tr, "x", 0.0), _float(tr, "y", 0.0), _float(tr, "z", 0.0)),
        (
            _float(rot, "x", 0.0),
            _float(rot, "y", 0.0),
            _float(rot, "z", 0.0),
            _float(rot, "w", 1.0),
        ),
    )


def convert(kind: str, schema_name: str, m: Any) -> object:
    """Map a decoded Foxglove message (protobuf object or JSON dict) to a neutral record.

    Raises :class:`DecodeError` naming the field when one has the wrong type.
    """
    if kind == IMAGE:
        return ImageMsg(
            _stamp(m),
            _str(m, "frame_id"),
            _int(m, "height"),
            _int(m, "width"),
            _str(m, "encoding"),
            False,  # Foxglove RawImage multi-byte encodings are little-endian
            _int(m, "step"),
            _bytes(m),
        )
    if kind == COMPRESSED:
        return CompressedMsg(_stamp(m), _str(m, "frame_id"), _str(m, "format"), _bytes(m))
    if kind == CALIBRATION:
        r, p, k = _floats(m, "R"), _floats(m, "P"), _floats(m, "K")
        if k.size == 0:  # no K: uncalibrated (as an all-zero ROS CameraInfo K)
            k = np.zeros(9)
        elif k.size != 9:
            raise DecodeError(f"field 'K' has {k.size} numbers, expected 9")
        return CalibrationMsg(
            _stamp(m),
            _str(m, "frame_id"),
            _int(m, "height"),
            _int(m, "width"),
            _str(m, "distortion_model"),
            _floats(m, "D"),
            k,
            r if r.size == 9 else np.eye(3).ravel(),
            p if p.size == 12 else np.zeros(12),
        )
    if kind == TRANSFORM:
        if schema_name == "foxglove.FrameTransforms":
            ts = _get(m, "transforms") or ()
            if isinstance(ts, (str, dict)):
                raise DecodeError(f"field 'transforms' is {ts!r}, expected a list")
            return [_transform(_obj(t, "transforms[]")) for t in ts]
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

        try:
            from mcap_protobuf.decoder import DecoderFactory
        except ImportError:
            raise DecodeError(
                f"schema {schema_name!r}: protobuf channels need the 'foxglove' extra "
                "(mcap-protobuf-support is not installed): pip install 'memix[foxglove]'"
            ) from None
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
            except (ValueError, UnicodeDecodeError, RecursionError) as exc:
                # RecursionError: nesting deeper than the interpreter's stack (hostile input)
                raise DecodeError(f"malformed JSON {schema_name} message ({exc})") from None
            if not isinstance(obj, dict):
                raise DecodeError(f"JSON {schema_name} message is not an object")
            try:
                return convert(kind, schema_name, obj)
            except (TypeError, ValueError, AttributeError) as exc:  # a field of an odd type
                raise DecodeError(f"malformed JSON {schema_name} message ({exc})") from None

        return dec_json
    raise DecodeError(
        f"schema {schema_name!r} with message encoding {message_encoding!r} / schema encoding "
        f"{schema_encoding!r} is not supported (supported: protobuf, json)"
    )
