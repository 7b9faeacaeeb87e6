"""Edges of the stream library: duplicate timestamps, damaged chunks behind a readable first
frame, and `memix stream info` into a closed pipe."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import memix_stream as ms
from memix_stream import synth
from memix_stream.info import describe


def _write_with_duplicates(path, stamps_ms, monkeypatch):
    # the Recorder refuses repeated stamps; foreign writers do not, so switch its check off
    monkeypatch.setattr(ms.Recorder, "_ordered", lambda self, topic, t: None)
    with ms.Recorder(path) as rec:
        for i, t in enumerate(stamps_ms):
            pose = np.eye(4)
            pose[0, 3] = i
            rec.add_frame(t * 1_000_000, np.full((4, 6, 3), i, np.uint8), pose=pose)
    monkeypatch.undo()


def test_duplicate_timestamps_keep_the_first_frame_and_warn(tmp_path, monkeypatch):
    """They used to pass through into a trajectory with repeated stamps."""
    path = tmp_path / "dup.mcap"
    _write_with_duplicates(path, [0, 10, 10, 20, 20, 20, 30], monkeypatch)
    with pytest.warns(ms.StreamWarning, match=r"3 image message\(s\) repeat .*10000000 ns"):
        s = ms.open(path)
    with s:
        assert len(s) == 4 and s.duplicates_dropped == 3
        assert s.timestamps.tolist() == [0, 10_000_000, 20_000_000, 30_000_000]
        assert [int(f.image[0, 0, 0]) for f in s] == [0, 1, 3, 6]  # first of each stamp
        assert len(np.unique(s.timestamps)) == len(s)
    with pytest.warns(ms.StreamWarning):
        d = describe(path)
    assert d["stream"]["frames"] == 4 and d["stream"]["duplicate_timestamps_dropped"] == 3


def test_a_clean_stream_has_no_duplicates(tmp_path, recwarn):
    path = tmp_path / "s.mcap"
    synth.write(path, 3, width=16, height=12)
    with ms.open(path) as s:
        assert s.duplicates_dropped == 0
    assert not [w for w in recwarn if issubclass(w.category, ms.StreamWarning)]


@pytest.fixture
def damaged_late_chunk(tmp_path):
    """8 frames in several chunks; one byte flipped inside the last chunk's data, so the index
    and the first frame read fine."""
    path = tmp_path / "s.mcap"
    frames = list(synth.generate(8, width=64, height=48, seed=1))
    with ms.Recorder(path, chunk_size=20_000) as rec:
        for f in frames:
            rec.add_frame(f.timestamp_ns, f.image, depth=f.depth, intrinsics=f.intrinsics)
    from memix_stream.mcap_io import McapFile

    with McapFile(path) as mf:
        last = mf.index.chunks[-1]
        n_chunks = len(mf.index.chunks)
    assert n_chunks > 2
    data = bytearray(path.read_bytes())
    data[last.data_offset + last.compressed_size // 2] ^= 0x5A
    path.write_bytes(bytes(data))
    return path, n_chunks


def _memix(*args):
    return subprocess.run(
        [sys.executable, "-m", "memix", *args], capture_output=True, text=True, timeout=120
    )


def test_info_checks_chunk_crcs_by_default(damaged_late_chunk):
    """`memix stream info` said '8 frames' and exit 0 on a file with a corrupted chunk."""
    path, n_chunks = damaged_late_chunk
    proc = _memix("stream", "info", str(path), "--json")
    assert proc.returncode == 1, proc.stderr
    check = json.loads(proc.stdout)["check"]
    assert check["chunks_checked"] == n_chunks and not check["ok"]
    (bad,) = check["damaged_chunks"]
    assert bad["chunk"] == n_chunks - 1 and str(path) in bad["reason"]
    assert check["messages_in_damaged_chunks"]["/camera/color/image"] >= 1
    text = _memix("stream", "info", str(path))
    assert text.returncode == 1 and "DAMAGED CHUNKS: 1 of" in text.stdout
    quick = _memix("stream", "info", str(path), "--no-check", "--json")
    assert quick.returncode == 0 and json.loads(quick.stdout)["check"] is None


def test_info_on_a_sound_file_says_the_chunks_are_ok(tmp_path):
    path = tmp_path / "s.mcap"
    synth.write(path, 4, width=16, height=12)
    proc = _memix("stream", "info", str(path))
    assert proc.returncode == 0 and "all CRCs ok" in proc.stdout


def test_a_closed_pipe_ends_the_cli_quietly(tmp_path):
    """`memix stream info --json | head` ended with a BrokenPipeError traceback."""
    path = tmp_path / "s.mcap"
    synth.write(path, 3, width=16, height=12)
    proc = subprocess.Popen(
        [sys.executable, "-m", "memix", "stream", "info", str(path), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader is gone before anything is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141
    assert err == ""
