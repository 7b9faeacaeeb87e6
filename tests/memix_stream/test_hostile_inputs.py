"""Files other writers produce and odd payloads: each is read exactly or refused clearly."""

from __future__ import annotations

import base64
import json
import re
import struct

import numpy as np
import pytest
from mcap.writer import Writer

import memix_stream as ms
from memix_stream import foxglove, ros2
from memix_stream.messages import IMAGE, ImageMsg

IMG = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)


def _cdr_image(t: int, encoding: str = "rgb8") -> bytes:
    return ros2.encode_image(ImageMsg(t, "c", 4, 6, encoding, False, 18, IMG.tobytes()))


def _ros2_writer(f, **kw) -> tuple[Writer, int]:
    w = Writer(f, **kw)
    w.start("ros2", "test")
    sid = w.register_schema(
        "sensor_msgs/msg/Image", "ros2msg", ros2.SCHEMAS["sensor_msgs/msg/Image"].encode()
    )
    return w, w.register_channel("/cam/image", "cdr", sid)


def _json_file(path, msgs: list[dict]) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("", "test")
        cid = w.register_channel(
            "/cam", "json", w.register_schema("foxglove.RawImage", "jsonschema", b"{}")
        )
        for i, m in enumerate(msgs):
            w.add_message(cid, 7 + i, json.dumps(m).encode(), 7 + i)
        w.finish()


def _raw_json(**fields) -> dict:
    m = {"width": 6, "height": 4, "encoding": "rgb8", "step": 18}
    m["data"] = base64.b64encode(IMG.tobytes()).decode()
    m.update(fields)
    return m


@pytest.mark.parametrize(
    "fields,error",
    [
        ({"height": "x"}, "field 'height' is 'x', expected an integer"),
        ({"width": 6.5}, "field 'width' is 6.5, expected an integer"),
        ({"width": float("inf")}, "field 'width' is inf, expected an integer"),
        ({"step": float("nan")}, "field 'step' is nan, expected an integer"),
        ({"data": [300] * 72}, "field 'data' is not bytes"),
        ({"data": {"a": 1}}, "field 'data' is not bytes"),
        ({"encoding": 3}, "field 'encoding' is 3, expected a string"),
        ({"timestamp": 5}, "field 'timestamp' is 5, expected an object"),
    ],
)
def test_json_fields_of_the_wrong_type_are_clear_errors(tmp_path, fields, error):
    """These raised bare TypeError/ValueError from deep inside the Foxglove converter."""
    path = tmp_path / "j.mcap"
    _json_file(path, [_raw_json(**fields)])
    with pytest.raises(ms.StreamCorruptError) as ei:
        ms.open(path)
    msg = str(ei.value)
    assert str(path) in msg and "/cam" in msg and error in msg
    assert "message 0, log time 7 ns" in msg


def test_json_image_data_as_a_byte_list_and_json_timestamps(tmp_path):
    path = tmp_path / "j.mcap"
    _json_file(path, [_raw_json(data=IMG.ravel().tolist(), width=6.0)])
    (fr,) = list(ms.open(path))
    assert fr.image.tobytes() == IMG.tobytes() and fr.timestamp_ns == 7
    dec = foxglove.make_decoder(IMAGE, 1, "foxglove.RawImage", "jsonschema", b"", "json")
    stamp = {"timestamp": {"sec": 3, "nsec": 5}}  # Foxglove's JSON Time is sec/nsec
    assert dec(json.dumps(_raw_json(**stamp)).encode()).stamp_ns == 3_000_000_005


def test_image_topic_with_an_unsupported_encoding_is_named(tmp_path):
    path = tmp_path / "yuv.mcap"
    with open(path, "wb") as f:
        w, cid = _ros2_writer(f)
        w.add_message(cid, 1, _cdr_image(1, "yuv422"), 1)
        w.finish()
    with pytest.raises(ms.UnsupportedEncodingError) as ei:
        ms.open(path)
    msg = str(ei.value)
    assert str(path) in msg and "'/cam/image' has encoding 'yuv422'" in msg
    assert "rgb8" in msg and "32FC1" in msg  # what would be valid
    assert "/cam/image [sensor_msgs/msg/Image, cdr] 1 messages" in msg


