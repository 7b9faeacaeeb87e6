"""Write predictions to an MCAP file viewable in Foxglove (ROS 2 message profile, CDR).

Topics (stamps = the input frame's timestamp; frame ids follow the memix stream profile, so
``memix_stream.open`` reads the file back as a stream of predicted depth and poses):

* ``/camera/color/image`` ``sensor_msgs/Image`` rgb8: the image as the backbone saw it.
* ``/camera/depth/image`` ``sensor_msgs/Image`` 32FC1: predicted depth (m, up to scale).
* ``/camera/color/camera_info`` ``sensor_msgs/CameraInfo``: input intrinsics scaled to the
  prediction resolution (only when the stream has intrinsics).
* ``/memix/confidence`` ``sensor_msgs/Image`` 32FC1: confidence.
* ``/memix/points`` ``sensor_msgs/PointCloud2`` (x, y, z float32, rgb packed float32) in
  ``world``: the frame's confidence-filtered, subsampled world points.
* ``/tf`` ``tf2_msgs/TFMessage``: predicted camera-to-world ``world → camera_color_optical_frame``
  and, when the stream has it, the GT pose ``world → camera_gt``.
* ``/memix/write_counts`` ``std_msgs/UInt32MultiArray``: cumulative per-token write counts.
* ``/memix/write_mask`` ``std_msgs/UInt8MultiArray``: this frame's per-token write mask.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from memix_stream import profile
from memix_stream.ros2 import SCHEMAS

__all__ = ["PredictionWriter"]

_SEP = "=" * 80
_HEADER_DEPS = SCHEMAS["sensor_msgs/msg/Image"].split(_SEP, 1)[1]  # Header + Time definitions

_POINTCLOUD2 = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n"
    "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n"
    f"{_SEP}\nMSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\n"
    "uint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
    "string name\nuint32 offset\nuint8 datatype\nuint32 count\n" + _SEP + _HEADER_DEPS
)


def _multiarray(kind: str) -> str:
    return (
        f"std_msgs/MultiArrayLayout layout\n{kind}[] data\n{_SEP}\nMSG: std_msgs/MultiArrayLayout\n"
        f"std_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n{_SEP}\n"
        "MSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n"
    )


def _stamp(t: int) -> dict[str, int]:
    return {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}


def _header(t: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": _stamp(t), "frame_id": frame_id}


def _image(t: int, arr: np.ndarray, encoding: str) -> dict[str, Any]:
    a = np.ascontiguousarray(arr)
    h, w = a.shape[:2]
    return {
        "header": _header(t, profile.CAMERA_FRAME),
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": a.strides[0],
        "data": a.tobytes(),
    }


def _transform(t: int, child: str, pose: np.ndarray) -> dict[str, Any]:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(pose, np.float64)[:3, :3]).as_quat()
    tr = np.asarray(pose, np.float64)[:3, 3]
    return {
        "header": _header(t, profile.WORLD_FRAME),
        "child_frame_id": child,
        "transform": {
            "translation": {"x": float(tr[0]), "y": float(tr[1]), "z": float(tr[2])},
            "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
        },
    }


class PredictionWriter:
    """Append predicted frames to an MCAP at ``path`` (opened on a path you own; see
    :func:`memix.atomic.atomic_path` for atomic placement). Use as a context manager.
    """

    def __init__(self, path: str | os.PathLike[str], metadata: dict[str, str] | None = None):
        from mcap_ros2.writer import Writer

        self._f = open(path, "wb")  # noqa: SIM115 (closed in close())
        self._w = Writer(self._f)
        self._schemas: dict[str, Any] = {}
        meta = {
            "content": "memix predictions",
            "pose_convention": "c2w",
            "depth_unit": "m (up to scale)",
        }
        meta.update(metadata or {})
        self._w.add_metadata("memix.predictions", meta)

    def _schema(self, name: str) -> Any:
        if name not in self._schemas:
            text = {
                "sensor_msgs/msg/PointCloud2": _POINTCLOUD2,
                "std_msgs/msg/UInt32MultiArray": _multiarray("uint32"),
                "std_msgs/msg/UInt8MultiArray": _multiarray("uint8"),
            }.get(name) or SCHEMAS[name]
            self._schemas[name] = self._w.register_msgdef(name, text)
        return self._schemas[name]

    def _put(self, topic: str, schema: str, t: int, msg: dict[str, Any]) -> None:
        self._w.write_message(topic, self._schema(schema), msg, log_time=t, publish_time=t)

    def add(
        self,
        t: int,
        *,
        rgb: np.ndarray,
        depth: np.ndarray,
        conf: np.ndarray,
        pose: np.ndarray,
        points: np.ndarray,
        colors: np.ndarray,
        write_counts: np.ndarray | None = None,
        write_mask: np.ndarray | None = None,
        intrinsics: np.ndarray | None = None,
        gt_pose: np.ndarray | None = None,
    ) -> None:
        """Write one frame (see module docstring for the topics)."""
        img = "sensor_msgs/msg/Image"
        self._put(profile.RGB_TOPIC, img, t, _image(t, np.asarray(rgb, np.uint8), "rgb8"))
        self._put(profile.DEPTH_TOPIC, img, t, _image(t, np.asarray(depth, "<f4"), "32FC1"))
        self._put("/memix/confidence", img, t, _image(t, np.asarray(conf, "<f4"), "32FC1"))
        if intrinsics is not None:
            h, w = np.asarray(depth).shape
            k = np.asarray(intrinsics, np.float64)
            p = np.zeros((3, 4))
            p[:, :3] = k
            self._put(
                profile.CAMERA_INFO_TOPIC,
                "sensor_msgs/msg/CameraInfo",
                t,
                {
                    "header": _header(t, profile.CAMERA_FRAME),
                    "height": h,
                    "width": w,
                    "distortion_model": "plumb_bob",
                    "d": [0.0] * 5,
                    "k": k.ravel().tolist(),
                    "r": np.eye(3).ravel().tolist(),
                    "p": p.ravel().tolist(),
                    "binning_x": 0,
                    "binning_y": 0,
                    "roi": {
                        "x_offset": 0,
                        "y_offset": 0,
                        "height": 0,
                        "width": 0,
                        "do_rectify": False,
                    },
                },
            )
        tfs = [_transform(t, profile.CAMERA_FRAME, pose)]
        if gt_pose is not None:
            tfs.append(_transform(t, "camera_gt", gt_pose))
        self._put(profile.TF_TOPIC, "tf2_msgs/msg/TFMessage", t, {"transforms": tfs})
        pts = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
        col = np.asarray(colors, np.uint8).reshape(-1, 3).astype(np.uint32)
        packed = ((col[:, 0] << 16) | (col[:, 1] << 8) | col[:, 2]).view("<f4")
        rec = np.empty(
            pts.shape[0], dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")]
        )
        rec["x"], rec["y"], rec["z"], rec["rgb"] = pts[:, 0], pts[:, 1], pts[:, 2], packed
        fields = [
            {"name": n, "offset": 4 * i, "datatype": 7, "count": 1}
            for i, n in enumerate(("x", "y", "z", "rgb"))
        ]
        self._put(
            "/memix/points",
            "sensor_msgs/msg/PointCloud2",
            t,
            {
                "header": _header(t, profile.WORLD_FRAME),
                "height": 1,
                "width": int(pts.shape[0]),
                "fields": fields,
                "is_bigendian": False,
                "point_step": 16,
                "row_step": 16 * int(pts.shape[0]),
                "data": rec.tobytes(),
                "is_dense": True,
            },
        )
        for topic, schema, arr in (
            ("/memix/write_counts", "std_msgs/msg/UInt32MultiArray", write_counts),
            ("/memix/write_mask", "std_msgs/msg/UInt8MultiArray", write_mask),
        ):
            if arr is None:
                continue
            a = np.asarray(arr).reshape(-1)
            data: Any = (
                a.astype(np.uint8).tobytes()
                if schema.endswith("UInt8MultiArray")
                else a.astype(int).tolist()
            )
            self._put(
                topic,
                schema,
                t,
                {
                    "layout": {
                        "dim": [{"label": "token", "size": a.size, "stride": a.size}],
                        "data_offset": 0,
                    },
                    "data": data,
                },
            )

    def close(self) -> None:
        self._w.finish()
        self._f.close()

    def __enter__(self) -> PredictionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
