"""Reader options, association semantics, and container variants from other writer settings."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from mcap.writer import CompressionType, IndexType, Writer

import memix_stream as ms
from memix_stream import ros2
from memix_stream.association import associate_one_to_one
from memix_stream.messages import ImageMsg
from memix_stream.topics import StreamTopics

from .conftest import random_frames


def _reference_associate(a, b, tol):
    """TUM associate.py, written out plainly: all pairs within tol, smallest |Δ| first."""
    pairs = sorted(
        (abs(x - y), i, j) for i, x in enumerate(a) for j, y in enumerate(b) if abs(x - y) <= tol
    )
    out, used_a, used_b = [-1] * len(a), set(), set()
    for _, i, j in pairs:
        if i not in used_a and j not in used_b:
            out[i] = j
            used_a.add(i)
            used_b.add(j)
    return out


@pytest.mark.parametrize("seed", range(20))
def test_association_matches_reference(seed):
    rng = np.random.default_rng(seed)
    a = np.sort(rng.integers(0, 2_000, rng.integers(0, 40)))
    b = np.sort(rng.integers(0, 2_000, rng.integers(0, 40)))
    tol = int(rng.integers(0, 120))
    assert associate_one_to_one(a, b, tol).tolist() == _reference_associate(
        a.tolist(), b.tolist(), tol
    )


def test_time_window_stride_max_frames(tmp_path):
    frames = random_frames(10)
    path = tmp_path / "f.mcap"
    with ms.Recorder(path) as rec:
        for f in frames:
            rec.add_frame(f.timestamp_ns, f.image, depth=f.depth)
    t = [f.timestamp_ns for f in frames]
    s = ms.open(path, start_ns=t[2], end_ns=t[8], stride=2, max_frames=2)
    assert s.timestamps.tolist() == [t[2], t[4]] and len(s) == 2
    got = list(s)
    assert [g.index for g in got] == [0, 1] and got[1].image.tobytes() == frames[4].image.tobytes()
    assert got[1].depth.tobytes() == frames[4].depth.tobytes()
    assert s[-1].timestamp_ns == t[4]
    with pytest.raises(IndexError, match="out of range"):
        s[2]
    with pytest.raises(ValueError, match="stride"):
        ms.open(path, stride=0)
    assert isinstance(s.topics, StreamTopics) and s.topics.pose is None and not s.has_pose


def _image_file(path, *, chunked: bool, indexed: bool, summary: bool = True):
    rng = np.random.default_rng(1)
    imgs = [rng.integers(0, 256, (4, 5, 3), dtype=np.uint8) for _ in range(5)]
    with open(path, "wb") as f:
        w = Writer(
            f,
            use_chunking=chunked,
            chunk_size=200,
            compression=CompressionType.LZ4,
            index_types=IndexType.ALL if indexed else IndexType.NONE,
            use_summary_offsets=summary,
            use_statistics=summary,
            repeat_channels=summary,
            repeat_schemas=summary,
        )
        w.start("ros2", "test")
        sid = w.register_schema(
            "sensor_msgs/msg/Image", "ros2msg", ros2.SCHEMAS["sensor_msgs/msg/Image"].encode()
        )
        cid = w.register_channel("/im", "cdr", sid)
        order = [0, 2, 1, 3, 4]  # written out of log-time order
        for i in order:
            msg = ImageMsg(i * 7, "c", 4, 5, "rgb8", False, 15, imgs[i].tobytes())
            w.add_message(cid, i * 7, ros2.encode_image(msg), i * 7)
        w.finish()
    return imgs


@pytest.mark.parametrize(
    "chunked,indexed,summary",
    [(True, True, True), (True, False, True), (False, False, True), (True, True, False)],
)
def test_container_variants(tmp_path, chunked, indexed, summary):
    path = tmp_path / "v.mcap"
    imgs = _image_file(path, chunked=chunked, indexed=indexed, summary=summary)
    frames = list(ms.open(path))
    assert [f.timestamp_ns for f in frames] == [0, 7, 14, 21, 28]  # log-time order
    for f, img in zip(frames, imgs):
        assert f.image.tobytes() == img.tobytes()


def test_file_without_summary_is_scanned(tmp_path):
    """Cutting the summary and footer off a complete file keeps every frame readable."""
    path = tmp_path / "v.mcap"
    imgs = _image_file(path, chunked=True, indexed=True)
    from memix_stream.mcap_io import McapFile

    with McapFile(path) as mf:
        end = max(c.data_offset + c.compressed_size for c in mf.index.chunks)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: end + 200])
    s = ms.open(cut, on_damage="stop")
    assert [f.image.tobytes() for f in s] == [i.tobytes() for i in imgs]


def test_foxglove_json_encoding(tmp_path):
    path = tmp_path / "j.mcap"
    img = np.arange(24, dtype=np.uint8).reshape(2, 4, 3)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("", "test")
        sid = w.register_schema("foxglove.RawImage", "jsonschema", b"{}")
        cid = w.register_channel("/cam", "json", sid)
        for i in range(2):
            msg = {
                "timestamp": {"sec": 0, "nsec": i},
                "frame_id": "c",
                "width": 4,
                "height": 2,
                "encoding": "rgb8",
                "step": 12,
                "data": base64.b64encode(img.tobytes()).decode(),
            }
            w.add_message(cid, i, json.dumps(msg).encode(), i)
        w.finish()
    frames = list(ms.open(path))
    assert len(frames) == 2 and frames[1].image.tobytes() == img.tobytes()


def _be_image(t_ns: int, img: np.ndarray) -> bytes:
    """A big-endian CDR sensor_msgs/Image, laid out by hand (alignment from byte 4)."""
    import struct

    h, w, _ = img.shape
    out = bytearray(b"\x00\x00\x00\x00")  # CDR_BE

    def align(n):
        out.extend(b"\x00" * ((-(len(out) - 4)) % n))

    def string(s):
        align(4)
        out.extend(struct.pack(">I", len(s) + 1) + s.encode() + b"\x00")

    out.extend(struct.pack(">iI", t_ns // 10**9, t_ns % 10**9))
    string("cam")
    align(4)
    out.extend(struct.pack(">II", h, w))
    string("rgb8")
    out.append(1)  # is_bigendian (irrelevant for 8-bit data)
    align(4)
    out.extend(struct.pack(">I", 3 * w))
    out.extend(struct.pack(">I", img.size) + img.tobytes())
    return bytes(out)


def test_big_endian_cdr(tmp_path):
    img = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    path = tmp_path / "be.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        sid = w.register_schema(
            "sensor_msgs/msg/Image", "ros2msg", ros2.SCHEMAS["sensor_msgs/msg/Image"].encode()
        )
        cid = w.register_channel("/im", "cdr", sid)
        w.add_message(cid, 5, _be_image(5, img), 5)
        w.finish()
    (fr,) = list(ms.open(path))
    assert fr.image.tobytes() == img.tobytes() and fr.timestamp_ns == 5
    msg = ros2.decode("image", _be_image(1_500_000_000, img))
    assert (msg.stamp_ns, msg.frame_id, msg.encoding, msg.width) == (
        1_500_000_000,
        "cam",
        "rgb8",
        3,
    )


def test_index_and_seek_decompress_no_more_than_needed(tmp_path, monkeypatch):
    """The index comes from the summary and message indexes: opening decompresses nothing;
    opening a stream peeks at its first messages; seeking reads only the frame's chunks."""
    from memix_stream import mcap_io, mcap_records

    path = tmp_path / "big.mcap"
    frames = random_frames(30, h=48, w=64, seed=4)
    with ms.Recorder(path, chunk_size=20_000) as rec:
        for f in frames:
            rec.add_frame(
                f.timestamp_ns, f.image, depth=f.depth, intrinsics=f.intrinsics, pose=f.pose
            )
    calls = []
    real = mcap_records.decompress
    monkeypatch.setattr(mcap_io, "decompress", lambda *a: calls.append(1) or real(*a))
    with mcap_io.McapFile(path, prefetch=False) as mf:
        assert mf.index.used_summary and len(mf.index.chunks) > 20 and calls == []
    s = ms.open(path, prefetch=False)
    opened = len(calls)
    assert opened <= 2
    f = s[25]
    assert len(calls) - opened <= 3 and f.image.tobytes() == frames[25].image.tobytes()


