"""ROS 2 message codec (CDR, little- or big-endian, plain CDR and CDR2) for the profile's types.

Only the fixed, standard layouts of ``sensor_msgs/Image``, ``sensor_msgs/CompressedImage``,
``sensor_msgs/CameraInfo`` and ``tf2_msgs/TFMessage`` are handled, keyed by schema name, so
files from any ROS 2 writer decode whatever their schema text (``ros2msg`` or ``ros2idl``).
The schema texts below are the concatenated ``.msg`` definitions that Foxglove and
mcap-ros2-support parse.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
from mcap_ros2._dynamic import serialize_dynamic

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

_SEP = "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"

SCHEMAS: dict[str, str] = {
    "sensor_msgs/msg/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + _SEP + _HEADER + _SEP + _TIME
    ),
    "sensor_msgs/msg/CompressedImage": (
        "std_msgs/Header header\nstring format\nuint8[] data\n" + _SEP + _HEADER + _SEP + _TIME
    ),
    "sensor_msgs/msg/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
        "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n"
        + _SEP
        + _HEADER
        + _SEP
        + _TIME
        + _SEP
        + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\n"
        "uint32 height\nuint32 width\nbool do_rectify\n"
    ),
    "tf2_msgs/msg/TFMessage": (
        "geometry_msgs/TransformStamped[] transforms\n"
        + _SEP
        + "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/Transform transform\n"
        + _SEP
        + _HEADER
        + _SEP
        + _TIME
        + _SEP
        + "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n"
        "geometry_msgs/Quaternion rotation\n"
        + _SEP
        + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
        + _SEP
        + "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
    ),
}
"""ROS 2 schema name → ``ros2msg`` schema text."""

KIND_OF_SCHEMA = {
    "sensor_msgs/Image": IMAGE,
    "sensor_msgs/CompressedImage": COMPRESSED,
    "sensor_msgs/CameraInfo": CALIBRATION,
    "tf2_msgs/TFMessage": TRANSFORM,
}


def schema_kind(name: str) -> str | None:
    """Message kind of a ROS 2 schema name (``pkg/msg/Type`` or ``pkg/Type``), else None."""
    return KIND_OF_SCHEMA.get(name.replace("/msg/", "/"))


# ------------------------------------------------------------------------------------ encode
#
# Encoding goes through mcap-ros2-support's own serializer (built from the schema texts above),
# so the bytes written here are exactly what that package and Foxglove read back.


@functools.cache
def _encoder(schema_name: str) -> Callable[[dict[str, Any]], bytes]:
    return serialize_dynamic(schema_name, SCHEMAS[schema_name])[schema_name]


def encode(schema_name: str, msg: dict[str, Any]) -> bytes:
    """CDR (little-endian) payload of ``msg`` (a dict of the ROS 2 fields) for a schema in
    :data:`SCHEMAS` (``pkg/msg/Type``); raises KeyError for any other schema name."""
    return _encoder(schema_name)(msg)


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if not -(2**31) <= sec < 2**31:
        raise ValueError(f"timestamp {stamp_ns} ns does not fit a ROS 2 Time (int32 seconds)")
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id}


def encode_image(m: ImageMsg) -> bytes:
    return encode(
        "sensor_msgs/msg/Image",
        {
            "header": _header(m.stamp_ns, m.frame_id),
            "height": m.height,
            "width": m.width,
            "encoding": m.encoding,
            "is_bigendian": 1 if m.is_bigendian else 0,
            "step": m.step,
            "data": bytes(m.data),
        },
    )


def encode_compressed(m: CompressedMsg) -> bytes:
    return encode(
        "sensor_msgs/msg/CompressedImage",
        {"header": _header(m.stamp_ns, m.frame_id), "format": m.format, "data": bytes(m.data)},
    )


def _f64s(values: Any, n: int | None, field: str) -> list[float]:
    a = np.asarray(values, dtype=np.float64).ravel()
    if n is not None and a.size != n:
        raise ValueError(f"CameraInfo field {field} needs {n} values, got {a.size}")
    return a.tolist()


def encode_calibration(m: CalibrationMsg) -> bytes:
    """CameraInfo with zero binning and an empty region of interest."""
    return encode(
        "sensor_msgs/msg/CameraInfo",
        {
            "header": _header(m.stamp_ns, m.frame_id),
            "height": m.height,
            "width": m.width,
            "distortion_model": m.distortion_model,
            "d": _f64s(m.d, None, "d"),
            "k": _f64s(m.k, 9, "k"),
            "r": _f64s(m.r, 9, "r"),
            "p": _f64s(m.p, 12, "p"),
            "binning_x": 0,
            "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        },
    )


def encode_transforms(ts: list[TransformMsg]) -> bytes:
    """TFMessage of ``parent → child`` transforms (rotation as x, y, z, w)."""
    return encode(
        "tf2_msgs/msg/TFMessage",
        {
            "transforms": [
                {
                    "header": _header(t.stamp_ns, t.parent),
                    "child_frame_id": t.child,
                    "transform": {
                        "translation": dict(zip("xyz", map(float, t.translation))),
                        "rotation": dict(zip("xyzw", map(float, t.rotation))),
                    },
                }
                for t in ts
            ]
        },
    )


# ------------------------------------------------------------------------------------ decode


class _Dec:
    __slots__ = ("d", "e", "maxalign", "pos")

    def __init__(self, data: bytes | memoryview):
        if len(data) < 4:
            raise DecodeError(f"CDR payload of {len(data)} bytes has no encapsulation header")
        kind = data[1]
        if data[0] != 0 or kind not in (0, 1, 6, 7):
            raise DecodeError(f"unsupported CDR encapsulation {bytes(data[:2]).hex()}")
        self.d = data
        self.e = "<" if kind & 1 else ">"
        self.maxalign = 8 if kind in (0, 1) else 4
        self.pos = 4

    def _take(self, n: int, align: int) -> int:
        a = min(align, self.maxalign)
        p = self.pos + (-(self.pos - 4)) % a
        if p + n > len(self.d):
            raise DecodeError(f"CDR payload ends at {len(self.d)}, needs {p + n} bytes")
        self.pos = p + n
        return p

    def u8(self) -> int:
        return self.d[self._take(1, 1)]

    def u32(self) -> int:
        return struct.unpack_from(self.e + "I", self.d, self._take(4, 4))[0]

    def i32(self) -> int:
        return struct.unpack_from(self.e + "i", self.d, self._take(4, 4))[0]

    def string(self) -> str:
        n = self.u32()
        p = self._take(n, 1)
        raw = bytes(self.d[p : p + n])
        try:
            return raw.rstrip(b"\x00").decode("utf-8")
        except UnicodeDecodeError:
            raise DecodeError(f"CDR string {raw[:32]!r} is not UTF-8") from None

    def octets(self) -> memoryview:
        n = self.u32()
        p = self._take(n, 1)
        return memoryview(self.d)[p : p + n]

    def f64s(self, n: int) -> np.ndarray:
        if n == 0:
            return np.zeros(0, dtype=np.float64)
        p = self._take(8 * n, 8)
        return np.frombuffer(self.d, dtype=self.e + "f8", count=n, offset=p).astype(np.float64)

    def header(self) -> tuple[int, str]:
        sec = self.i32()
        nsec = self.u32()
        return sec * 1_000_000_000 + nsec, self.string()


def decode(kind: str, data: bytes | memoryview) -> object:
    """Decode a CDR payload of message kind ``kind``; raises :class:`DecodeError`."""
    r = _Dec(data)
    if kind == IMAGE:
        stamp, fid = r.header()
        h, w = r.u32(), r.u32()
        enc = r.string()
        big = bool(r.u8())
        step = r.u32()
        return ImageMsg(stamp, fid, h, w, enc, big, step, r.octets())
    if kind == COMPRESSED:
        stamp, fid = r.header()
        fmt = r.string()
        return CompressedMsg(stamp, fid, fmt, r.octets())
    if kind == CALIBRATION:
        stamp, fid = r.header()
        h, w = r.u32(), r.u32()
        model = r.string()
        nd = r.u32()
        if nd > 64:
            raise DecodeError(f"CameraInfo has {nd} distortion coefficients (damaged?)")
        d = r.f64s(nd)
        return CalibrationMsg(stamp, fid, h, w, model, d, r.f64s(9), r.f64s(9), r.f64s(12))
    if kind == TRANSFORM:
        n = r.u32()
        if n > 100_000:
            raise DecodeError(f"TFMessage claims {n} transforms (damaged?)")
        out = []
        for _ in range(n):
            stamp, parent = r.header()
            child = r.string()
            v = r.f64s(7)
            out.append(TransformMsg(stamp, parent, child, tuple(v[:3]), tuple(v[3:])))
        return out
    raise DecodeError(f"no ROS 2 decoder for message kind {kind!r}")
