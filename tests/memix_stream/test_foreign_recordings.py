"""Recordings shaped the way robots and other writers make them: transform trees, receive-time
log times, redefined or repeated channels, side channels that are damaged, payloads that do
not match their headers. Each is read exactly or refused with an error naming the problem."""

from __future__ import annotations

import io
import json
import struct

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer
from PIL import Image

import memix_stream as ms
from memix_stream import ros2
from memix_stream.messages import CompressedMsg, ImageMsg, TransformMsg

IMG = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)
QZ90 = (0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5))  # +90° about z: x → y, y → −x


def _image(t: int, frame: str = "cam", data: bytes | None = None) -> bytes:
    raw = IMG.tobytes() if data is None else data
    return ros2.encode_image(ImageMsg(t, frame, 4, 6, "rgb8", False, 18, raw))


class _Bag:
    """A ROS 2 style MCAP writer with one registered schema per message type."""

    def __init__(self, f, **kw) -> None:
        self.w = Writer(f, **kw)
        self.w.start("ros2", "test")
        self._schemas: dict[str, int] = {}

    def channel(self, topic: str, schema: str) -> int:
        if schema not in self._schemas:
            text = ros2.SCHEMAS[schema].encode()
            self._schemas[schema] = self.w.register_schema(schema, "ros2msg", text)
        return self.w.register_channel(topic, "cdr", self._schemas[schema])

    def add(self, cid: int, t: int, data: bytes) -> None:
        self.w.add_message(cid, t, data, t)

    def finish(self) -> None:
        self.w.finish()


def _transform_tree_file(
    path, static: bool = True, gap_at: int | None = None, separate: bool = False
) -> None:
    """Images in frame ``cam``; /tf holds odom → base_link (x = 10·t m, moving) and
    base_link → cam (fixed: 0.5 m up, turned 90° about z); /tf_static holds world → odom
    (2 m along y). ``gap_at``: the odom → base_link link is missing at that time.
    ``separate``: each link in a message of its own (one publisher per link)."""
    with open(path, "wb") as f:
        bag = _Bag(f)
        img = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        tf = bag.channel("/tf", "tf2_msgs/msg/TFMessage")
        if static:
            tf_static = bag.channel("/tf_static", "tf2_msgs/msg/TFMessage")
            link = TransformMsg(0, "world", "odom", (0.0, 2.0, 0.0), IDENTITY_Q)
            bag.add(tf_static, 0, ros2.encode_transforms([link]))
        for t in range(3):
            bag.add(img, t, _image(t))
            links = [TransformMsg(t, "base_link", "cam", (0.0, 0.0, 0.5), QZ90)]
            if t != gap_at:
                links.insert(0, TransformMsg(t, "odom", "base_link", (10.0 * t, 0, 0), IDENTITY_Q))
            for group in [[link] for link in links] if separate else [links]:
                bag.add(tf, t, ros2.encode_transforms(group))
        bag.finish()


def test_camera_pose_chains_up_the_transform_tree_to_its_root(tmp_path):
    """The camera's own link is a fixed mount offset; the pose is the whole chain
    world ← odom ← base_link ← cam (it used to be the mount offset alone)."""
    path = tmp_path / "tree.mcap"
    _transform_tree_file(path)
    mount = np.array([[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]], float)
    with ms.open(path) as s:
        assert s.topics.pose == "/tf" and s.topics.pose_frame == "cam"
        for fr in s:
            odom = np.eye(4)
            odom[:3, 3] = (10.0 * fr.index, 2.0, 0.0)  # world ← odom ← base_link: translations
            np.testing.assert_allclose(fr.pose, odom @ mount, atol=1e-12)
    _transform_tree_file(path, static=False)  # no static link: odom is the root
    with ms.open(path) as s:
        np.testing.assert_allclose(s[2].pose[:3, 3], (20.0, 0.0, 0.5), atol=1e-12)
    _transform_tree_file(path, separate=True)  # one message per link, as tf publishers do
    with ms.open(path) as s:
        np.testing.assert_allclose(s[2].pose[:3, 3], (20.0, 2.0, 0.5), atol=1e-12)


