"""Camera poses from a tf2-style transform tree (``world ← odom ← base_link ← camera``).

Robots publish one link per message field: the moving base on ``/tf``, fixed mounts on
``/tf_static`` (latched, time-independent). The camera-to-world pose is the camera frame's
link composed with its parents' up to the root, a frame that is no link's child.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from memix_stream.codec import channel_kind, make_decoder
from memix_stream.errors import DecodeError, StreamCorruptError
from memix_stream.mcap_io import McapFile
from memix_stream.messages import TRANSFORM, TransformMsg, pose_matrix

MAX_STATIC_MESSAGES = 1000
"""Messages read from each static transform topic (they are latched: a handful per file)."""


def frame_key(frame: str) -> str:
    """A frame id as compared along the tree (ROS 1 ids carry a leading ``/``, tf2's not)."""
    return frame.lstrip("/")


def links_of(messages: Iterable[object]) -> dict[str, TransformMsg]:
    """Child frame → link, from decoded transform messages; the first message naming a
    child wins (pass them nearest in time first)."""
    links: dict[str, TransformMsg] = {}
    for tfs in messages:
        for tf in tfs:  # type: ignore[attr-defined]
            if isinstance(tf, TransformMsg):
                links.setdefault(frame_key(tf.child), tf)
    return links


def static_links(mf: McapFile) -> dict[str, TransformMsg]:
    """Every link on the file's ``*static*`` transform topics, child frame → link (the last
    one published for a child wins). An undecodable message is skipped: a link it held is
    then missing, and the frames that need it get no pose."""
    idx = mf.index
    out: dict[str, TransformMsg] = {}
    for ch in idx.channels.values():
        n = len(idx.messages.get(ch.id, ()))
        if "static" not in ch.topic or not n or channel_kind(idx, ch) != TRANSFORM:
            continue
        dec = make_decoder(idx, ch)
        for i in range(min(n, MAX_STATIC_MESSAGES)):
            try:
                tfs = dec(mf.read_message(ch.id, i).data)
            except (DecodeError, StreamCorruptError):
                continue
            for tf in tfs:  # type: ignore[attr-defined]
                if isinstance(tf, TransformMsg):
                    out[frame_key(tf.child)] = tf
    return out


def chain_pose(
    camera: str,
    links: dict[str, TransformMsg],
    static: dict[str, TransformMsg],
    has_parent: Callable[[str], bool],
) -> np.ndarray | None:
    """[4, 4] float64 root ← camera, composing ``links`` (those near the frame's time; they
    come first) and ``static`` ones from the camera up.

    None if the camera has neither a link near the frame nor a static one, or if the chain
    stops at a frame that ``has_parent`` says is some link's child elsewhere in the file
    (the chain is broken there, and a partial chain would be a wrong pose). A loop is a
    ``ValueError``.
    """
    frame = frame_key(camera)
    if frame not in links and frame not in static:
        return None
    pose = np.eye(4)
    path = [frame]
    while (tf := links.get(frame) or static.get(frame)) is not None:
        pose = pose_matrix(tf.translation, tf.rotation) @ pose
        frame = frame_key(tf.parent)
        if frame in path:
            raise ValueError(f"the transforms form a loop: {' -> '.join([*path, frame])}")
        path.append(frame)
    return None if has_parent(frame) else pose
