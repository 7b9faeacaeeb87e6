"""Recorder input checks: a refused call writes nothing and names what would be valid."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

import memix_stream as ms

IMG = np.zeros((4, 6, 3), np.uint8)
K = np.array([[100.0, 0, 3], [0, 100.0, 2], [0, 0, 1]])


@pytest.mark.parametrize(
    "parts,error",
    [
        ({"depth": np.zeros((4, 6), np.uint16)}, "float metres"),  # millimetres as integers
        ({"intrinsics": np.full((3, 3), np.nan)}, "finite"),
        ({"pose": np.eye(3)}, "7-vector"),
        ({"intrinsics": K, "pose": np.diag([2.0, 2, 2, 1])}, "rigid"),
    ],
)
def test_a_refused_frame_leaves_no_part_of_itself_in_the_file(tmp_path, parts, error):
    """add_frame used to write the image (and any part before the bad one) and then raise:
    a caller that went on had a frame without the depth or pose it gave."""
    path = tmp_path / "r.mcap"
    with ms.Recorder(path) as rec:
        with pytest.raises(ValueError, match=error):
            rec.add_frame(1, IMG, **parts)
        rec.add_frame(2, IMG, depth=np.ones((4, 6), np.float32), intrinsics=K, pose=np.eye(4))
        assert rec.frames_written == 1
    with open(path, "rb") as f:
        topics = [ch.topic for _, ch, _ in make_reader(f).iter_messages()]
    assert sorted(topics) == sorted(
        ["/camera/color/image", "/camera/color/camera_info", "/camera/depth/image", "/tf"]
    )
    assert ms.open(path).timestamps.tolist() == [2]


@pytest.mark.parametrize(
    "k,size,distortion,error",
    [
        (K.T, (6, 4), None, "K must be a pinhole matrix"),  # column-major: cx, cy in the last row
        (np.diag([-100.0, 100, 1]), (6, 4), None, r"K must be .* fx, fy > 0"),
        (K, (-6, 4), None, "width must be a positive integer, got -6"),
        (K, (6, 4.5), None, "height must be a positive integer"),
        (K, (6, 4), [np.nan] * 5, "distortion .* not finite"),
    ],
)
def test_intrinsics_that_are_not_a_pinhole_calibration_are_refused(
    tmp_path, k, size, distortion, error
):
    """These used to be written as given (a transposed K read back as wrong intrinsics) or
    failed deep in the CDR encoder ("struct.error: argument out of range")."""
    error = rf"intrinsics at t=5: {error}"
    with ms.Recorder(tmp_path / "k.mcap") as rec, pytest.raises(ValueError, match=error):
        rec.add_intrinsics(5, k, *size, distortion=distortion)


def test_damaged_image_bytes_are_a_value_error_naming_the_time(tmp_path):
    error = r"image at t=3: the png bytes are not a readable image"
    with ms.Recorder(tmp_path / "b.mcap") as rec, pytest.raises(ValueError, match=error):
        rec.add_image(3, b"\x89PNG\r\n\x1a\n" + bytes(20))