@pytest.mark.parametrize("separate", [False, True])
def test_a_chain_broken_near_a_frame_gives_that_frame_no_pose(tmp_path, separate):
    """base_link has a parent elsewhere in the file; at t = 1 its link is missing, so the
    chain cannot be completed there, and a partial chain would be a wrong pose."""
    path = tmp_path / "gap.mcap"
    _transform_tree_file(path, gap_at=1, separate=separate)
    with ms.open(path, pose_tolerance_ns=0) as s:
        poses = [fr.pose for fr in s]
        assert poses[0] is not None and poses[2] is not None and poses[1] is None


def _one_frame_with_links(path, links: list[TransformMsg]) -> None:
    """One image in frame ``cam`` at t = 0 and one /tf message holding ``links``."""
    with open(path, "wb") as f:
        bag = _Bag(f)
        img = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        tf = bag.channel("/tf", "tf2_msgs/msg/TFMessage")
        bag.add(img, 0, _image(0))
        bag.add(tf, 0, ros2.encode_transforms(links))
        bag.finish()


def test_a_loop_in_the_transform_tree_is_a_frame_error(tmp_path):
    path = tmp_path / "loop.mcap"
    loop = [
        TransformMsg(0, "a", "cam", (0.0, 0, 0), IDENTITY_Q),
        TransformMsg(0, "cam", "a", (1.0, 0, 0), IDENTITY_Q),
    ]
    _one_frame_with_links(path, loop)
    with ms.open(path) as s, pytest.raises(ms.StreamCorruptError) as ei:
        s[0]
    assert "frame 0" in str(ei.value) and "loop: cam -> a -> cam" in str(ei.value)


def test_a_non_finite_translation_is_refused_not_returned(tmp_path):
    path = tmp_path / "nan.mcap"
    link = TransformMsg(0, "world", "cam", (float("nan"), 0.0, 0.0), IDENTITY_Q)
    _one_frame_with_links(path, [link])
    with ms.open(path) as s, pytest.raises(ms.StreamCorruptError) as ei:
        s[0]
    assert "/tf" in str(ei.value) and "(nan, 0.0, 0.0) is not three finite numbers" in str(ei.value)


def test_a_pose_error_points_at_the_transform_message_of_that_frame(tmp_path):
    """One message per chunk: the reported byte is the chunk of frame 3's transform."""
    path = tmp_path / "pos.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f, chunk_size=1)
        img = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        tf = bag.channel("/tf", "tf2_msgs/msg/TFMessage")
        for t in range(4):
            bag.add(img, t, _image(t))
            q = (0.0, 0.0, 0.0, 0.0) if t == 3 else IDENTITY_Q
            bag.add(tf, t, ros2.encode_transforms([TransformMsg(t, "world", "cam", (0, 0, 0), q)]))
        bag.finish()
    with ms.open(path) as s:
        refs = s._mf.index.messages[s._ch["pose"].id]
        expected = s._mf.index.chunks[int(refs.chunk[3])].offset
        with pytest.raises(ms.StreamCorruptError) as ei:
            s[3]
    assert ei.value.frame == 3 and ei.value.position == expected
    assert "has no orientation" in str(ei.value)


def test_colour_and_depth_logged_with_different_delays_get_a_note(tmp_path):
    """rosbag2 logs on receipt: colour 5 ms after capture, depth 25 ms. Pairing by log time
    then matches frame k's colour with capture k−1's depth; the reader says so."""
    path = tmp_path / "lag.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f)
        img = bag.channel("/cam/color/image_raw", "sensor_msgs/msg/Image")
        dep = bag.channel("/cam/depth/image_raw", "sensor_msgs/msg/Image")
        for k in range(3):
            stamp = 10**9 + k * 33_333_333
            bag.w.add_message(img, stamp + 5_000_000, _image(stamp), stamp)
            depth = np.full((4, 6), k + 1, np.float32).tobytes()
            msg = ros2.encode_image(ImageMsg(stamp, "cam", 4, 6, "32FC1", False, 24, depth))
            bag.w.add_message(dep, stamp + 25_000_000, msg, stamp)
        bag.finish()
    with ms.open(path) as s:
        (note,) = s.topics.notes
        assert "5.0 ms after its header stamp" in note and "25.0 ms" in note
        assert "/cam/depth/image_raw" in note


