"""``memix stream info FILE``: topics, counts, duration, resolution and ground truth of a file."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from memix_stream.codec import schema_name
from memix_stream.errors import StreamError
from memix_stream.mcap_io import McapFile


def describe(
    path: str | os.PathLike, *, check: bool = True, **topics: str | None
) -> dict[str, Any]:
    """A JSON-ready summary of ``path``; frame fields are None when no image topic is usable.

    ``check``: decompress every chunk and verify its CRC (``"check"`` in the result: chunks
    checked, damaged chunks with byte and reason, and the image messages inside them); False
    reads only the index (``"check": None``), fast on large files but blind to flipped bytes.
    ``topics``: ``image_topic``, ``depth_topic``, ``calibration_topic``, ``pose_topic``
    overrides for :class:`memix_stream.Stream` (None = auto-detect).
    """
    from memix_stream.reader import Stream

    with McapFile(path) as mf:
        idx = mf.index
        damaged = mf.check_chunks() if check else None
        channels = []
        for ch in sorted(idx.channels.values(), key=lambda c: c.topic):
            refs = idx.messages.get(ch.id)
            n = len(refs) if refs is not None else 0
            channels.append(
                {
                    "topic": ch.topic,
                    "schema": schema_name(idx, ch),
                    "encoding": ch.message_encoding,
                    "messages": n,
                    "first_ns": int(refs.log_time[0]) if n else None,
                    "last_ns": int(refs.log_time[-1]) if n else None,
                }
            )
        out: dict[str, Any] = {
            "path": mf.path,
            "bytes": idx.size,
            "profile": idx.profile,
            "library": idx.library,
            "indexed_from": "summary" if idx.used_summary else "scan",
            "chunks": len(idx.chunks),
            "damage": None
            if idx.damage is None
            else {"byte": idx.damage.position, "reason": idx.damage.reason},
            "channels": channels,
            "metadata": {name: data for name, data in idx.metadata},
            "check": None if damaged is None else _check_report(idx, damaged),
        }
    try:
        with Stream(path, on_damage="stop", **topics) as s:  # type: ignore[arg-type]
            t = s.timestamps
            first = s[0] if len(s) else None
            out["stream"] = {
                "topics": {
                    "image": s.topics.image,
                    "depth": s.topics.depth,
                    "calibration": s.topics.calibration,
                    "pose": s.topics.pose,
                    "pose_frame": s.topics.pose_frame,
                },
                "notes": list(s.topics.notes),
                "frames": len(s),
                "duplicate_timestamps_dropped": s.duplicates_dropped,
                "duration_s": float((t[-1] - t[0]) / 1e9) if len(t) > 1 else 0.0,
                "fps": float((len(t) - 1) / ((t[-1] - t[0]) / 1e9))
                if len(t) > 1 and t[-1] > t[0]
                else None,
                "resolution": None
                if first is None
                else [int(first.image.shape[1]), int(first.image.shape[0])],
                "ground_truth": {
                    "depth_frames": s.depth_frame_count,
                    "intrinsics": s.has_intrinsics,
                    "pose": s.has_pose,
                    "depth": s.has_depth,
                },
            }
    except StreamError as exc:
        out["stream"] = None
        out["stream_error"] = str(exc)
    return out


def _check_report(idx: Any, damaged: list[tuple[int, StreamError]]) -> dict[str, Any]:
    bad_chunks = [i for i, _ in damaged]
    per_topic = {}
    for ch in idx.channels.values():
        refs = idx.messages.get(ch.id)
        if refs is not None and bad_chunks:
            n = int(np.isin(refs.chunk, bad_chunks).sum())
            if n:
                per_topic[ch.topic] = n
    return {
        "chunks_checked": len(idx.chunks),
        "ok": not damaged,
        "damaged_chunks": [
            {"chunk": i, "byte": exc.position, "reason": str(exc)} for i, exc in damaged
        ],
        "messages_in_damaged_chunks": per_topic,
    }


def format_text(d: dict[str, Any]) -> str:
    """Human-readable form of :func:`describe`'s result."""
    lines = [
        f"{d['path']}  ({d['bytes']:,} bytes, profile {d['profile'] or '-'}, "
        f"{d['library'] or '-'})",
        f"index: {d['indexed_from']}, {d['chunks']} chunks",
    ]
    if d["damage"]:
        lines.append(f"DAMAGED at byte {d['damage']['byte']}: {d['damage']['reason']}")
    check = d.get("check")
    if check is None:
        lines.append("chunks: not checked (--no-check)")
    elif check["ok"]:
        lines.append(f"chunks: {check['chunks_checked']} checked, all CRCs ok")
    else:
        lines.append(
            f"DAMAGED CHUNKS: {len(check['damaged_chunks'])} of {check['chunks_checked']} fail "
            "their check; their messages cannot be read:"
        )
        lines += [f"  {c['reason']}" for c in check["damaged_chunks"]]
        lines += [
            f"  {topic}: {n} messages in damaged chunks"
            for topic, n in check["messages_in_damaged_chunks"].items()
        ]
    lines.append("topics:")
    for c in d["channels"]:
        lines.append(f"  {c['topic']}  [{c['schema']}, {c['encoding']}]  {c['messages']} messages")
    s = d.get("stream")
    if s is None:
        lines.append(f"stream: not readable: {d.get('stream_error', '')}")
    else:
        tp = s["topics"]
        res = "x".join(map(str, s["resolution"])) if s["resolution"] else "-"
        fps = f"{s['fps']:.3f}" if s["fps"] else "-"
        dups = s.get("duplicate_timestamps_dropped") or 0
        lines += [
            f"frames: {s['frames']} ({s['duration_s']:.3f} s, {fps} fps), resolution {res}"
            + (f"; {dups} image messages with a repeated timestamp dropped" if dups else ""),
            f"image: {tp['image']}",
            f"depth: {tp['depth'] or '-'}  ({s['ground_truth']['depth_frames']} frames with depth)",
            f"intrinsics: {tp['calibration'] or '-'}",
            f"pose (camera-to-world): {tp['pose'] or '-'}"
            + (f" (child frame {tp['pose_frame']})" if tp["pose"] else ""),
        ]
        lines += [f"note: {n}" for n in s["notes"]]
    for name, data in d["metadata"].items():
        lines.append(f"metadata {name}:")
        lines += [f"  {k}: {v}" for k, v in data.items()]
    return "\n".join(lines)
