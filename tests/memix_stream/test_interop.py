"""Files written by other writers (mcap-ros2-support, mcap-protobuf-support + Foxglove schemas)."""

from __future__ import annotations

import io

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.writer import Writer as ProtobufWriter
from mcap_ros2.writer import Writer as Ros2Writer
from PIL import Image

import memix_stream as ms
from memix_stream.messages import quat_to_matrix
from memix_stream.ros2 import SCHEMAS


def _stamp(t):
    return {"sec": t // 10**9, "nanosec": t % 10**9}


def test_ros2_bag_from_mcap_ros2_writer(tmp_path):
    """bgr8 colour, 16UC1 mm depth stamped 5 ms late, latched CameraInfo, a /tf with two frames."""
    rng = np.random.default_rng(0)
    path = tmp_path / "bag.mcap"
    imgs = [rng.integers(0, 256, (3, 5, 3), dtype=np.uint8) for _ in range(4)]
    depth_mm = [rng.integers(1, 5000, (3, 5)).astype(np.uint16) for _ in range(4)]
    times = [1_700_000_000_000_000_000 + i * 100_000_000 for i in range(4)]
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        s_img = w.register_msgdef("sensor_msgs/msg/Image", SCHEMAS["sensor_msgs/msg/Image"])
        s_info = w.register_msgdef(
            "sensor_msgs/msg/CameraInfo", SCHEMAS["sensor_msgs/msg/CameraInfo"]
        )
        s_tf = w.register_msgdef("tf2_msgs/msg/TFMessage", SCHEMAS["tf2_msgs/msg/TFMessage"])
        hdr = {"stamp": _stamp(times[0]), "frame_id": "cam"}
        w.write_message(
            "/cam/camera_info",
            s_info,
            {
                "header": hdr,
                "height": 3,
                "width": 5,
                "distortion_model": "plumb_bob",
                "d": [0.0] * 5,
                "k": [50.0, 0, 2, 0, 51.0, 1, 0, 0, 1],
                "r": [1.0, 0, 0, 0, 1, 0, 0, 0, 1],
                "p": [50.0, 0, 2, 0, 0, 51.0, 1, 0, 0, 0, 1, 0],
                "binning_x": 0,
                "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
            },
            log_time=times[0],
            publish_time=times[0],
        )
        for i, t in enumerate(times):
            bgr = imgs[i][..., ::-1].tobytes()
            w.write_message(
                "/cam/color/image_raw",
                s_img,
                {
                    "header": {"stamp": _stamp(t), "frame_id": "cam"},
                    "height": 3,
                    "width": 5,
                    "encoding": "bgr8",
                    "is_bigendian": 0,
                    "step": 15,
                    "data": bgr,
                },
                log_time=t,
                publish_time=t,
            )
            td = t + 5_000_000
            w.write_message(
                "/cam/depth/image_raw",
                s_img,
                {
                    "header": {"stamp": _stamp(td), "frame_id": "cam"},
                    "height": 3,
                    "width": 5,
                    "encoding": "16UC1",
                    "is_bigendian": 0,
                    "step": 10,
                    "data": depth_mm[i].tobytes(),
                },
                log_time=td,
                publish_time=td,
            )
            tfs = [
                {
                    "header": {"stamp": _stamp(t), "frame_id": "map"},
                    "child_frame_id": "base",
                    "transform": {
                        "translation": {"x": 9.0, "y": 9.0, "z": 9.0},
                        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    },
                },
                {
                    "header": {"stamp": _stamp(t), "frame_id": "map"},
                    "child_frame_id": "cam",
                    "transform": {
                        "translation": {"x": float(i), "y": 0.5, "z": -1.0},
                        "rotation": {"x": 0.0, "y": 0.0, "z": 0.6, "w": 0.8},
                    },
                },
            ]
            w.write_message("/tf", s_tf, {"transforms": tfs}, log_time=t + 1, publish_time=t + 1)
        w.finish()
    s = ms.open(path)
    assert s.topics.image == "/cam/color/image_raw" and s.topics.depth == "/cam/depth/image_raw"
    assert s.topics.pose_frame == "cam"
    frames = list(s)
    assert len(frames) == 4
    for i, fr in enumerate(frames):
        assert fr.timestamp_ns == times[i]
        np.testing.assert_array_equal(fr.image, imgs[i])  # bgr8 converted to RGB
        np.testing.assert_array_equal(fr.depth, depth_mm[i].astype(np.float32) * np.float32(1e-3))
        assert fr.intrinsics[0, 0] == 50.0 and fr.intrinsics[1, 1] == 51.0  # latched calibration
        expected = np.eye(4)
        expected[:3, :3] = quat_to_matrix((0.0, 0.0, 0.6, 0.8))
        expected[:3, 3] = [i, 0.5, -1.0]
        np.testing.assert_array_equal(fr.pose, expected)  # the "cam" transform, not "base"
    # a tighter depth tolerance than the 5 ms offset drops the depth association
    assert ms.open(path, depth_tolerance_ns=4_000_000)[0].depth is None


def _ts(t):
    return Timestamp(seconds=t // 10**9, nanos=t % 10**9)


def test_foxglove_protobuf_file(tmp_path):
    rng = np.random.default_rng(2)
    path = tmp_path / "fox.mcap"
    imgs = [rng.integers(0, 256, (4, 3, 3), dtype=np.uint8) for _ in range(3)]
    depth = [rng.uniform(0.5, 4, (4, 3)).astype(np.float32) for _ in range(3)]
    with open(path, "wb") as f:
        w = ProtobufWriter(f)
        for i in range(3):
            t = 10**9 + i * 50_000_000
            w.write_message(
                "/camera/rgb",
                RawImage(
                    timestamp=_ts(t),
                    frame_id="cam",
                    width=3,
                    height=4,
                    encoding="rgb8",
                    step=9,
                    data=imgs[i].tobytes(),
                ),
                log_time=t,
                publish_time=t,
            )
            w.write_message(
                "/camera/depth",
                RawImage(
                    timestamp=_ts(t),
                    frame_id="cam",
                    width=3,
                    height=4,
                    encoding="32FC1",
                    step=12,
                    data=depth[i].tobytes(),
                ),
                log_time=t,
                publish_time=t,
            )
            w.write_message(
                "/camera/calibration",
                CameraCalibration(
                    timestamp=_ts(t),
                    frame_id="cam",
                    width=3,
                    height=4,
                    K=[7, 0, 1, 0, 8, 2, 0, 0, 1],
                ),
                log_time=t,
                publish_time=t,
            )
            tf = FrameTransform(timestamp=_ts(t), parent_frame_id="world", child_frame_id="cam")
            tf.translation.x, tf.rotation.w = float(i), 1.0
            w.write_message("/tf", tf, log_time=t, publish_time=t)
        w.finish()
    s = ms.open(path)
    assert (s.topics.image, s.topics.depth, s.topics.calibration) == (
        "/camera/rgb",
        "/camera/depth",
        "/camera/calibration",
    )
    for i, fr in enumerate(s):
        np.testing.assert_array_equal(fr.image, imgs[i])
        assert fr.depth.tobytes() == depth[i].tobytes()
        assert fr.intrinsics.tolist() == [[7, 0, 1], [0, 8, 2], [0, 0, 1]]
        assert fr.pose[0, 3] == float(i) and fr.pose[3, 3] == 1.0


def test_foxglove_compressed_image(tmp_path):
    img = np.random.default_rng(3).integers(0, 256, (6, 4, 3), dtype=np.uint8)
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    path = tmp_path / "foxc.mcap"
    with open(path, "wb") as f:
        w = ProtobufWriter(f)
        for i in range(2):
            w.write_message(
                "/img",
                CompressedImage(timestamp=_ts(i), frame_id="c", format="png", data=buf.getvalue()),
                log_time=i,
                publish_time=i,
            )
        w.finish()
    frames = list(ms.open(path))
    assert len(frames) == 2 and frames[0].intrinsics is None and frames[0].pose is None
    np.testing.assert_array_equal(frames[1].image, img)