def test_one_damaged_side_channel_does_not_block_the_file(tmp_path):
    """Depth detection reads the first message of every raw image topic; a broken debug
    topic is skipped with a note instead of refusing the whole file."""
    path = tmp_path / "side.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f)
        img = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        dbg = bag.channel("/debug/overlay", "sensor_msgs/msg/Image")
        bag.add(img, 0, _image(0))
        bag.add(dbg, 0, b"\x00\x01\x00\x00\x05")  # CDR cut after 5 bytes
        bag.finish()
    for kw in ({}, {"image_topic": "/cam/image"}):
        with ms.open(path, **kw) as s:
            assert s.topics.image == "/cam/image" and s.topics.depth is None
            np.testing.assert_array_equal(s[0].image, IMG)
            assert any("skipped topic '/debug/overlay'" in n for n in s.topics.notes)
    with pytest.raises(ms.StreamCorruptError, match="/debug/overlay"):
        ms.open(path, image_topic="/debug/overlay")  # asked for it: its damage is the error


def test_a_named_topic_on_two_channels_reads_the_one_with_messages(tmp_path):
    path = tmp_path / "twins.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f)
        bag.channel("/cam/image", "sensor_msgs/msg/Image")  # registered, never published
        live = bag.w.register_channel("/cam/image", "cdr", bag._schemas["sensor_msgs/msg/Image"])
        for t in range(3):
            bag.add(live, t, _image(t))
        bag.finish()
    for kw in ({}, {"image_topic": "/cam/image"}):
        with ms.open(path, **kw) as s:
            assert len(s) == 3


@pytest.mark.parametrize(
    "step,data,error",
    [
        (18, np.arange(96, dtype=np.uint8).tobytes(), "has 96 bytes, more than step·height = 72"),
        (0, IMG.tobytes() * 2, "has 144 bytes, more than step·height = 72"),
    ],
)
def test_image_data_longer_than_its_header_says_is_refused(tmp_path, step, data, error):
    """RGBA bytes labelled rgb8 (or a doubled buffer) used to be read as a wrong image."""
    path = tmp_path / "long.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f)
        cid = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        bag.add(cid, 0, ros2.encode_image(ImageMsg(0, "c", 4, 6, "rgb8", False, step, data)))
        bag.finish()
    with ms.open(path) as s, pytest.raises(ms.StreamCorruptError) as ei:
        s[0]
    assert "frame 0" in str(ei.value) and error in str(ei.value)


def test_a_tiff_on_a_compressed_image_topic_is_refused_by_format(tmp_path):
    """Only PNG, JPEG and WebP are decoded; Pillow's other formats raised their own errors
    from inside (a corrupt TIFF gave a TypeError)."""
    buf = io.BytesIO()
    Image.fromarray(IMG).save(buf, format="TIFF")
    path = tmp_path / "tiff.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f)
        cid = bag.channel("/cam/image/compressed", "sensor_msgs/msg/CompressedImage")
        bag.add(cid, 0, ros2.encode_compressed(CompressedMsg(0, "c", "tiff", buf.getvalue())))
        bag.finish()
    with ms.open(path) as s, pytest.raises(ms.StreamCorruptError) as ei:
        s[0]
    assert "not a PNG, JPEG or WebP image" in str(ei.value)


