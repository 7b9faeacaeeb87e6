"""Find the colour, depth, calibration and pose topics of an MCAP file (each overridable)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from memix_stream import profile
from memix_stream.codec import SUPPORTED_ENCODINGS, channel_kind, make_decoder, schema_name
from memix_stream.errors import (
    DecodeError,
    StreamCorruptError,
    TopicNotFoundError,
    UnsupportedEncodingError,
)
from memix_stream.imaging import COLOR_ENCODINGS, DEPTH_ENCODINGS
from memix_stream.mcap_io import Channel, McapFile
from memix_stream.messages import (
    CALIBRATION,
    COMPRESSED,
    IMAGE,
    TRANSFORM,
    CalibrationMsg,
    ImageMsg,
    TransformMsg,
)
from memix_stream.transform_tree import static_links


@dataclass(frozen=True)
class StreamTopics:
    """The topics a stream reads. ``None`` = not present (or disabled with ``""``).

    ``pose_frame`` is the camera's frame id: the pose is its transform composed with its
    parents' up to the root of the transform tree (``world ← … ← camera``).
    """

    image: str
    depth: str | None = None
    calibration: str | None = None
    pose: str | None = None
    pose_frame: str | None = None
    notes: tuple[str, ...] = field(default=())


def describe_topics(mf: McapFile) -> str:
    """One line per channel: topic, schema, message encoding, message count."""
    idx = mf.index
    lines = []
    for ch in sorted(idx.channels.values(), key=lambda c: c.topic):
        n = len(idx.messages.get(ch.id, ()))
        lines.append(f"  {ch.topic} [{schema_name(idx, ch)}, {ch.message_encoding}] {n} messages")
    return "\n".join(lines) if lines else "  (no channels)"


def _missing(mf: McapFile, what: str, extra: str = "") -> TopicNotFoundError:
    d = mf.index.damage
    damage = f"\nthe file is damaged at byte {d.position}: {d.reason}" if d is not None else ""
    return TopicNotFoundError(
        f"{mf.path}: {what}{extra}\ntopics present:\n{describe_topics(mf)}{damage}"
    )


def _first(mf: McapFile, ch: Channel) -> object:
    """The first message of ``ch``, decoded (damage → StreamCorruptError naming the file)."""
    try:
        return make_decoder(mf.index, ch)(mf.read_message(ch.id, 0).data)
    except DecodeError as exc:
        refs = mf.index.messages[ch.id]
        c = int(refs.chunk[0])
        pos = mf.index.chunks[c].offset if c >= 0 else int(refs.offset[0])
        raise StreamCorruptError(
            f"{mf.path}: the first {ch.topic} message (message 0, log time "
            f"{int(refs.log_time[0])} ns) cannot be decoded: {exc} (byte {pos})",
            path=mf.path,
            position=pos,
            frame=0,
        ) from None


def _common_prefix(a: str, b: str) -> int:
    n = 0
    for x, y in zip(a, b):
        if x != y:
            break
        n += 1
    return n


_TRANSPORTS = ("/compressed", "/compressedDepth", "/theora", "/zstd", "/ffmpeg")
"""image_transport sub-topics: ``/cam/image_raw/compressed`` is ``/cam/image_raw`` encoded."""


def _camera_info_of(image_topic: str) -> str:
    """The calibration topic image_transport pairs with ``image_topic``: ``camera_info`` in
    the image's namespace (``/cam/image_raw`` and ``/cam/image_raw/compressed`` →
    ``/cam/camera_info``)."""
    base = next((image_topic[: -len(t)] for t in _TRANSPORTS if image_topic.endswith(t)), None)
    head, sep, _ = (base or image_topic).rpartition("/")
    return head + sep + "camera_info"


def _by_topic(mf: McapFile, topic: str, what: str, kinds: tuple[str, ...]) -> Channel:
    """The channel of ``topic``; of several (one per publisher), the one with most messages."""
    count = {cid: len(refs) for cid, refs in mf.index.messages.items()}
    same = [ch for ch in mf.index.channels.values() if ch.topic == topic]
    if not same:
        raise _missing(mf, f"{what} topic {topic!r} not found")
    ch = max(same, key=lambda c: count.get(c.id, 0))  # first of equals: the lowest id
    if channel_kind(mf.index, ch) not in kinds:
        raise _missing(
            mf,
            f"topic {topic!r} has schema {schema_name(mf.index, ch)!r}, not "
            f"{'an' if what[0] in 'aeiou' else 'a'} {what} type",
        )
    if not count.get(ch.id, 0):
        raise _missing(mf, f"{what} topic {topic!r} has no messages")
    make_decoder(mf.index, ch)  # raises UnsupportedEncodingError early
    return ch


LATENCY_SKEW_NS = 2_000_000
"""Colour and depth whose log-time-minus-stamp latencies differ by more than this get a note."""


def _latency_skew(
    mf: McapFile, img: Channel, img_first: object, dep: Channel, first: Callable
) -> str | None:
    """A note when colour and depth were logged with different delays after capture.

    Frames are paired by log time. A recorder that logs on receipt (rosbag2) adds each
    topic's transport delay; if those delays differ, log-time pairing can match a colour
    frame with the depth of a neighbouring capture. Judged on the first message of each."""
    dep_first = first(dep)
    stamps = [getattr(m, "stamp_ns", 0) for m in (img_first, dep_first)]
    if not all(stamps):
        return None  # a writer that leaves header stamps empty: nothing to compare
    lags = [int(mf.index.messages[ch.id].log_time[0]) - st for ch, st in zip((img, dep), stamps)]
    if abs(lags[0] - lags[1]) <= LATENCY_SKEW_NS:
        return None
    return (
        f"{img.topic!r} is logged {lags[0] / 1e6:.1f} ms after its header stamp and "
        f"{dep.topic!r} {lags[1] / 1e6:.1f} ms after its own (first messages): frames are "
        "paired by log time, so colour and depth may come from different captures"
    )


def _size_mismatch(img: Channel, image: object, cal: Channel, calib: object) -> str | None:
    """A note when the first calibration was made for another image size than the first
    image has (its K would then be in the wrong pixels). Compressed images and calibrations
    that leave their size 0 are not judged."""
    if not isinstance(image, ImageMsg) or not isinstance(calib, CalibrationMsg):
        return None
    if (
        not calib.width
        or not calib.height
        or (calib.width, calib.height)
        == (
            image.width,
            image.height,
        )
    ):
        return None
    return (
        f"{cal.topic!r} calibrates {calib.width}x{calib.height} images, but {img.topic!r} "
        f"has {image.width}x{image.height} (first messages): its intrinsics are in the "
        "calibration's pixels, not the image's"
    )


def _same_frame(frame: str, children: list[str]) -> str | None:
    """The entry of ``children`` naming ``frame``, ignoring a leading ``/`` (ROS 1 frame ids
    have one, tf2's do not); None if none does or ``frame`` is empty."""
    want = frame.lstrip("/")
    return next((c for c in children if want and c.lstrip("/") == want), None)


def detect(
    mf: McapFile,
    *,
    image_topic: str | None = None,
    depth_topic: str | None = None,
    calibration_topic: str | None = None,
    pose_topic: str | None = None,
    pose_frame: str | None = None,
) -> tuple[StreamTopics, dict[str, Channel]]:
    """Pick the topics; returns them and the chosen channels keyed by role."""
    idx = mf.index
    usable: dict[str, list[Channel]] = {IMAGE: [], COMPRESSED: [], CALIBRATION: [], TRANSFORM: []}
    bad: list[str] = []
    for ch in idx.channels.values():
        if not len(idx.messages.get(ch.id, ())):
            continue
        kind = channel_kind(idx, ch)
        if ch.message_encoding not in SUPPORTED_ENCODINGS:
            bad.append(f"{ch.topic!r} uses {ch.message_encoding!r}")
            continue
        if kind is not None:
            try:
                make_decoder(idx, ch)
            except UnsupportedEncodingError as exc:
                bad.append(str(exc).split(": ", 1)[-1])
                continue
            usable[kind].append(ch)
    count = {cid: len(r) for cid, r in idx.messages.items()}
    notes: list[str] = []
    chosen: dict[str, Channel] = {}
    broken: list[StreamCorruptError] = []
    first_cache: dict[int, object] = {}

    def first(ch: Channel) -> object:
        """A candidate's first message; None (and a note) if it cannot be decoded, so that one
        damaged side channel does not make the whole file unreadable."""
        if ch.id not in first_cache:
            try:
                first_cache[ch.id] = _first(mf, ch)
            except StreamCorruptError as exc:
                broken.append(exc)
                notes.append(f"skipped topic {ch.topic!r}: {str(exc).split(': ', 1)[-1]}")
                first_cache[ch.id] = None
        return first_cache[ch.id]

    # colour images
    if image_topic:
        chosen["image"] = _by_topic(mf, image_topic, "image", (IMAGE, COMPRESSED))
    else:
        cands = []
        odd: list[str] = []  # raw image topics whose encoding is neither colour nor depth
        for ch in usable[IMAGE]:
            enc = getattr(first(ch), "encoding", "")
            if enc in COLOR_ENCODINGS and "depth" not in ch.topic.lower():
                cands.append((ch, 1))
            elif enc not in COLOR_ENCODINGS and enc not in DEPTH_ENCODINGS:
                odd.append(f"{ch.topic!r} has encoding {enc!r}")
        for ch in usable[COMPRESSED]:
            fmt = str(getattr(first(ch), "format", ""))
            if "depth" not in ch.topic.lower() and "compresseddepth" not in fmt.lower():
                cands.append((ch, 0))
        if not cands:
            if broken:
                raise broken[0]
            if bad:
                raise UnsupportedEncodingError(
                    f"{mf.path}: no readable image topic; unsupported message encoding: "
                    + "; ".join(bad)
                    + f" (supported: {', '.join(SUPPORTED_ENCODINGS)})\ntopics present:\n"
                    + describe_topics(mf)
                )
            if odd:
                raise UnsupportedEncodingError(
                    f"{mf.path}: no readable image topic; unsupported image encoding: "
                    + "; ".join(odd)
                    + f" (colour: {', '.join(sorted(COLOR_ENCODINGS))}; depth: "
                    + f"{', '.join(sorted(DEPTH_ENCODINGS))})\ntopics present:\n"
                    + describe_topics(mf)
                )
            raise _missing(
                mf,
                "no image topic (sensor_msgs/Image rgb8/bgr8/mono8, sensor_msgs/CompressedImage, "
                "foxglove.RawImage or foxglove.CompressedImage)",
            )
        lowered = [(ch, raw, ch.topic.lower()) for ch, raw in cands]
        chosen["image"] = max(
            lowered,
            key=lambda c: (
                c[0].topic in (profile.RGB_TOPIC, profile.RGB_COMPRESSED_TOPIC),
                "color" in c[2] or "colour" in c[2] or "rgb" in c[2],
                count[c[0].id],
                c[1],
            ),
        )[0]
    img = chosen["image"]
    img_first = first_cache[img.id] if img.id in first_cache else _first(mf, img)
    img_frame = str(getattr(img_first, "frame_id", "") or "")

    # depth
    if depth_topic:
        chosen["depth"] = _by_topic(mf, depth_topic, "depth", (IMAGE,))
    elif depth_topic is None:
        cands = [
            ch
            for ch in usable[IMAGE]
            if ch.id != img.id and getattr(first(ch), "encoding", "") in DEPTH_ENCODINGS
        ]
        if cands:
            chosen["depth"] = max(
                cands,
                key=lambda c: (
                    c.topic == profile.DEPTH_TOPIC,
                    "depth" in c.topic.lower(),
                    count[c.id],
                ),
            )

    if "depth" in chosen:
        skew = _latency_skew(mf, img, img_first, chosen["depth"], first)
        if skew is not None:
            notes.append(skew)

    # calibration
    if calibration_topic:
        chosen["calibration"] = _by_topic(mf, calibration_topic, "calibration", (CALIBRATION,))
    elif calibration_topic is None and usable[CALIBRATION]:
        sibling = _camera_info_of(img.topic)
        depth_img = "depth" in img.topic.lower()
        chosen["calibration"] = max(
            usable[CALIBRATION],
            key=lambda c: (
                c.topic == sibling,
                depth_img or "depth" not in c.topic.lower(),
                _common_prefix(c.topic, img.topic),
                count[c.id],
            ),
        )
    if "calibration" in chosen:
        size = _size_mismatch(img, img_first, chosen["calibration"], first(chosen["calibration"]))
        if size is not None:
            notes.append(size)

    # poses
    frame = pose_frame
    if pose_topic:
        chosen["pose"] = _by_topic(mf, pose_topic, "pose", (TRANSFORM,))
    elif pose_topic is None and usable[TRANSFORM]:
        chosen["pose"] = max(
            usable[TRANSFORM],
            key=lambda c: (c.topic == profile.TF_TOPIC, "static" not in c.topic, count[c.id]),
        )
    if "pose" in chosen and frame is None:
        ch = chosen["pose"]
        dec = make_decoder(idx, ch)
        children: list[str] = []
        for i in range(min(5, count[ch.id])):
            try:
                tfs = dec(mf.read_message(ch.id, i).data)
            except (DecodeError, StreamCorruptError):
                continue  # damage is reported when (if) the frame that needs it is read
            children += [t.child for t in tfs if isinstance(t, TransformMsg)]
            if _same_frame(img_frame, children):
                break  # found the camera's transform: no need to read further chunks
        if not _same_frame(img_frame, children) and img_frame:
            # a camera mounted on a moving base: its own link is static (/tf_static), the
            # base's pose is on the pose topic; the chain joins them (transform_tree)
            static = [tf.child for tf in static_links(mf).values()]
            if match := _same_frame(img_frame, static):
                children.append(match)
        if match := _same_frame(img_frame, children):
            frame = match  # spelled as the transforms spell it ('/camera' for 'camera')
        elif len(set(children)) == 1 and not img_frame:  # the image names no frame
            frame = children[0]
        else:
            notes.append(
                f"pose topic {ch.topic!r} has transforms for {sorted(set(children))}, none named "
                f"like the image frame {img_frame!r}; pass pose_frame= to pick one"
            )
            del chosen["pose"]
    for ch in chosen.values():  # e.g. merged recordings: one channel per publisher
        twins = [c for c in idx.channels.values() if c.topic == ch.topic and count.get(c.id)]
        if len(twins) > 1:
            total = sum(count[c.id] for c in twins)
            notes.append(
                f"topic {ch.topic!r} is recorded on {len(twins)} channels "
                f"(ids {sorted(c.id for c in twins)}); only channel {ch.id} is read "
                f"({count[ch.id]} of {total} messages)"
            )
    topics = StreamTopics(
        image=img.topic,
        depth=chosen["depth"].topic if "depth" in chosen else None,
        calibration=chosen["calibration"].topic if "calibration" in chosen else None,
        pose=chosen["pose"].topic if "pose" in chosen else None,
        pose_frame=frame if "pose" in chosen else None,
        notes=tuple(notes),
    )
    return topics, chosen
