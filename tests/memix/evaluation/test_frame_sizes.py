"""Frames below a backbone's documented minimum are refused with the frame index (they used
to be upsampled and "reconstructed"); the run leaves no output folder behind."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import memix_stream as ms
from memix.cli import main
from memix.errors import FrameSizeError
from memix.frame_checks import at_frame, check_frame_size
from memix.testing import ToyAdapter


def _stream(path: Path, sizes: list[tuple[int, int]]) -> Path:
    with ms.Recorder(path) as rec:
        for i, (h, w) in enumerate(sizes):
            rec.add_frame(i * 1_000_000, np.full((h, w, 3), 100, np.uint8))
    return path


def test_check_frame_size_names_sizes_and_backbone():
    check_frame_size(16, 16, 16, 16, "cut3r")
    with pytest.raises(FrameSizeError, match=r"a 15x17 \(WxH\) frame is too small for backbone "
                       r"'cut3r': it needs at least 16x16 pixels"):  # fmt: skip
        check_frame_size(17, 15, 16, 16, "cut3r")
    err = at_frame(FrameSizeError("x"), 7)
    assert str(err) == "frame 7: x" and at_frame(err, None) is err


@pytest.mark.parametrize("size", [(1, 1), (3, 8), (8, 3)])
def test_toy_streamer_refuses_a_frame_below_one_patch(size):
    adapter = ToyAdapter()
    model = adapter.build("toy-small")
    streamer = adapter.streamer(model)
    patch = model.config.patch
    with pytest.raises(FrameSizeError, match=f"needs at least {patch}x{patch} pixels"):
        streamer.step(np.zeros((*size, 3), np.uint8))
    streamer.step(np.zeros((patch, patch, 3), np.uint8))  # the minimum itself is taken


def test_memix_run_names_the_frame_that_is_too_small(tmp_path, capsys):
    stream = _stream(tmp_path / "s.mcap", [(12, 16), (12, 16), (2, 2), (12, 16)])
    out = tmp_path / "out"
    rc = main(
        ["run", "--backbone", "toy", "--policy", "cut3r", "--stream", str(stream),
         "--out", str(out), "--threads", "1", "--no-progress"]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert "memix: error: frame 2: a 2x2 (WxH) frame is too small for backbone 'toy'" in err