def test_json_nested_deeper_than_the_stack_is_a_clear_error(tmp_path):
    path = tmp_path / "deep.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("", "test")
        sid = w.register_schema("foxglove.RawImage", "jsonschema", b"{}")
        cid = w.register_channel("/cam", "json", sid)
        good = {"width": 6, "height": 4, "encoding": "rgb8", "step": 18}
        good["data"] = IMG.ravel().tolist()
        w.add_message(cid, 0, json.dumps(good).encode(), 0)
        w.add_message(cid, 1, b'{"data":' + b"[" * 100_000, 1)
        w.finish()
    with ms.open(path) as s:
        s[0]
        with pytest.raises(ms.StreamCorruptError) as ei:
            s[1]
    assert "frame 1" in str(ei.value) and "malformed JSON foxglove.RawImage" in str(ei.value)


# ---------------------------------------------------------------- hand-written records

MAGIC = b"\x89MCAP0\r\n"


def _text(x: str | bytes) -> bytes:
    x = x.encode() if isinstance(x, str) else x
    return struct.pack("<I", len(x)) + x


def _record(op: int, body: bytes) -> bytes:
    return bytes([op]) + struct.pack("<Q", len(body)) + body


def _raw_file(path, records: list[bytes]) -> None:
    """An unchunked MCAP file without summary: header, ``records``, data end, footer."""
    head = _record(0x01, _text("ros2") + _text("hand"))
    end = _record(0x0F, struct.pack("<I", 0)) + _record(0x02, struct.pack("<QQI", 0, 0, 0))
    path.write_bytes(MAGIC + head + b"".join(records) + end + MAGIC)


def _schema(sid: int, name: str) -> bytes:
    return _record(0x03, struct.pack("<H", sid) + _text(name) + _text("ros2msg") + _text(""))


def _channel(cid: int, sid: int, topic: str) -> bytes:
    return _record(0x04, struct.pack("<HH", cid, sid) + _text(topic) + _text("cdr") + _text(""))


def _message(cid: int, t: int, data: bytes) -> bytes:
    return _record(0x05, struct.pack("<HIQQ", cid, 0, t, t) + data)


def test_a_channel_redefined_with_another_topic_is_damage_not_a_merge(tmp_path):
    """Channel 1 is /left, then /right: the two cameras' frames used to be read as one
    stream. The frames before the conflicting record stay readable."""
    path = tmp_path / "redef.mcap"
    img = "sensor_msgs/msg/Image"
    records = [_schema(1, img), _channel(1, 1, "/left"), _message(1, 1, _image(1))]
    records += [_channel(1, 1, "/left"), _message(1, 2, _image(2))]  # repeated as is: allowed
    records += [_channel(1, 1, "/right"), _message(1, 3, _image(3))]
    _raw_file(path, records)
    with ms.open(path) as s:
        assert s.topics.image == "/left" and len(s) == 2
        with pytest.raises(ms.StreamCorruptError) as ei:
            list(s)
    msg = str(ei.value)
    assert "channel id 1 is redefined with different content ('/left', then '/right')" in msg
    assert "frames 0..1 are readable" in msg


def test_a_header_longer_than_the_file_is_named(tmp_path):
    path = tmp_path / "head.mcap"
    _raw_file(path, [])
    data = bytearray(path.read_bytes())
    data[9:17] = struct.pack("<Q", 1 << 40)
    path.write_bytes(bytes(data))
    with pytest.raises(ms.StreamFormatError) as ei:
        ms.open(path)
    assert "header record at byte 8 claims 1099511627776 bytes" in str(ei.value)


