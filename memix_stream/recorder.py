"""Recorder: write frames to a memix-profile MCAP file (atomically: temp file, then rename)."""

from __future__ import annotations

import contextvars
import io
import os
import tempfile
from collections.abc import Callable
from typing import Any, BinaryIO

import numpy as np

from memix_stream import profile, ros2
from memix_stream.imaging import exif_orientation_problem, image_format
from memix_stream.messages import (
    CalibrationMsg,
    CompressedMsg,
    ImageMsg,
    TransformMsg,
    matrix_to_quat,
)


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("memix")
    except Exception:  # not installed as a distribution
        return "0"


def _match_umask(path: str) -> None:
    """Give ``path`` (a ``mkstemp`` file, mode 0600) the mode ``open()`` would: 0666 & ~umask."""
    mask = os.umask(0o022)  # the umask can only be read by setting it
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)


_Msg = tuple[str, str, bytes]
"""A message ready to write: topic, schema name, CDR payload."""

RIGID_TOL = 1e-3
"""Largest |RᵀR − I| entry accepted in a [4, 4] pose's rotation block (datasets write ~1e-6)."""


def pose_to_tq(pose: Any) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Translation and quaternion (x, y, z, w) of a camera-to-world pose.

    ``pose`` is a [4, 4] rigid matrix (its rotation block orthonormal with det +1 within
    :data:`RIGID_TOL`, then projected to the nearest rotation; last row 0 0 0 1) or a
    7-vector ``[tx, ty, tz, qx, qy, qz, qw]`` (TUM order), which is stored exactly as given.
    A scaled, sheared or mirrored matrix is refused: projecting it would silently store
    another pose.
    """
    p = np.asarray(pose, dtype=np.float64)
    if not np.isfinite(p).all():
        raise ValueError("pose has non-finite values; pass pose=None for frames without one")
    if p.shape == (7,):
        if float(p[3:] @ p[3:]) < 1e-12:
            raise ValueError(f"pose quaternion {tuple(p[3:].tolist())} has no orientation (zero)")
        return (p[0], p[1], p[2]), (p[3], p[4], p[5], p[6])
    if p.shape != (4, 4):
        raise ValueError(f"pose must be [4, 4] camera-to-world or a 7-vector, got shape {p.shape}")
    rot = p[:3, :3]
    ortho = float(np.abs(rot.T @ rot - np.eye(3)).max())
    if ortho > RIGID_TOL or np.linalg.det(rot) <= 0 or np.abs(p[3] - [0, 0, 0, 1]).max() > 1e-6:
        raise ValueError(
            "pose is not a rigid camera-to-world matrix (rotation block orthonormal with "
            f"det +1 within {RIGID_TOL:g}, last row 0 0 0 1); got "
            f"{np.array2string(p, precision=4, separator=', ')}"
        )
    q = matrix_to_quat(rot)
    return (p[0, 3], p[1, 3], p[2, 3]), (q[0], q[1], q[2], q[3])


class Recorder:
    """Write a memix stream (docs/stream-format.md). Use as a context manager.

    Args:
        path: output ``.mcap``; written to a temp file beside it and renamed on success.
        image_format: how ``ndarray`` images are stored: ``"raw"`` (``sensor_msgs/Image``
            rgb8, default), ``"png"`` or ``"jpeg"`` (encoded once, ``CompressedImage``).
            ``bytes`` images (PNG/JPEG files) are always stored unchanged as CompressedImage.
        metadata: extra entries for the ``memix.dataset`` metadata record (str → str).
        compression: chunk compression ``"zstd"``, ``"lz4"`` or ``"none"``.
        chunk_size: target chunk size in bytes.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        image_format: str = "raw",
        metadata: dict[str, str] | None = None,
        compression: str = "zstd",
        chunk_size: int = 1 << 20,
    ):
        from mcap.writer import CompressionType, Writer

        if image_format not in ("raw", "png", "jpeg"):
            raise ValueError(f"image_format must be raw, png or jpeg, got {image_format!r}")
        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        if compression not in comp:
            raise ValueError(f"compression must be one of {sorted(comp)}, got {compression!r}")
        self.path = os.fspath(path)
        self.image_format = image_format
        d = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(d):
            raise FileNotFoundError(f"cannot write {self.path}: the directory {d} does not exist")
        if os.path.isdir(self.path):
            raise IsADirectoryError(f"cannot write {self.path}: it is a directory")
        fd, self._tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".mcap", dir=d)
        self._f: BinaryIO = os.fdopen(fd, "wb")
        self._w = Writer(self._f, chunk_size=chunk_size, compression=comp[compression])
        self._w.start(profile="ros2", library=f"memix_stream {_version()}")
        meta = {
            "profile": f"memix-stream/{profile.PROFILE_VERSION}",
            "source": "recorder",
            "depth_unit": "m",
            "depth_invalid": "0 or NaN",
            "pose_convention": "c2w",
            "camera_axes": "opencv (x right, y down, z forward)",
            "timestamps": "ns; log_time == publish_time == header.stamp",
            "converter": f"memix_stream {_version()}",
        }
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        self.metadata: dict[str, str] = meta
        """The ``memix.dataset`` record; written on close, so entries may be added until then."""
        self._channels: dict[str, int] = {}
        self._last: dict[str, int] = {}
        self._count: dict[str, int] = {}
        self._n = 0
        self._rgb_kind: str | None = None
        self._done = False

    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._w.register_schema(schema, "ros2msg", ros2.SCHEMAS[schema].encode())
            cid = self._w.register_channel(topic, "cdr", sid)
            self._channels[topic] = cid
        return cid

    def _put(self, topic: str, schema: str, t: int, data: bytes) -> None:
        self._ordered(topic, t)
        n = self._count.get(topic, 0)
        cid = self._channel(topic, schema)
        self._w.add_message(cid, log_time=t, data=data, publish_time=t, sequence=n)
        self._last[topic] = t
        self._count[topic] = n + 1

    def _check(self, timestamp_ns: int) -> int:
        if self._done:
            raise RuntimeError(f"{self.path}: recorder is closed")
        if isinstance(timestamp_ns, bool) or not isinstance(timestamp_ns, (int, np.integer)):
            raise TypeError(
                f"timestamp_ns must be an integer (ns), got {type(timestamp_ns).__name__}"
            )
        t = int(timestamp_ns)
        if not 0 <= t < 2**63:
            raise ValueError(f"timestamp {t} ns is out of range [0, 2^63)")
        return t

    def _ordered(self, topic: str, t: int) -> None:
        last = self._last.get(topic)
        if last is not None and t <= last:
            raise ValueError(f"{topic}: timestamp {t} ns is not after the previous {last} ns")

    def _image_msg(self, t: int, image: np.ndarray | bytes) -> tuple[_Msg, int, int, str]:
        """The message of one colour image, its width, height and kind (nothing written)."""
        fid = profile.CAMERA_FRAME
        if isinstance(image, (bytes, bytearray, memoryview)):
            data = bytes(image)
            fmt = image_format(data)
            from PIL import Image

            try:
                with Image.open(io.BytesIO(data)) as im:
                    w, h = im.size
                    problem = exif_orientation_problem(im)
            except Exception as exc:  # Pillow raises assorted errors on a damaged header
                raise ValueError(
                    f"image at t={t}: the {fmt} bytes are not a readable image "
                    f"({type(exc).__name__})"
                ) from None
            if problem is not None:
                raise ValueError(f"image at t={t}: {problem}")
            msg = ros2.encode_compressed(CompressedMsg(t, fid, fmt, data))
            topic = profile.RGB_COMPRESSED_TOPIC
            return (topic, "sensor_msgs/msg/CompressedImage", msg), w, h, "compressed"
        arr = np.asarray(image)
        if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
            raise ValueError(
                f"image at t={t}: must be [H, W, 3] uint8, got {arr.shape} {arr.dtype}"
            )
        h, w = arr.shape[:2]
        if self.image_format == "raw":
            data = np.ascontiguousarray(arr).tobytes()
            msg = ros2.encode_image(ImageMsg(t, fid, h, w, "rgb8", False, 3 * w, data))
            return (profile.RGB_TOPIC, "sensor_msgs/msg/Image", msg), w, h, "raw"
        from PIL import Image

        buf = io.BytesIO()
        kind = "PNG" if self.image_format == "png" else "JPEG"
        Image.fromarray(arr).save(buf, format=kind, quality=95)
        msg = ros2.encode_compressed(CompressedMsg(t, fid, self.image_format, buf.getvalue()))
        topic = profile.RGB_COMPRESSED_TOPIC
        return (topic, "sensor_msgs/msg/CompressedImage", msg), w, h, "compressed"

    def add_image(self, timestamp_ns: int, image: np.ndarray | bytes) -> tuple[int, int]:
        """Write one colour image; returns its ``(width, height)``.

        ``image`` is [H, W, 3] uint8 RGB (stored per ``image_format``) or the bytes of a PNG/JPEG
        file, stored unchanged as ``sensor_msgs/CompressedImage``.
        """
        t = self._check(timestamp_ns)
        (topic, schema, msg), w, h, kind = self._image_msg(t, image)
        self._rgb(kind)
        self._put(topic, schema, t, msg)
        return w, h

    def _intrinsics_msg(
        self, t: int, k: np.ndarray, width: int, height: int, distortion: np.ndarray | None
    ) -> _Msg:
        kk = np.asarray(k, dtype=np.float64)
        if kk.shape != (3, 3) or not np.isfinite(kk).all():
            raise ValueError(
                f"intrinsics at t={t}: must be a finite [3, 3] K, got shape {kk.shape}"
            )
        if not (kk[0, 0] > 0 and kk[1, 1] > 0 and kk[2].tolist() == [0.0, 0.0, 1.0]):
            raise ValueError(
                f"intrinsics at t={t}: K must be a pinhole matrix [[fx, 0, cx], [0, fy, cy], "
                f"[0, 0, 1]] with fx, fy > 0 (pixels), got {kk.tolist()}"
            )
        for name, v in (("width", width), ("height", height)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 < v < 2**32:
                raise ValueError(
                    f"intrinsics at t={t}: {name} must be a positive integer, got {v!r}"
                )
        d = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64).ravel()
        if not np.isfinite(d).all():
            raise ValueError(f"intrinsics at t={t}: distortion {d.tolist()} is not finite")
        p = np.zeros((3, 4))
        p[:, :3] = kk
        cal = CalibrationMsg(
            t, profile.CAMERA_FRAME, int(height), int(width), "plumb_bob",
            d, kk.ravel(), np.eye(3).ravel(), p.ravel(),
        )  # fmt: skip
        return profile.CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", ros2.encode_calibration(cal)

    def add_intrinsics(
        self,
        timestamp_ns: int,
        k: np.ndarray,
        width: int,
        height: int,
        distortion: np.ndarray | None = None,
    ) -> None:
        """Write a CameraInfo: pinhole ``k`` [3, 3] (pixels) of a ``width`` × ``height`` image;
        ``distortion`` = plumb_bob ``(k1, k2, p1, p2, k3)`` if the images are not rectified."""
        t = self._check(timestamp_ns)
        topic, schema, msg = self._intrinsics_msg(t, k, width, height, distortion)
        self._put(topic, schema, t, msg)

    def _depth_msg(self, t: int, depth: np.ndarray) -> _Msg:
        dep = np.asarray(depth)
        if dep.ndim != 2 or dep.dtype.kind != "f":
            raise ValueError(
                f"depth at t={t}: must be [H, W] float metres, got {dep.shape} {dep.dtype}"
            )
        dep = np.ascontiguousarray(dep, dtype="<f4")
        dh, dw = dep.shape
        msg = ros2.encode_image(
            ImageMsg(t, profile.CAMERA_FRAME, dh, dw, "32FC1", False, 4 * dw, dep.tobytes())
        )
        return profile.DEPTH_TOPIC, "sensor_msgs/msg/Image", msg

    def add_depth(self, timestamp_ns: int, depth: np.ndarray) -> None:
        """Write a depth image: [H, W] metres, stored as float32 32FC1 (0 / NaN = invalid)."""
        t = self._check(timestamp_ns)
        topic, schema, msg = self._depth_msg(t, depth)
        self._put(topic, schema, t, msg)

    def _pose_msg(self, t: int, pose: np.ndarray) -> _Msg:
        tr, q = pose_to_tq(pose)
        tf = TransformMsg(t, profile.WORLD_FRAME, profile.CAMERA_FRAME, tr, q)
        return profile.TF_TOPIC, "tf2_msgs/msg/TFMessage", ros2.encode_transforms([tf])

    def add_pose(self, timestamp_ns: int, pose: np.ndarray) -> None:
        """Write a camera-to-world pose: [4, 4] or ``[tx, ty, tz, qx, qy, qz, qw]`` (exact)."""
        t = self._check(timestamp_ns)
        topic, schema, msg = self._pose_msg(t, pose)
        self._put(topic, schema, t, msg)

    frame_listener: contextvars.ContextVar[Callable[[], None] | None] = contextvars.ContextVar(
        "memix_stream_frame_listener", default=None
    )
    """Called (no arguments) after every frame :meth:`add_frame` writes, by any recorder in
    this context: how ``memix stream convert`` shows progress without touching converters."""

    def add_frame(
        self,
        timestamp_ns: int,
        image: np.ndarray | bytes,
        *,
        depth: np.ndarray | None = None,
        intrinsics: np.ndarray | None = None,
        pose: np.ndarray | None = None,
    ) -> None:
        """Append one frame, every part stamped ``timestamp_ns`` (integer ns, increasing).

        Every part is checked before any is written: a refused frame leaves nothing behind
        (never an image without the depth or pose given with it).

        Args:
            timestamp_ns: integer ns, strictly increasing.
            image: [H, W, 3] uint8 RGB, or the bytes of a PNG/JPEG file (stored unchanged).
            depth: [H, W] metres (stored as float32 32FC1; 0 / NaN = invalid), or None.
            intrinsics: [3, 3] pinhole K in pixels, or None.
            pose: camera-to-world, [4, 4] or ``[tx, ty, tz, qx, qy, qz, qw]``, or None.
        """
        t = self._check(timestamp_ns)
        img, w, h, kind = self._image_msg(t, image)
        msgs = [img]
        if intrinsics is not None:
            msgs.append(self._intrinsics_msg(t, intrinsics, w, h, None))
        if depth is not None:
            msgs.append(self._depth_msg(t, depth))
        if pose is not None:
            msgs.append(self._pose_msg(t, pose))
        for topic, _, _ in msgs:
            self._ordered(topic, t)
        self._rgb(kind)
        for topic, schema, data in msgs:
            self._put(topic, schema, t, data)
        self._n += 1
        listener = Recorder.frame_listener.get()
        if listener is not None:
            listener()

    def add(self, frame: Any) -> None:
        """Append a :class:`memix_stream.Frame` (its timestamp, image, depth, intrinsics, pose)."""
        self.add_frame(
            frame.timestamp_ns,
            frame.image,
            depth=frame.depth,
            intrinsics=frame.intrinsics,
            pose=frame.pose,
        )

    def _rgb(self, kind: str) -> None:
        if self._rgb_kind is None:
            self._rgb_kind = kind
        elif self._rgb_kind != kind:
            raise ValueError(
                f"a stream stores all images one way; this one started as {self._rgb_kind!r}, "
                f"this image is {kind!r}"
            )

    @property
    def frames_written(self) -> int:
        """Frames written with :meth:`add_frame`."""
        return self._n

    def close(self) -> None:
        """Finish the file and move it into place."""
        if self._done:
            return
        self._done = True
        self._w.add_metadata(
            profile.METADATA_NAME, {str(k): str(v) for k, v in self.metadata.items()}
        )
        try:
            self._w.finish()
            self._f.close()
            _match_umask(self._tmp)
            os.replace(self._tmp, self.path)
        except BaseException:
            self._f.close()
            if os.path.exists(self._tmp):
                os.unlink(self._tmp)
            raise

    def abort(self) -> None:
        """Discard the partial output (the target path is left untouched)."""
        if self._done:
            return
        self._done = True
        self._f.close()
        if os.path.exists(self._tmp):
            os.unlink(self._tmp)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
