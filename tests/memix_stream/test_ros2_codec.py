"""The ROS 2 encoders (mcap-ros2-support's serializer): pinned bytes and round trips through
both the project's decoder and mcap-ros2-support's decoder."""

from __future__ import annotations

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic

from memix_stream import ros2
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


def _theirs(schema: str, data: bytes):
    return generate_dynamic(schema, ros2.SCHEMAS[schema])[schema](data)


def test_compressed_bytes_hand_computed():
    # encapsulation LE | sec 0 | nanosec 5 | "c\0" (len 2) + 2 pad | "png\0" (len 4) | 3 bytes
    want = bytes.fromhex("0001000000000000050000000200000063000000")
    want += bytes.fromhex("04000000706e670003000000616263")
    assert ros2.encode_compressed(CompressedMsg(5, "c", "png", b"abc")) == want


def test_transform_bytes_hand_computed():
    # count 1 | sec 1, nanosec 2 | "w\0" + 2 pad | "c\0" + 2 pad | 4 pad to 8 | 7 float64
    data = ros2.encode_transforms([TransformMsg(1_000_000_002, "w", "c", (1, 2, 3), (0, 0, 0, 1))])
    head = bytes.fromhex("00010000010000000100000002000000")
    head += bytes.fromhex("0200000077000000020000006300000000000000")
    assert data == head + np.array([1, 2, 3, 0, 0, 0, 1], "<f8").tobytes()


def test_image_round_trips_through_both_decoders():
    raw = bytes(range(72))
    msg = ImageMsg(123_456_789_012, "cam", 4, 6, "rgb8", False, 18, raw)
    data = ros2.encode_image(msg)
    assert ros2.decode(IMAGE, data) == msg
    m = _theirs("sensor_msgs/msg/Image", data)
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (123, 456_789_012)
    assert (m.height, m.width, m.encoding, m.step, bytes(m.data)) == (4, 6, "rgb8", 18, raw)


def test_compressed_round_trips_through_both_decoders():
    msg = CompressedMsg(7, "cam", "jpeg", b"\xff\xd8payload")
    data = ros2.encode_compressed(msg)
    assert ros2.decode(COMPRESSED, data) == msg
    m = _theirs("sensor_msgs/msg/CompressedImage", data)
    assert (m.format, bytes(m.data), m.header.frame_id) == ("jpeg", b"\xff\xd8payload", "cam")


@pytest.mark.parametrize("d", [np.arange(5.0) / 7, np.zeros(0), np.arange(8.0) - 3.5])
def test_calibration_round_trips_through_both_decoders(d):
    k, r, p = np.arange(9.0) + 0.25, np.eye(3), np.arange(12.0) * 1.5
    msg = CalibrationMsg(9, "cam", 480, 640, "plumb_bob", d, k, r, p)
    data = ros2.encode_calibration(msg)
    back = ros2.decode(CALIBRATION, data)
    for a, b in zip((back.d, back.k, back.r, back.p), (d, k, r, p)):
        np.testing.assert_array_equal(np.ravel(a), np.ravel(b))
    m = _theirs("sensor_msgs/msg/CameraInfo", data)
    assert (m.height, m.width, m.distortion_model) == (480, 640, "plumb_bob")
    np.testing.assert_array_equal(m.d, d)
    np.testing.assert_array_equal(m.k, k)
    np.testing.assert_array_equal(m.p, p)
    assert (m.binning_x, m.roi.width, m.roi.do_rectify) == (0, 0, False)


def test_transforms_round_trip_through_both_decoders():
    ts = [
        TransformMsg(3, "world", "cam", (1.0, 2.0, 3.0), (0.1, 0.2, 0.3, 0.9)),
        TransformMsg(-3_000_000_001, "w", "c2", (-1.0, 0.5, 0.0), (0.0, 0.0, 0.0, 1.0)),
    ]
    data = ros2.encode_transforms(ts)
    assert ros2.decode(TRANSFORM, data) == ts
    m = _theirs("tf2_msgs/msg/TFMessage", data)
    t = m.transforms[1]
    assert (t.header.stamp.sec, t.header.stamp.nanosec, t.child_frame_id) == (-4, 999_999_999, "c2")
    assert (t.transform.translation.x, t.transform.rotation.w) == (-1.0, 1.0)
    assert ros2.decode(TRANSFORM, ros2.encode_transforms([])) == []


def test_out_of_range_stamp_and_bad_calibration_are_clear_errors():
    with pytest.raises(ValueError, match="does not fit a ROS 2 Time"):
        ros2.encode_compressed(CompressedMsg(2**31 * 10**9, "c", "png", b""))
    bad = CalibrationMsg(
        0, "c", 1, 1, "plumb_bob", np.zeros(5), np.zeros(8), np.eye(3), np.zeros(12)
    )
    with pytest.raises(ValueError, match="field k needs 9 values, got 8"):
        ros2.encode_calibration(bad)