@pytest.mark.parametrize("with_summary", [True, False])
def test_chunks_in_an_unsupported_compression_are_refused_as_such(tmp_path, with_summary):
    """A file whose chunks all use a compressor the reader lacks is an unsupported file,
    not a damaged one (it used to be reported as damage, or as a file without images)."""
    path = tmp_path / "brot.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f, compression=CompressionType.ZSTD, chunk_size=1)
        cid = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        for t in range(3):
            bag.add(cid, t, _image(t))
        bag.finish()
    data = path.read_bytes().replace(_text("zstd"), _text("brot"))
    if not with_summary:  # a footer pointing at no summary: the reader scans the records
        data = data[: -8 - 29] + _record(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC
    path.write_bytes(data)
    with pytest.raises(ms.UnsupportedEncodingError) as ei:
        ms.open(path)
    assert "compression 'brot' (supported: none, zstd, lz4)" in str(ei.value)


def test_one_chunk_with_an_odd_compression_among_good_ones_is_damage(tmp_path):
    """A flipped byte in one chunk's compression name: the chunks before it stay readable."""
    path = tmp_path / "flip.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f, compression=CompressionType.ZSTD, chunk_size=1)
        cid = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        for t in range(3):
            bag.add(cid, t, _image(t))
        bag.finish()
    data = path.read_bytes()
    first = data.index(_text("zstd"))
    second = data.index(_text("zstd"), first + 1)
    path.write_bytes(data[:second] + _text("zsud") + data[second + 8 :])
    with ms.open(path) as s:
        np.testing.assert_array_equal(s[0].image, IMG)
        with pytest.raises(ms.StreamCorruptError):
            list(s)


@pytest.mark.parametrize("size,noted", [((640, 480), True), ((6, 4), False), ((0, 0), False)])
def test_a_calibration_for_another_image_size_is_noted(tmp_path, size, noted):
    """A 640×480 CameraInfo beside 6×4 images: its K is in other pixels than the frames'."""
    from memix_stream.messages import CalibrationMsg

    path = tmp_path / "cal.mcap"
    k = np.array([525.0, 0, 319.5, 0, 525.0, 239.5, 0, 0, 1])
    cal = CalibrationMsg(0, "cam", size[1], size[0], "plumb_bob", np.zeros(5), k, np.eye(3).ravel(),
                         np.zeros(12))  # fmt: skip
    with open(path, "wb") as f:
        bag = _Bag(f)
        img = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        info = bag.channel("/cam/camera_info", "sensor_msgs/msg/CameraInfo")
        bag.add(img, 0, _image(0))
        bag.add(info, 0, ros2.encode_calibration(cal))
        bag.finish()
    with ms.open(path) as s:
        np.testing.assert_array_equal(s[0].intrinsics, k.reshape(3, 3))  # still returned
        notes = [n for n in s.topics.notes if "calibrates" in n]
        assert bool(notes) == noted
        if noted:
            assert "'/cam/camera_info' calibrates 640x480 images" in notes[0]
            assert "'/cam/image' has 6x4" in notes[0]


def test_a_camera_mounted_statically_on_a_moving_base(tmp_path):
    """TUM/robot layout: /tf holds only world → base (motion capture); the camera's mount
    base → cam is on /tf_static. The pose is their composition at every frame."""
    path = tmp_path / "mount.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f)
        img = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        tf = bag.channel("/tf", "tf2_msgs/msg/TFMessage")
        tf_static = bag.channel("/tf_static", "tf2_msgs/msg/TFMessage")
        mount = TransformMsg(0, "/base", "/cam", (0.0, 0.0, 0.5), QZ90)  # ROS 1 style ids
        bag.add(tf_static, 0, ros2.encode_transforms([mount]))
        for t in range(3):
            bag.add(img, t, _image(t))
            base = TransformMsg(t, "world", "base", (10.0 * t, 0.0, 0.0), IDENTITY_Q)
            bag.add(tf, t, ros2.encode_transforms([base]))
        bag.finish()
    with ms.open(path) as s:
        assert s.topics.pose == "/tf" and s.topics.pose_frame == "/cam" and not s.topics.notes
        for fr in s:
            expected = np.array([[0, -1, 0, 10.0 * fr.index], [1, 0, 0, 0], [0, 0, 1, 0.5],
                                 [0, 0, 0, 1]])  # fmt: skip
            np.testing.assert_allclose(fr.pose, expected, atol=1e-12)


def _late_calibration_file(path, delay_ns: int, stamped: bool = True) -> list[float]:
    """Three images at t = 0, 10, 20 ms, each followed ``delay_ns`` later by a CameraInfo with
    the image's header stamp (0 if not ``stamped``) and its own fx; returns the fx values."""
    from memix_stream.messages import CalibrationMsg

    fxs = [100.0, 200.0, 300.0]
    with open(path, "wb") as f:
        bag = _Bag(f)
        img = bag.channel("/cam/image", "sensor_msgs/msg/Image")
        info = bag.channel("/cam/camera_info", "sensor_msgs/msg/CameraInfo")
        for i, fx in enumerate(fxs):
            t = 1_000_000_000 + i * 10_000_000
            k = np.array([fx, 0, 3.0, 0, fx, 2.0, 0, 0, 1])
            cal = CalibrationMsg(t if stamped else 0, "cam", 4, 6, "plumb_bob", np.zeros(5), k,
                                 np.eye(3).ravel(), np.zeros(12))  # fmt: skip
            bag.add(img, t, _image(t))
            bag.w.add_message(info, t + delay_ns, ros2.encode_calibration(cal), t + delay_ns)
        bag.finish()
    return fxs


@pytest.mark.parametrize("delay_ns", [0, 1_000_000, 9_000_000])
def test_a_calibration_logged_after_its_image_applies_to_that_image(tmp_path, delay_ns):
    """Matched by header stamp: the CameraInfo stamped like the image is its calibration even
    when it arrives (is logged) after the image; by log time it was applied a frame late."""
    path = tmp_path / "late.mcap"
    fxs = _late_calibration_file(path, delay_ns)
    with ms.open(path) as s:
        assert [float(f.intrinsics[0, 0]) for f in s] == fxs
        assert float(s[1].intrinsics[0, 0]) == fxs[1]  # random access agrees


def test_unstamped_calibrations_keep_the_log_time_match(tmp_path):
    path = tmp_path / "late_unstamped.mcap"
    fxs = _late_calibration_file(path, 1_000_000, stamped=False)
    with ms.open(path) as s:  # the latest logged at or before; the first one before any
        assert [float(f.intrinsics[0, 0]) for f in s] == [fxs[0], fxs[0], fxs[1]]


def _jpeg(orientation: int | None) -> bytes:
    buf = io.BytesIO()
    exif = Image.Exif()
    if orientation is not None:
        exif[0x0112] = orientation
    Image.fromarray(np.kron(IMG, np.ones((4, 4, 1), dtype=np.uint8))).save(
        buf, "JPEG", quality=95, exif=exif
    )
    return buf.getvalue()


@pytest.mark.parametrize("orientation", [None, 1, 6])
def test_jpeg_exif_orientation_is_refused_not_ignored(tmp_path, orientation):
    """A compressed image whose EXIF says it must be rotated for display is refused with a
    reason naming the frame, the topic and the orientation (its intrinsics and depth refer to
    the stored grid); upright ones (no tag, or 1) decode as stored."""
    path = tmp_path / "exif.mcap"
    with open(path, "wb") as f:
        bag = _Bag(f)
        img = bag.channel("/cam/image/compressed", "sensor_msgs/msg/CompressedImage")
        bag.add(img, 5, ros2.encode_compressed(CompressedMsg(5, "cam", "jpeg", _jpeg(orientation))))
        bag.finish()
    with ms.open(path) as s:
        if orientation in (None, 1):
            assert s[0].image.shape == (16, 24, 3)
            return
        with pytest.raises(ms.UnsupportedEncodingError) as err:
            s[0]
    msg = str(err.value)
    assert "frame 0 (t=5 ns), topic /cam/image/compressed" in msg
    assert "EXIF orientation 6 (stored to be turned 90° clockwise" in msg


def test_the_recorder_refuses_a_rotated_jpeg(tmp_path):
    with ms.Recorder(tmp_path / "out.mcap") as rec:
        rec.add_image(0, _jpeg(1))
        with pytest.raises(
            ValueError, match=r"image at t=1: .*EXIF orientation 3 \(stored rotated 180°"
        ):
            rec.add_image(1, _jpeg(3))