def test_channel_listed_only_in_the_summary(tmp_path):
    """mcap's writer puts a channel without messages only in the summary section."""
    path = tmp_path / "empty.mcap"
    with open(path, "wb") as f:
        w, _ = _ros2_writer(f)
        w.finish()
    with pytest.raises(ms.TopicNotFoundError, match="image topic '/cam/image' has no messages"):
        ms.open(path, image_topic="/cam/image")
    with pytest.raises(ms.TopicNotFoundError) as ei:
        ms.open(path)
    assert "/cam/image [sensor_msgs/msg/Image, cdr] 0 messages" in str(ei.value)


@pytest.mark.parametrize("chunked", [False, True])
def test_log_time_beyond_int64_is_damage_not_overflow(tmp_path, chunked):
    """MCAP log times are uint64; the index is int64 ns. This used to be an OverflowError
    (or, through the summary, a wrapped negative time)."""
    path = tmp_path / "late.mcap"
    with open(path, "wb") as f:
        w, cid = _ros2_writer(f, use_chunking=chunked, chunk_size=100)
        w.add_message(cid, 5, _cdr_image(5), 5)
        w.add_message(cid, 2**63 + 5, _cdr_image(6), 6)
        w.finish()
    got, err = [], None
    try:
        with ms.open(path) as s:
            got.extend(fr.timestamp_ns for fr in s)
    except ms.StreamError as exc:
        err = exc
    assert got == [5]
    assert isinstance(err, ms.StreamCorruptError) and str(path) in str(err)
    assert f"log time {2**63 + 5} ns is beyond 2^63 - 1 ns" in str(err)


def test_extension_records_in_the_data_section_are_skipped(tmp_path):
    """Opcodes 0x80-0xFF are reserved for application extensions; readers skip them."""
    path = tmp_path / "ext.mcap"
    with open(path, "wb") as f:
        w, cid = _ros2_writer(f, use_chunking=False)
        w.add_message(cid, 1, _cdr_image(1), 1)
        f.write(bytes([0x80]) + struct.pack("<Q", 3) + b"abc")
        w.add_message(cid, 2, _cdr_image(2), 2)
        w.finish()
    data = path.read_bytes()
    ext = data.index(b"\x80\x03\x00\x00\x00\x00\x00\x00\x00abc")
    assert data.index(IMG.tobytes()) < ext < data.rindex(IMG.tobytes())  # between the two
    frames = list(ms.open(path))
    assert [f.timestamp_ns for f in frames] == [1, 2]
    assert all(f.image.tobytes() == IMG.tobytes() for f in frames)


def test_closed_stream_says_so(tmp_path):
    path = tmp_path / "s.mcap"
    with open(path, "wb") as f:
        w, cid = _ros2_writer(f)
        w.add_message(cid, 1, _cdr_image(1), 1)
        w.finish()
    s = ms.open(path)
    s.close()
    with pytest.raises(ms.StreamError, match="the stream is closed") as ei:
        s[0]
    assert not isinstance(ei.value, ms.StreamCorruptError)  # not reported as file damage


def _summary_records(data: bytes) -> list[tuple[int, int]]:
    """(opcode, file offset) of each record in the summary section."""
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    footer = len(data) - 8 - 29
    out, pos = [], summary_start
    while pos < footer:
        op, n = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos))
        pos += 9 + n
    return out


@pytest.mark.parametrize("field", ["chunk_start", "metadata_offset"])
def test_summary_index_pointing_past_the_file_falls_back_to_a_scan(tmp_path, field):
    """Without a summary CRC a damaged index offset used to reach seek/read (OSError,
    MemoryError, OverflowError); now the summary is distrusted and the file scanned."""
    path = tmp_path / "s.mcap"
    with open(path, "wb") as f:
        w, cid = _ros2_writer(f, enable_crcs=False, chunk_size=100)
        for t in range(3):
            w.add_message(cid, t, _cdr_image(t), t)
        w.add_metadata("memix.dataset", {"source": "test"})
        w.finish()
    data = bytearray(path.read_bytes())
    op = 0x08 if field == "chunk_start" else 0x0D  # ChunkIndex / MetadataIndex
    pos = next(p for o, p in _summary_records(bytes(data)) if o == op)
    at = pos + 9 + (16 if op == 0x08 else 0)  # chunk_start_offset / offset
    struct.pack_into("<Q", data, at, 2**64 - 2)
    path.write_bytes(bytes(data))
    with ms.open(path) as s:
        assert not s._mf.index.used_summary
        assert [f.timestamp_ns for f in s] == [0, 1, 2]
        assert s.metadata == {"source": "test"}


