"""The memix stream profile v1: topic names, frame ids and metadata keys (docs/stream-format.md)."""

from __future__ import annotations

PROFILE_VERSION = "1"

RGB_COMPRESSED_TOPIC = "/camera/color/image/compressed"
"""sensor_msgs/msg/CompressedImage: the original PNG/JPEG bytes, never re-encoded."""
RGB_TOPIC = "/camera/color/image"
"""sensor_msgs/msg/Image, encoding rgb8."""
CAMERA_INFO_TOPIC = "/camera/color/camera_info"
"""sensor_msgs/msg/CameraInfo of the colour camera."""
DEPTH_TOPIC = "/camera/depth/image"
"""sensor_msgs/msg/Image, 32FC1, metres, registered to the colour image; 0 / NaN = invalid."""
TF_TOPIC = "/tf"
"""tf2_msgs/msg/TFMessage: ground-truth camera-to-world, parent WORLD_FRAME, child CAMERA_FRAME."""

WORLD_FRAME = "world"
CAMERA_FRAME = "camera_color_optical_frame"

METADATA_NAME = "memix.dataset"
"""Name of the file metadata record (string → string) describing source and conventions."""

DEFAULT_TOLERANCE_NS = 20_000_000
"""Association tolerance (20 ms, as TUM's associate.py's 0.02 s)."""
