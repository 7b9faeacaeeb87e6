"""Stream reader: ``memix_stream.open(path)`` → frames (RGB + depth + intrinsics + pose).

Memory is constant in the file length: the reader keeps an index of message positions
(24 bytes per message) and at most ``cache_chunks`` decompressed chunks; each frame's arrays
are fresh copies. Frame timestamps are MCAP log times (the profile writes
``log_time == publish_time == header.stamp``).
"""

from __future__ import annotations

import os
import warnings
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from typing import overload

import numpy as np

from memix_stream import calibration_match, profile
from memix_stream.association import associate_one_to_one, latest_at_or_before, nearest_candidates
from memix_stream.codec import make_decoder
from memix_stream.errors import (
    DecodeError,
    StreamCorruptError,
    StreamError,
    StreamWarning,
    UnsupportedEncodingError,
)
from memix_stream.imaging import color_array, depth_array
from memix_stream.intrinsics import cdr_body_after_header, pinhole_matrix
from memix_stream.mcap_io import Channel, McapFile
from memix_stream.messages import CalibrationMsg, TransformMsg
from memix_stream.topics import StreamTopics, detect
from memix_stream.transform_tree import chain_pose, links_of, static_links

_TREE_PROBE_MESSAGES = 50
"""At most this many pose messages are read at open to learn which frames have parents."""


@dataclass
class Frame:
    """One frame of a stream.

    Attributes:
        index: position of the frame in this stream (after start/end/stride/max_frames), from 0.
        timestamp_ns: log time of the RGB message, integer nanoseconds.
        image: [H, W, 3] uint8 RGB.
        intrinsics: [3, 3] float64 pinhole K (pixels) of the colour camera, or None.
        depth: [H', W'] float32 metres registered to the image (same view; usually H', W' =
            H, W, but a file may store depth at another resolution), 0 or NaN = invalid; or
            None.
        pose: [4, 4] float64 camera-to-world (OpenCV camera axes: x right, y down, z forward),
            or None.
    """

    index: int
    timestamp_ns: int
    image: np.ndarray
    intrinsics: np.ndarray | None = None
    depth: np.ndarray | None = None
    pose: np.ndarray | None = None


def _whole_float(v: object) -> bool:
    """A finite float with an integer value (``20e6``), not a bool."""
    return isinstance(v, (float, np.floating)) and bool(np.isfinite(v)) and float(v).is_integer()