def _tf_file(path, image_frame: str) -> None:
    from memix_stream.messages import TransformMsg

    with open(path, "wb") as f:
        w, cid = _ros2_writer(f)
        tf_sid = w.register_schema(
            "tf2_msgs/msg/TFMessage", "ros2msg", ros2.SCHEMAS["tf2_msgs/msg/TFMessage"].encode()
        )
        tf_cid = w.register_channel("/tf", "cdr", tf_sid)
        for t in range(2):
            img = ImageMsg(t, image_frame, 4, 6, "rgb8", False, 18, IMG.tobytes())
            w.add_message(cid, t, ros2.encode_image(img), t)
            odom = TransformMsg(t, "odom", "base_link", (float(t), 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
            w.add_message(tf_cid, t, ros2.encode_transforms([odom]), t)
        w.finish()


def test_a_transform_of_another_frame_is_not_taken_as_the_camera_pose(tmp_path):
    """A bag whose /tf holds only odom -> base_link: that is not the pose of the camera
    frame the images name (it used to be returned as camera-to-world)."""
    path = tmp_path / "tf.mcap"
    _tf_file(path, "camera_color_optical_frame")
    with ms.open(path) as s:
        assert not s.has_pose and s[0].pose is None
        (note,) = s.topics.notes
        assert "['base_link']" in note and "'camera_color_optical_frame'" in note
        assert "pose_frame=" in note
    with ms.open(path, pose_frame="base_link") as s:  # asked for explicitly: given
        assert s[1].pose[0, 3] == 1.0
    _tf_file(path, "")  # images that name no frame: the only transform is used
    with ms.open(path) as s:
        assert s.topics.pose_frame == "base_link" and s[1].pose[0, 3] == 1.0
    _tf_file(path, "/base_link")  # a ROS 1 style leading slash names the same frame
    with ms.open(path) as s:
        assert s.topics.pose_frame == "base_link" and s[1].pose[0, 3] == 1.0
        assert not s.topics.notes


def test_stream_slices_as_its_docstring_says(tmp_path):
    path = tmp_path / "s.mcap"
    with open(path, "wb") as f:
        w, cid = _ros2_writer(f)
        for t in range(5):
            w.add_message(cid, t, _cdr_image(t), t)
        w.finish()
    with ms.open(path) as s:
        assert [f.timestamp_ns for f in s[1:4]] == [1, 2, 3]
        assert [f.index for f in s[::-2]] == [4, 2, 0] and s[7:] == []
        with pytest.raises(TypeError, match="an int or a slice, got str"):
            s["1"]


def _png_header_only(width: int, height: int) -> bytes:
    """A PNG whose IHDR claims ``width`` x ``height`` (8-bit grey) and holds no pixels."""
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return (
            struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b"")


@pytest.mark.parametrize(
    "data,error",
    [
        (b"garbage!!", "not a PNG, JPEG or WebP image (9 bytes starting b'garbage!')"),
        (_png_header_only(30000, 30000), "could be decompression bomb"),
    ],
)
def test_undecodable_compressed_images_are_frame_errors(tmp_path, data, error):
    """A decompression bomb used to escape as PIL's DecompressionBombError."""
    from memix_stream.messages import CompressedMsg

    path = tmp_path / "c.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        schema = ros2.SCHEMAS["sensor_msgs/msg/CompressedImage"].encode()
        sid = w.register_schema("sensor_msgs/msg/CompressedImage", "ros2msg", schema)
        cid = w.register_channel("/cam/image/compressed", "cdr", sid)
        w.add_message(cid, 3, ros2.encode_compressed(CompressedMsg(3, "c", "png", data)), 3)
        w.finish()
    with ms.open(path) as s, pytest.raises(ms.StreamCorruptError) as ei:
        s[0]
    msg = str(ei.value)
    assert str(path) in msg and "frame 0 (t=3 ns)" in msg and "/cam/image/compressed" in msg
    assert error in msg


@pytest.mark.parametrize(
    "encoding,dtype,big,expected",
    [
        ("rgb8", "u1", False, lambda a: a),
        ("bgr8", "u1", False, lambda a: a[..., ::-1]),
        ("mono8", "u1", False, lambda a: np.repeat(a[..., :1], 3, axis=2)),
        ("16UC1", "<u2", False, lambda a: a.astype(np.float32) * np.float32(1e-3)),
        ("16UC1", ">u2", True, lambda a: a.astype(np.float32) * np.float32(1e-3)),
        ("32FC1", ">f4", True, lambda a: a.astype(np.float32)),
    ],
)
def test_padded_rows_and_byte_order_from_mcap_ros2(tmp_path, encoding, dtype, big, expected):
    """Rows padded past width x channels (an odd step, so 16/32-bit rows are unaligned), as
    camera drivers write them; big-endian multi-byte depth."""
    from mcap_ros2.writer import Writer as Ros2Writer

    rng = np.random.default_rng(4)
    channels = 3 if encoding in ("rgb8", "bgr8") else 1
    if dtype == "u1":
        arr = rng.integers(0, 256, (3, 5, channels), dtype=np.uint8)
    else:
        arr = rng.integers(1, 60000, (3, 5)).astype(dtype)
    row = arr[0].nbytes
    step = row + 3
    data = b"".join(arr[r].tobytes() + b"\xee" * 3 for r in range(3))[:-3]  # last row unpadded
    path = tmp_path / "pad.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/Image", ros2.SCHEMAS["sensor_msgs/msg/Image"])
        hdr = {"stamp": {"sec": 0, "nanosec": 9}, "frame_id": "c"}
        rgb = {"header": hdr, "height": 3, "width": 5, "encoding": "rgb8", "is_bigendian": 0}
        rgb.update(step=15, data=np.zeros((3, 5, 3), np.uint8).tobytes())
        msg = {"header": hdr, "height": 3, "width": 5, "encoding": encoding}
        msg.update(is_bigendian=int(big), step=step, data=data)
        topic = "/cam/image" if dtype == "u1" else "/cam/depth"
        if dtype != "u1":
            w.write_message("/cam/image", schema, rgb, log_time=9, publish_time=9)
        w.write_message(topic, schema, msg, log_time=9, publish_time=9)
        w.finish()
    (fr,) = list(ms.open(path))
    got = fr.image if dtype == "u1" else fr.depth
    want = expected(arr) if dtype == "u1" else expected(arr.astype(arr.dtype.newbyteorder("=")))
    np.testing.assert_array_equal(got, want)


def test_protobuf_transform_without_rotation_is_identity(tmp_path):
    """A FrameTransform that sets only its translation decodes with rotation (0, 0, 0, 0)
    from protobuf; every frame used to fail with "quaternion ... has no orientation"."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap_protobuf.writer import Writer as ProtobufWriter

    path = tmp_path / "fox.mcap"
    with open(path, "wb") as f:
        w = ProtobufWriter(f)
        for i in range(2):
            im = RawImage(frame_id="cam", width=6, height=4, encoding="rgb8", step=18)
            im.data = IMG.tobytes()
            w.write_message("/cam", im, log_time=i, publish_time=i)
            tf = FrameTransform(parent_frame_id="world", child_frame_id="cam")
            tf.translation.x = i + 0.5
            w.write_message("/tf", tf, log_time=i, publish_time=i)
        w.finish()
    poses = [fr.pose for fr in ms.open(path)]
    expected = np.eye(4)
    expected[0, 3] = 1.5
    np.testing.assert_array_equal(poses[1], expected)


def test_json_calibration_without_k_is_uncalibrated(tmp_path):
    """Every frame used to fail ("expected 9 numbers, got 0"); an empty K now means no
    intrinsics, as an all-zero K does in a ROS CameraInfo. A K of the wrong length is an error."""
    path = tmp_path / "cal.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("", "test")
        img_cid = w.register_channel(
            "/cam/image", "json", w.register_schema("foxglove.RawImage", "jsonschema", b"{}")
        )
        sid = w.register_schema("foxglove.CameraCalibration", "jsonschema", b"{}")
        cal_cid = w.register_channel("/cam/calibration", "json", sid)
        for t, k in ((0, []), (1, [1.0, 2.0])):
            w.add_message(img_cid, t, json.dumps(_raw_json()).encode(), t)
            cal = {"frame_id": "c", "width": 6, "height": 4, "K": k}
            w.add_message(cal_cid, t, json.dumps(cal).encode(), t)
        w.finish()
    with ms.open(path) as s:
        assert s.topics.calibration == "/cam/calibration" and s[0].intrinsics is None
        with pytest.raises(ms.StreamCorruptError, match="field 'K' has 2 numbers, expected 9"):
            s[1]


def test_size_change_mid_stream_and_schemaless_channels(tmp_path):
    """Already handled (regression coverage): each frame keeps its own size, the replay env
    (one fixed observation space) refuses the odd frame by name; a schemaless channel
    (schema id 0) is listed and skipped."""
    import gymnasium as gym

    big = np.arange(5 * 7 * 3, dtype=np.uint8).reshape(5, 7, 3)
    path = tmp_path / "sizes.mcap"
    with open(path, "wb") as f:
        w, cid = _ros2_writer(f)
        text = w.register_channel("/log", "text", 0)
        w.add_message(cid, 1, _cdr_image(1), 1)
        w.add_message(text, 1, b"hello", 1)
        msg = ImageMsg(2, "c", 5, 7, "rgb8", False, 21, big.tobytes())
        w.add_message(cid, 2, ros2.encode_image(msg), 2)
        w.finish()
    with ms.open(path) as s:
        assert [f.image.shape for f in s] == [(4, 6, 3), (5, 7, 3)]
        assert s[1].image.tobytes() == big.tobytes()
    with pytest.raises(ms.TopicNotFoundError) as ei:
        ms.open(path, image_topic="/log")
    assert "topic '/log' has schema '(no schema)', not an image type" in str(ei.value)
    assert "/log [(no schema), text] 1 messages" in str(ei.value)
    env = gym.make("memix/StreamReplay-v0", path=path).unwrapped
    env.reset()
    with pytest.raises(ms.StreamError, match="frame 1 is 7x5, the environment's observation space"):
        env.step(0)
    env.close()


def test_a_topic_recorded_on_two_channels_is_noted(tmp_path):
    """Only one channel of a topic is read; the other channel's messages are no longer
    dropped without a word."""
    path = tmp_path / "twins.mcap"
    with open(path, "wb") as f:
        w, cid = _ros2_writer(f)
        sid = w.register_schema(
            "sensor_msgs/msg/Image", "ros2msg", ros2.SCHEMAS["sensor_msgs/msg/Image"].encode()
        )
        twin = w.register_channel("/cam/image", "cdr", sid, {"publisher": "2"})
        for t in range(3):
            w.add_message(cid, t, _cdr_image(t), t)
        w.add_message(twin, 9, _cdr_image(9), 9)
        w.finish()
    with ms.open(path) as s:
        assert s.timestamps.tolist() == [0, 1, 2]
        (note,) = s.topics.notes
        assert note == (
            f"topic '/cam/image' is recorded on 2 channels (ids [{cid}, {twin}]); only channel "
            f"{cid} is read (3 of 4 messages)"
        )


@pytest.mark.parametrize(
    ("schema", "fields", "error"),
    [
        ("foxglove.FrameTransform", {"rotation": [0, 0, 0, 1]}, "field 'rotation' is [0, 0, 0, 1]"),
        ("foxglove.FrameTransform", {"translation": "1 2 3"}, "field 'translation' is '1 2 3'"),
        ("foxglove.FrameTransforms", {"transforms": [[1, 2]]}, "field 'transforms[]' is [1, 2]"),
    ],
)
def test_json_transform_fields_that_are_not_objects_are_refused(schema, fields, error):
    """They were read as all defaults: an identity rotation or zero translation, silently."""
    from memix_stream.errors import DecodeError
    from memix_stream.messages import TRANSFORM

    dec = foxglove.make_decoder(TRANSFORM, 1, schema, "jsonschema", b"", "json")
    ok = {"parent_frame_id": "world", "child_frame_id": "cam", "rotation": {"w": 1.0}}
    body = {"transforms": [ok]} if schema.endswith("s") else ok
    assert dec(json.dumps(body).encode())[0].child == "cam"
    with pytest.raises(DecodeError, match=re.escape(error) + ", expected an object"):
        dec(json.dumps(dict(ok, **fields) if "transforms" not in fields else fields).encode())
