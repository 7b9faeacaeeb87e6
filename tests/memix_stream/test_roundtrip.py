"""Recorder → reader round trips, bit-exact, and interoperability with independent codecs."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from PIL import Image

import memix_stream as ms
from memix_stream import profile
from memix_stream.messages import quat_to_matrix

from .conftest import random_frames


def _write(path, frames, **kw):
    with ms.Recorder(path, **kw) as rec:
        for f in frames:
            rec.add_frame(
                f.timestamp_ns, f.image, depth=f.depth, intrinsics=f.intrinsics, pose=f.pose
            )


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_field_round_trips_bit_exactly(tmp_path, compression):
    frames = random_frames(7)
    path = tmp_path / "rt.mcap"
    _write(path, frames, compression=compression, chunk_size=300)
    s = ms.open(path)
    assert len(s) == 7
    assert s.timestamps.tolist() == [f.timestamp_ns for f in frames]
    for src, got in zip(frames, s):
        assert got.timestamp_ns == src.timestamp_ns  # exact integer ns
        assert _same_bits(got.image, src.image)
        assert _same_bits(got.depth, src.depth)  # NaN and 0 preserved bit for bit
        assert _same_bits(got.intrinsics, src.intrinsics.astype(np.float64))
        expected = np.eye(4)
        expected[:3, :3] = quat_to_matrix(src.pose[3:])
        expected[:3, 3] = src.pose[:3]
        assert _same_bits(got.pose, expected)
    # seeking by frame index gives the same frames
    assert _same_bits(s[5].image, frames[5].image) and s[-1].index == 6
    assert [f.index for f in s.iter_frames(4)] == [4, 5, 6]
    s.close()


def test_pose_matrix_round_trip_and_quaternion_exactness(tmp_path):
    rng = np.random.default_rng(1)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(q)
    m[:3, 3] = [1.5, -2.25, 3.0]
    path = tmp_path / "p.mcap"
    img = np.zeros((2, 2, 3), np.uint8)
    with ms.Recorder(path) as rec:
        rec.add_frame(0, img, pose=m)
        rec.add_frame(1, img, pose=np.array([1.0, 2.0, 3.0, *q]))
    frames = list(ms.open(path))
    np.testing.assert_allclose(frames[0].pose, m, atol=1e-12)
    # the independent decoder sees the 7-vector exactly as given
    with open(path, "rb") as f:
        msgs = [
            d
            for _, ch, _, d in make_reader(
                f, decoder_factories=[Ros2DecoderFactory()]
            ).iter_decoded_messages()
            if ch.topic == profile.TF_TOPIC
        ]
    r = msgs[1].transforms[0].transform.rotation
    assert (r.x, r.y, r.z, r.w) == tuple(q)
    assert msgs[1].transforms[0].header.frame_id == profile.WORLD_FRAME


def test_compressed_images_are_stored_unchanged(tmp_path):
    frames = random_frames(3, h=5, w=7)
    blobs = []
    for f in frames:
        buf = io.BytesIO()
        Image.fromarray(f.image).save(buf, format="PNG", compress_level=1)
        blobs.append(buf.getvalue())
    buf = io.BytesIO()
    Image.fromarray(frames[0].image).save(buf, format="JPEG", quality=80)
    jpeg = buf.getvalue()
    path = tmp_path / "c.mcap"
    with ms.Recorder(path) as rec:
        for f, b in zip(frames, blobs):
            rec.add_frame(f.timestamp_ns, b)
        rec.add_frame(frames[-1].timestamp_ns + 1, jpeg)
    with open(path, "rb") as fh:
        got = [
            (d.format, bytes(d.data))
            for _, _, _, d in make_reader(
                fh, decoder_factories=[Ros2DecoderFactory()]
            ).iter_decoded_messages(topics=[profile.RGB_COMPRESSED_TOPIC])
        ]
    assert got == [("png", b) for b in blobs] + [("jpeg", jpeg)]
    s = ms.open(path)
    for f, g in zip(frames, s):
        assert _same_bits(g.image, f.image)  # PNG is lossless
    assert s[3].image.shape == (5, 7, 3)


def test_our_files_decode_with_mcap_ros2(tmp_path):
    frames = random_frames(3)
    path = tmp_path / "x.mcap"
    _write(path, frames)
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[Ros2DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        by_topic: dict[str, list] = {}
        for _, ch, msg, dec in reader.iter_decoded_messages():
            assert ch.message_encoding == "cdr"
            by_topic.setdefault(ch.topic, []).append((msg.log_time, msg.publish_time, dec))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta[profile.METADATA_NAME]["pose_convention"] == "c2w"
    for i, f in enumerate(frames):
        lt, pt, img = by_topic[profile.RGB_TOPIC][i]
        assert lt == pt == f.timestamp_ns
        assert img.header.stamp.sec * 10**9 + img.header.stamp.nanosec == f.timestamp_ns
        assert (img.encoding, img.height, img.width, img.step) == ("rgb8", 4, 6, 18)
        assert bytes(img.data) == f.image.tobytes()
        dep = by_topic[profile.DEPTH_TOPIC][i][2]
        assert dep.encoding == "32FC1" and bytes(dep.data) == f.depth.astype("<f4").tobytes()
        info = by_topic[profile.CAMERA_INFO_TOPIC][i][2]
        assert list(info.k) == f.intrinsics.ravel().tolist() and (info.width, info.height) == (6, 4)
        tf = by_topic[profile.TF_TOPIC][i][2].transforms[0]
        t = tf.transform.translation
        assert (t.x, t.y, t.z) == tuple(f.pose[:3]) and tf.child_frame_id == profile.CAMERA_FRAME


def test_recorder_is_atomic_and_validates(tmp_path):
    path = tmp_path / "a.mcap"
    with pytest.raises(RuntimeError), ms.Recorder(path) as rec:
        rec.add_frame(0, np.zeros((2, 2, 3), np.uint8))
        raise RuntimeError("boom")
    assert not path.exists() and list(tmp_path.iterdir()) == []
    with ms.Recorder(path) as rec:
        rec.add_frame(10, np.zeros((2, 2, 3), np.uint8))
        with pytest.raises(ValueError, match="not after"):
            rec.add_frame(10, np.zeros((2, 2, 3), np.uint8))
        with pytest.raises(TypeError, match="integer"):
            rec.add_frame(11.5, np.zeros((2, 2, 3), np.uint8))
        with pytest.raises(ValueError, match="uint8"):
            rec.add_frame(12, np.zeros((2, 2), np.uint8))
        with pytest.raises(ValueError, match="non-finite"):
            rec.add_pose(13, np.full((4, 4), np.nan))
    assert len(ms.open(path)) == 1
