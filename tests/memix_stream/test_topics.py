"""Topic detection: which colour, depth, calibration and pose topics a file's stream reads."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.writer import Writer
from PIL import Image

import memix_stream as ms
from memix_stream import ros2
from memix_stream.messages import CalibrationMsg, CompressedMsg, ImageMsg


def _info(t: int, fx: float) -> bytes:
    k = np.array([fx, 0, 3, 0, fx, 2, 0, 0, 1.0])
    msg = CalibrationMsg(
        t, "cam", 4, 6, "plumb_bob", np.zeros(5), k, np.eye(3).ravel(), np.zeros(12)
    )
    return ros2.encode_calibration(msg)


def _png() -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (6, 4)).save(buf, format="PNG")
    return buf.getvalue()


@pytest.mark.parametrize("colour", ["/camera/image_raw", "/camera/image_raw/compressed"])
def test_the_colour_calibration_is_the_image_transport_sibling_not_the_depth_cameras(
    tmp_path, colour
):
    """``/camera/camera_info`` and ``/camera/depth/camera_info`` share as long a prefix with
    ``/camera/image_raw``; the tie used to go to the channel registered first, here the depth
    camera's, whose K was returned as the colour intrinsics without a word."""
    path = tmp_path / "cal.mcap"
    names = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo")
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        sid = {n: w.register_schema(n, "ros2msg", ros2.SCHEMAS[n].encode()) for n in names}
        depth_info = w.register_channel("/camera/depth/camera_info", "cdr", sid[names[1]])
        colour_info = w.register_channel("/camera/camera_info", "cdr", sid[names[1]])
        if colour.endswith("/compressed"):
            schema = "sensor_msgs/msg/CompressedImage"
            sid[schema] = w.register_schema(schema, "ros2msg", ros2.SCHEMAS[schema].encode())
            img = w.register_channel(colour, "cdr", sid[schema])
        else:
            img = w.register_channel(colour, "cdr", sid[names[0]])
        depth = w.register_channel("/camera/depth/image_raw", "cdr", sid[names[0]])
        for t in (1, 2):
            if colour.endswith("/compressed"):
                data = ros2.encode_compressed(CompressedMsg(t, "cam", "png", _png()))
            else:
                data = ros2.encode_image(ImageMsg(t, "cam", 4, 6, "rgb8", False, 18, bytes(72)))
            w.add_message(img, t, data, t)
            dep = ImageMsg(t, "cam", 4, 6, "32FC1", False, 24, bytes(96))
            w.add_message(depth, t, ros2.encode_image(dep), t)
            w.add_message(depth_info, t, _info(t, 300.0), t)
            w.add_message(colour_info, t, _info(t, 500.0), t)
        w.finish()
    s = ms.open(path)
    assert s.topics.calibration == "/camera/camera_info"
    assert s[0].intrinsics[0, 0] == 500.0


@pytest.mark.parametrize(
    "image,info",
    [
        ("/camera/color/image", "/camera/color/camera_info"),
        ("/camera/color/image/compressed", "/camera/color/camera_info"),
        ("/cam/image_raw/compressedDepth", "/cam/camera_info"),
        ("/img", "/camera_info"),
        ("image", "camera_info"),
    ],
)
def test_camera_info_topic_of_an_image_topic(image, info):
    from memix_stream.topics import _camera_info_of

    assert _camera_info_of(image) == info
