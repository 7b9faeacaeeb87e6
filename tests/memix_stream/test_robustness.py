"""Damaged files (truncation, flipped bytes, garbage), missing topics, the real files in shared/."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import memix_stream as ms
from memix_stream.mcap_io import McapFile

from .conftest import random_frames

SHARED = Path(__file__).resolve().parents[1] / "data" / "mcap"  # real rosbag2 files, README there


def _write(path, n=8, **kw):
    frames = random_frames(n, h=8, w=10, seed=5)
    with ms.Recorder(path, chunk_size=600, **kw) as rec:
        for f in frames:
            rec.add_frame(
                f.timestamp_ns, f.image, depth=f.depth, intrinsics=f.intrinsics, pose=f.pose
            )
    return frames


def _read_all(path):
    """Frames read before an error, and the error (None if none)."""
    got = []
    try:
        with ms.open(path) as s:
            for fr in s:
                got.append(fr)
    except ms.StreamError as exc:
        return got, exc
    return got, None


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_truncated_mid_chunk_keeps_earlier_frames(tmp_path, compression):
    src = tmp_path / "full.mcap"
    frames = _write(src, compression=compression)
    data = src.read_bytes()
    with McapFile(src) as mf:
        chunks = mf.index.chunks
    cut_chunk = chunks[len(chunks) // 2]
    cut = cut_chunk.data_offset + cut_chunk.compressed_size // 2
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[:cut])
    got, err = _read_all(bad)
    assert isinstance(err, ms.StreamCorruptError)
    assert (
        str(bad) in str(err) and f"byte {cut_chunk.offset}" in str(err) and "truncated" in str(err)
    )
    assert err.position == cut_chunk.offset and err.frame == len(got)
    assert 0 < len(got) < len(frames)
    for a, b in zip(got, frames):
        assert a.image.tobytes() == b.image.tobytes() and a.depth.tobytes() == b.depth.tobytes()
    # on_damage="stop" just ends the iteration
    assert len(list(ms.open(bad, on_damage="stop"))) == len(got)


def test_flipped_byte_in_chunk_names_file_position_and_frame(tmp_path):
    src = tmp_path / "full.mcap"
    frames = _write(src, compression="none")
    with McapFile(src) as mf:
        c = mf.index.chunks[-2]
    data = bytearray(src.read_bytes())
    data[c.data_offset + c.compressed_size // 2] ^= 0x40
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(data))
    got, err = _read_all(bad)
    assert isinstance(err, ms.StreamCorruptError)
    assert str(bad) in str(err) and f"byte {c.offset}" in str(err) and "CRC" in str(err)
    assert f"frame {len(got)}" in str(err)
    for a, b in zip(got, frames):
        assert a.image.tobytes() == b.image.tobytes()


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_random_damage_never_crashes_and_never_returns_wrong_frames(tmp_path, compression):
    src = tmp_path / "full.mcap"
    frames = _write(src, n=6, compression=compression)
    data = src.read_bytes()
    rng = np.random.default_rng(7)
    bad = tmp_path / "bad.mcap"
    cases = [data[: int(c)] for c in rng.integers(0, len(data), 25)]
    for pos in rng.integers(8, len(data), 40):
        b = bytearray(data)
        b[int(pos)] ^= 1 << int(rng.integers(0, 8))
        cases.append(bytes(b))
    for case in cases:
        bad.write_bytes(case)
        got, err = _read_all(bad)  # anything but a StreamError escapes and fails the test
        if err is not None:
            assert str(bad) in str(err)
        for fr in got:
            src_fr = frames[fr.index]
            assert fr.timestamp_ns == src_fr.timestamp_ns
            assert fr.image.tobytes() == src_fr.image.tobytes()
            if fr.depth is not None:
                assert fr.depth.tobytes() == src_fr.depth.tobytes()


def test_not_mcap_and_empty(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"")
    with pytest.raises(ms.StreamFormatError, match="not an MCAP file"):
        ms.open(p)
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 100)
    with pytest.raises(ms.StreamFormatError, match=str(p)):
        ms.open(p)
    with pytest.raises(ms.StreamFormatError, match="cannot open"):
        ms.open(tmp_path / "missing.mcap")


def test_missing_topic_lists_topics_present(tmp_path):
    src = tmp_path / "f.mcap"
    _write(src, n=2)
    with pytest.raises(ms.TopicNotFoundError) as ei:
        ms.open(src, image_topic="/nope")
    msg = str(ei.value)
    assert (
        "/nope" in msg
        and "/camera/color/image" in msg
        and "/tf [tf2_msgs/msg/TFMessage, cdr] 2 messages" in msg
    )
    with pytest.raises(ms.TopicNotFoundError, match="not a depth type"):
        ms.open(src, depth_topic="/tf")
    s = ms.open(src, depth_topic="", pose_topic="")
    assert s[0].depth is None and s[0].pose is None and s.topics.depth is None


@pytest.mark.parametrize(
    "name,expected",
    [
        (
            "test_bag_for_seek_0.mcap",
            ["topic1 [test_msgs/BasicTypes, cdr] 5 messages", "no image topic"],
        ),
        (
            "cdr_test_0.mcap",
            ["/test_topic [test_msgs/msg/BasicTypes, cdr] 3", "/array_topic", "no image topic"],
        ),
        ("talker.mcap", ["/topic [std_msgs/msg/String, cdr] 10", "/rosout", "no image topic"]),
        ("only_services.mcap", ["example_interfaces/srv/AddTwoInts_Event", "no image topic"]),
    ],
)
def test_real_rosbag2_files_open_and_report_no_image_topic(name, expected):
    path = SHARED / name
    with McapFile(path) as mf:  # the container itself opens and indexes fine
        assert mf.index.damage is None and mf.index.profile == "ros2" and mf.index.messages
    with pytest.raises(ms.TopicNotFoundError) as ei:
        ms.open(path)
    for text in expected:
        assert text in str(ei.value)
    assert str(path) in str(ei.value)


def test_real_file_with_wrong_message_encoding():
    path = SHARED / "wrong_rmw_test_0.mcap"
    with pytest.raises(ms.UnsupportedEncodingError, match="unsupported message encoding") as ei:
        ms.open(path)
    assert "'wrong_format'" in str(ei.value) and "/test_topic" in str(ei.value)


def test_real_files_scan_and_summary_agree():
    """Index each real file from its summary and by a linear scan; both list the same messages."""
    from memix_stream.mcap_index import _scan
    from memix_stream.mcap_records import McapIndex

    files = sorted(SHARED.glob("*.mcap"))
    assert len(files) == 5, f"{SHARED}: expected the five rosbag2 files"
    for p in files:
        with McapFile(p) as mf, open(p, "rb") as f:
            scanned = McapIndex(path=str(p), size=mf.index.size)
            f.seek(8)
            hdr_len = int.from_bytes(f.read(9)[1:], "little")
            _scan(f, scanned, 8 + 9 + hdr_len)
            assert scanned.damage is None
            assert {c: r.log_time.tolist() for c, r in scanned.messages.items()} == {
                c: r.log_time.tolist() for c, r in mf.index.messages.items()
            }


@pytest.mark.parametrize("compression", ["zstd", "none", "lz4"])
def test_cut_inside_the_only_chunk_salvages_complete_messages(tmp_path, compression):
    """A recording that died mid-chunk (no chunk end, no index, no summary) keeps the frames
    whose messages were fully written."""
    frames = random_frames(40, h=48, w=64, seed=2)
    src = tmp_path / "one_chunk.mcap"
    with ms.Recorder(src, chunk_size=64 << 20, compression=compression) as rec:
        for f in frames:
            rec.add_frame(f.timestamp_ns, f.image, depth=f.depth, pose=f.pose)
    data = src.read_bytes()
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[: int(len(data) * 0.6)])
    got, err = _read_all(bad)
    assert isinstance(err, ms.StreamCorruptError) and "truncated" in str(err)
    assert len(got) >= 10
    for a in got:
        b = frames[a.index]
        assert a.image.tobytes() == b.image.tobytes() and a.depth.tobytes() == b.depth.tobytes()


def test_damage_beyond_the_requested_frames_is_not_an_error(tmp_path):
    src = tmp_path / "full.mcap"
    frames = _write(src, compression="none")
    data = src.read_bytes()
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[: int(len(data) * 0.7)])
    n_ok = len(list(ms.open(bad, on_damage="stop")))
    assert n_ok >= 3
    got = list(ms.open(bad, max_frames=2))  # never reaches the damage: no error
    assert [g.timestamp_ns for g in got] == [f.timestamp_ns for f in frames[:2]]
    with pytest.raises(ms.StreamCorruptError):
        list(ms.open(bad, max_frames=len(frames)))