class Stream:
    """A frame view of one MCAP file. Use :func:`open`; iterate, index or slice by frame.

    Args:
        path: the ``.mcap`` file.
        image_topic, depth_topic, calibration_topic, pose_topic: override auto-detection;
            ``""`` disables that stream.
        pose_frame: frame id of the camera in the transform tree (default: the image's frame
            id); the pose chains its transform up to the tree's root.
        start_ns, end_ns: keep RGB frames with ``start_ns <= t < end_ns`` (log time, ns). The
            ``*_ns`` options are integers, or floats with an integer value (``20e6``).
        stride: keep every ``stride``-th frame after the time window.
        max_frames: keep at most this many frames.
        tolerance_ns: default association tolerance (20 ms); ``depth_tolerance_ns`` and
            ``pose_tolerance_ns`` override it per stream. Depth is matched one-to-one, greedily
            by smallest |Δt| (TUM associate.py); poses are the nearest transform for the camera
            frame within tolerance; intrinsics the calibration with the latest header stamp at
            or before the image's, among those logged before the next image (a
            ``CameraInfo`` logged just after its image still belongs to it); unstamped ones
            by log time: the latest at or before the frame (the first one for frames before
            it). See :mod:`memix_stream.calibration_match`.
        validate_crcs: check chunk CRCs when present (detects flipped bytes).
        cache_chunks: decompressed chunks kept in memory.
        prefetch: read and decompress the next chunk in a background thread while frames are
            decoded (one extra chunk in memory).
        on_damage: ``"raise"``: iterating past the last readable frame of a damaged file raises
            :class:`StreamCorruptError`; ``"stop"``: iteration just ends there.

    Duplicate timestamps: image messages with the same log time are one frame, the first in
    file order; the others are dropped (``duplicates_dropped`` counts them) with a
    :class:`StreamWarning` naming the file, the count and the first repeated time, so a
    trajectory never carries a repeated stamp. The rule applies before the time window,
    ``stride`` and ``max_frames``.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        image_topic: str | None = None,
        depth_topic: str | None = None,
        calibration_topic: str | None = None,
        pose_topic: str | None = None,
        pose_frame: str | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
        stride: int = 1,
        max_frames: int | None = None,
        tolerance_ns: int = profile.DEFAULT_TOLERANCE_NS,
        depth_tolerance_ns: int | None = None,
        pose_tolerance_ns: int | None = None,
        validate_crcs: bool = True,
        cache_chunks: int = 4,
        prefetch: bool = True,
        on_damage: str = "raise",
    ):
        ints = {
            "stride": (stride, 1),
            "max_frames": (max_frames, 0),
            "start_ns": (start_ns, None),
            "end_ns": (end_ns, None),
            "tolerance_ns": (tolerance_ns, 0),
            "depth_tolerance_ns": (depth_tolerance_ns, 0),
            "pose_tolerance_ns": (pose_tolerance_ns, 0),
            "cache_chunks": (cache_chunks, 0),
        }
        for name, (v, low) in ints.items():
            if v is None and name not in ("stride", "tolerance_ns", "cache_chunks"):
                continue
            if name.endswith("_ns") and _whole_float(v):
                v = int(v)  # 20e6 ns, 1.5e9 ns: written as floats, exact as integers
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise TypeError(f"{name} must be an integer, got {v!r}")
            if low is not None and v < low:
                raise ValueError(f"{name} must be >= {low}, got {v}")
            ints[name] = (v, low)
        start_ns, end_ns = ints["start_ns"][0], ints["end_ns"][0]
        tolerance_ns = ints["tolerance_ns"][0]
        depth_tolerance_ns = ints["depth_tolerance_ns"][0]
        pose_tolerance_ns = ints["pose_tolerance_ns"][0]
        if on_damage not in ("raise", "stop"):
            raise ValueError(f"on_damage must be 'raise' or 'stop', got {on_damage!r}")
        self.on_damage = on_damage
        self._mf = McapFile(
            path, validate_crcs=validate_crcs, cache_chunks=cache_chunks, prefetch=prefetch
        )
        self.path = self._mf.path
        try:
            self.topics, ch = detect(
                self._mf,
                image_topic=image_topic,
                depth_topic=depth_topic,
                calibration_topic=calibration_topic,
                pose_topic=pose_topic,
                pose_frame=pose_frame,
            )
            self._setup(
                ch,
                start_ns,
                end_ns,
                stride,
                max_frames,
                tolerance_ns,
                depth_tolerance_ns,
                pose_tolerance_ns,
            )
        except BaseException:
            self._mf.close()
            raise

    def _setup(
        self,
        ch: dict[str, Channel],
        start_ns: int | None,
        end_ns: int | None,
        stride: int,
        max_frames: int | None,
        tol: int,
        dtol: int | None,
        ptol: int | None,
    ) -> None:
        idx = self._mf.index
        self._ch: dict[str, Channel] = ch
        self._dec = {role: make_decoder(idx, c) for role, c in ch.items()}
        rgb_t = idx.messages[ch["image"].id].log_time
        keep = self._first_of_each_time(rgb_t)
        if start_ns is not None:
            keep &= rgb_t >= start_ns
        if end_ns is not None:
            keep &= rgb_t < end_ns
        self.damage = idx.damage
        if idx.damage is not None:
            lasts = [
                int(idx.messages[c.id].log_time[-1])
                for r, c in ch.items()
                if r in ("depth", "pose")
            ]
            if lasts:
                keep &= rgb_t <= min(lasts) + tol
        sel = np.flatnonzero(keep)[::stride]
        if max_frames is not None:
            sel = sel[:max_frames]
        self._sel = sel
        # the damage matters to this view only if the view would have gone on past it
        self._cut_by_damage = (
            idx.damage is not None
            and (max_frames is None or len(sel) < max_frames)
            and (end_ns is None or len(rgb_t) == 0 or end_ns > int(rgb_t[-1]))
        )
        self._t = rgb_t[sel]
        self._depth_match = None
        if "depth" in ch:
            dt = idx.messages[ch["depth"].id].log_time
            self._depth_match = associate_one_to_one(self._t, dt, tol if dtol is None else dtol)
        self._pose_tol = tol if ptol is None else ptol
        self._calib_match = None
        self._calib_window = None
        if "calibration" in ch:
            cal_t = idx.messages[ch["calibration"].id].log_time
            self._calib_match = latest_at_or_before(self._t, cal_t)
            nxt = np.append(rgb_t[1:], np.iinfo(np.int64).max)[sel] if len(sel) else rgb_t[:0]
            self._calib_window = calibration_match.window_ends(cal_t, nxt)
        self._small: OrderedDict[tuple[str, int], object] = OrderedDict()
        self._static_links: dict[str, TransformMsg] = {}
        self._tree_children: frozenset[str] = frozenset()
        if "pose" in ch:
            self._static_links = static_links(self._mf)
            self._tree_children = frozenset(self._static_links) | self._first_children()
        self._last_calib: tuple[int, bytes | None, np.ndarray | None] | None = None
        self._calib_chosen: dict[int, int] = {}
        self._calib_is_cdr = "calibration" in ch and ch["calibration"].message_encoding == "cdr"
        self.metadata: dict[str, str] = {}
        for name, data in idx.metadata:
            if name == profile.METADATA_NAME:
                self.metadata.update(data)

    def _first_of_each_time(self, rgb_t: np.ndarray) -> np.ndarray:
        """[N] bool: True for the first image message at each log time (the index is sorted by
        log time, then file order); warns once when any is dropped."""
        keep = np.ones(len(rgb_t), dtype=bool)
        keep[1:] = rgb_t[1:] != rgb_t[:-1]
        self.duplicates_dropped = int(len(keep) - keep.sum())
        if self.duplicates_dropped:
            first = int(rgb_t[1:][~keep[1:]][0])
            warnings.warn(
                f"{self.path}: {self.duplicates_dropped} image message(s) repeat the timestamp of "
                f"the one before (first at {first} ns); kept the first message of each timestamp",
                StreamWarning,
                stacklevel=4,
            )
        return keep

    def _first_children(self) -> frozenset[str]:
        """Child frames of the pose topic's first messages: those in the chunk of its first
        message (topic detection has just read it, so this costs no chunk read), at most
        ``_TREE_PROBE_MESSAGES``. A chain that stops at one of these frames is broken (the
        frame has a parent), not complete."""
        refs = self._mf.index.messages[self._ch["pose"].id]
        first = int(refs.chunk[0])
        n = min(len(refs), _TREE_PROBE_MESSAGES)
        msgs = []
        for i in range(n):
            if first >= 0 and int(refs.chunk[i]) != first:
                break
            try:
                msgs.append(self._small_msg("pose", i))
            except (DecodeError, StreamCorruptError):
                continue  # reported when a frame needs it
        return frozenset(links_of(msgs))

    def __repr__(self) -> str:
        gt = [n for n, ok in (("depth", self.has_depth), ("pose", self.has_pose),
                              ("intrinsics", self.has_intrinsics)) if ok]  # fmt: skip
        return (
            f"<memix_stream.Stream {self.path!r}: {len(self)} frames, {self.topics.image}, gt={gt}>"
        )

    # ------------------------------------------------------------------ properties

    def __len__(self) -> int:
        return len(self._sel)

    @property
    def timestamps(self) -> np.ndarray:
        """[N] int64 ns log times of the frames."""
        return self._t.copy()

    @property
    def has_depth(self) -> bool:
        return self._depth_match is not None and bool((self._depth_match >= 0).any())

    @property
    def depth_frame_count(self) -> int:
        """Frames with an associated depth image."""
        return 0 if self._depth_match is None else int((self._depth_match >= 0).sum())

    @property
    def has_pose(self) -> bool:
        return "pose" in self._ch

    @property
    def has_intrinsics(self) -> bool:
        return "calibration" in self._ch

    def close(self) -> None:
        self._mf.close()

    def __enter__(self) -> Stream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ frames

    @overload
    def __getitem__(self, k: int) -> Frame: ...
    @overload
    def __getitem__(self, k: slice) -> list[Frame]: ...
    def __getitem__(self, k: int | slice) -> Frame | list[Frame]:
        """Frame ``k`` (negative counts from the end), or the frames of a slice as a list."""
        n = len(self)
        if isinstance(k, slice):
            return [self._frame(i) for i in range(*k.indices(n))]
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise TypeError(f"frame index must be an int or a slice, got {type(k).__name__}")
        if k < 0:
            k += n
        if not 0 <= k < n:
            extra = f"; {self._damage_text()}" if self._cut_by_damage else ""
            raise IndexError(f"{self.path}: frame {k} out of range (stream has {n} frames{extra})")
        return self._frame(int(k))

    def __iter__(self) -> Iterator[Frame]:
        return self.iter_frames()

    def iter_frames(self, start: int = 0) -> Iterator[Frame]:
        """Frames ``start, start+1, …`` in order (seeking to ``start`` costs one chunk read)."""
        for k in range(max(0, start), len(self)):
            yield self._frame(k)
        if self._cut_by_damage and self.on_damage == "raise":
            raise StreamCorruptError(
                f"{self.path}: {self._damage_text()}",
                path=self.path,
                position=self.damage.position,
                frame=len(self),
            )

    def _damage_text(self) -> str:
        d = self.damage
        return (
            f"the file is damaged at byte {d.position}: {d.reason}; frames 0..{len(self) - 1} "
            f"are readable, frame {len(self)} and later are lost"
        )

    def _small_msg(self, role: str, i: int) -> object:
        key = (role, i)
        hit = self._small.get(key)
        if hit is None:
            hit = self._dec[role](self._mf.read_message(self._ch[role].id, i).data)
            self._small[key] = hit
            if len(self._small) > 64:
                self._small.popitem(last=False)
        return hit

    def _calibration_of(self, k: int, image_msg: object) -> int:
        """Index of frame ``k``'s calibration message, by header stamp (calibration_match)."""
        assert self._calib_match is not None and self._calib_window is not None
        stamp = int(getattr(image_msg, "stamp_ns", 0) or 0)
        j = calibration_match.by_stamp(
            int(self._calib_match[k]),
            int(self._calib_window[k]),
            stamp,
            lambda i: int(getattr(self._small_msg("calibration", i), "stamp_ns", 0) or 0),
        )
        self._calib_chosen[k] = j
        if len(self._calib_chosen) > 64:
            self._calib_chosen.pop(next(iter(self._calib_chosen)))
        return j

    def _intrinsics(self, j: int) -> np.ndarray | None:
        """K [3, 3] of calibration message ``j`` (None if uncalibrated). Consecutive messages
        that differ only in their header (per-frame CameraInfo) are decoded once."""
        if self._last_calib is not None and self._last_calib[0] == j:
            return self._last_calib[2]
        data = self._mf.read_message(self._ch["calibration"].id, j).data
        body = cdr_body_after_header(data) if self._calib_is_cdr else None
        if body is not None and self._last_calib is not None and self._last_calib[1] == body:
            k = self._last_calib[2]
        else:
            cal = self._dec["calibration"](data)
            assert isinstance(cal, CalibrationMsg)
            k = pinhole_matrix(cal.k)
        self._last_calib = (j, body, k)
        return k

    def _pose(self, t: int) -> np.ndarray | None:
        """Camera-to-world at ``t`` (transform_tree.chain_pose): each link is the nearest
        transform of its child within the pose tolerance, else a static one."""
        lt = self._mf.index.messages[self._ch["pose"].id].log_time
        near = nearest_candidates(t, lt, self._pose_tol).tolist()
        links = links_of(self._small_msg("pose", j) for j in near)
        known = self._tree_children
        return chain_pose(
            self.topics.pose_frame or "", links, self._static_links, known.__contains__
        )

    def _frame(self, k: int) -> Frame:
        if self._mf.closed:
            raise StreamError(f"{self.path}: the stream is closed (frame {k} requested)")
        t = int(self._t[k])
        role = "image"
        try:
            raw = self._mf.read_message(self._ch["image"].id, int(self._sel[k]))
            image_msg = self._dec["image"](raw.data)
            image = color_array(image_msg)
            depth = None
            if self._depth_match is not None and self._depth_match[k] >= 0:
                role = "depth"
                j = int(self._depth_match[k])
                depth = depth_array(
                    self._dec["depth"](self._mf.read_message(self._ch["depth"].id, j).data)
                )
            intr = None
            if self._calib_match is not None:
                role = "calibration"
                k_raw = self._intrinsics(self._calibration_of(k, image_msg))
                intr = None if k_raw is None else k_raw.copy()
            pose = None
            if "pose" in self._ch:
                role = "pose"
                pose = self._pose(t)
        except StreamCorruptError as exc:
            raise StreamCorruptError(
                f"{exc} while reading frame {k} (t={t} ns, {self._ch[role].topic})",
                path=self.path,
                position=exc.position,
                frame=k,
            ) from None
        except UnsupportedEncodingError as exc:
            raise UnsupportedEncodingError(
                f"{self.path}: frame {k} (t={t} ns), topic {self._ch[role].topic}: {exc}"
            ) from None
        except (DecodeError, ValueError) as exc:
            raise StreamCorruptError(
                f"{self.path}: frame {k} (t={t} ns): cannot decode its {self._ch[role].topic} "
                f"message: {exc}",
                path=self.path,
                position=self._position(role, k),
                frame=k,
            ) from None
        return Frame(k, t, image, intr, depth, pose)

    def _position(self, role: str, k: int) -> int:
        refs = self._mf.index.messages[self._ch[role].id]
        if role == "image":
            i = int(self._sel[k])
        elif role == "depth" and self._depth_match is not None:
            i = int(self._depth_match[k])
        elif role == "calibration" and self._calib_match is not None:
            i = self._calib_chosen.get(k, int(self._calib_match[k]))
        else:  # pose: the transform message nearest the frame (the first one read)
            near = nearest_candidates(int(self._t[k]), refs.log_time, self._pose_tol)
            i = int(near[0]) if len(near) else 0
        c = int(refs.chunk[i]) if i < len(refs) else -1
        return self._mf.index.chunks[c].offset if c >= 0 else int(refs.offset[i])


def open(path: str | os.PathLike, **options: object) -> Stream:
    """Open an MCAP stream; see :class:`Stream` for ``options``."""
    return Stream(path, **options)  # type: ignore[arg-type]


__all__ = ["Frame", "Stream", "StreamTopics", "open"]