@pytest.mark.parametrize(
    "k",
    [
        [np.nan, 0, 3, 0, 100, 2, 0, 0, 1],  # NaN fx
        [100, 0, np.inf, 0, 100, 2, 0, 0, 1],  # infinite cx
        [100, 0, 0, 0, 100, 0, 3, 2, 1],  # column-major: cx, cy in the last row
        [-100, 0, 3, 0, 100, 2, 0, 0, 1],  # negative focal length
    ],
)
def test_a_calibration_k_that_is_not_a_pinhole_matrix_is_a_frame_error(tmp_path, k):
    """Such a K used to be returned as the frame's intrinsics (and put the replay env's
    observation outside its space); an all-zero K still means uncalibrated."""
    from memix_stream.messages import CalibrationMsg

    path = tmp_path / "k.mcap"
    img = np.zeros((4, 6, 3), np.uint8)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        sch = {
            name: w.register_schema(name, "ros2msg", ros2.SCHEMAS[name].encode())
            for name in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo")
        }
        im = w.register_channel("/cam/image", "cdr", sch["sensor_msgs/msg/Image"])
        info = w.register_channel("/cam/camera_info", "cdr", sch["sensor_msgs/msg/CameraInfo"])
        for t, kk in ((1, np.zeros(9)), (2, np.asarray(k, float))):
            msg = ImageMsg(t, "cam", 4, 6, "rgb8", False, 18, img.tobytes())
            w.add_message(im, t, ros2.encode_image(msg), t)
            cal = CalibrationMsg(t, "cam", 4, 6, "plumb_bob", np.zeros(5), kk, np.eye(3).ravel(),
                                 np.zeros(12))  # fmt: skip
            w.add_message(info, t, ros2.encode_calibration(cal), t)
        w.finish()
    s = ms.open(path)
    assert s[0].intrinsics is None  # all zeros: uncalibrated
    with pytest.raises(
        ms.StreamCorruptError, match=r"frame 1 .*/cam/camera_info.*not a pinhole"
    ) as e:
        s[1]
    assert e.value.frame == 1 and str(path) in str(e.value)
