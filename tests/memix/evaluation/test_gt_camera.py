"""``memix eval`` scores GT depth in the camera it comes from (the stream's metadata)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from memix.evaluation import scoring
from memix.evaluation.eval_cmd import run_eval

K_COLOUR = np.array([[58.0, 0, 31.5], [0, 58.0, 23.5], [0, 0, 1.0]])
K_DEPTH = np.array([[29.0, 0, 15.25], [0, 29.5, 11.5], [0, 0, 1.0]])


def _stream(path: Path, metadata: dict[str, str], depth_hw=(48, 64)) -> Path:
    from memix_stream import Recorder

    rng = np.random.default_rng(0)
    with Recorder(path, metadata=metadata) as rec:
        for i in range(4):
            pose = np.eye(4)
            pose[:3, 3] = [0.1 * i, 0.02 * i * i, 0.05 * i]
            rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
            depth = np.full(depth_hw, 2.0 + 0.1 * i, np.float32)
            rec.add_frame(i * 33_333_333, rgb, depth=depth, intrinsics=K_COLOUR, pose=pose)
    return path


def _eval(stream: Path, out: Path) -> dict:
    run_eval(
        tasks=("pose", "depth", "recon"),
        policies=["cut3r"],
        streams=[str(stream)],
        frames=(4,),
        out=out,
        threads=1,
        log=lambda _m: None,
    )
    (job,) = sorted((out / "jobs").glob("*/*/n4.json"))
    return json.loads(job.read_text())["metrics"]


def test_unregistered_depth_is_not_scored_and_says_why(tmp_path):
    m = _eval(_stream(tmp_path / "raw.mcap", {"depth_registered": "false"}), tmp_path / "a")
    assert "not registered to the colour image" in m["depth"]["skipped"]
    assert m["recon"]["skipped"] == m["depth"]["skipped"]
    assert "skipped" not in m["pose"]


@pytest.mark.parametrize("with_depth_k", [True, False])
def test_recon_back_projects_depth_with_the_depth_cameras_k(tmp_path, monkeypatch, with_depth_k):
    seen = []
    real = scoring.score_prefix

    def spy(pred, gt, n, tasks, settings):
        seen.append(gt.intrinsics.copy())
        return real(pred, gt, n, tasks, settings)

    monkeypatch.setattr(scoring, "score_prefix", spy)
    meta = {"depth_intrinsics": " ".join(repr(float(v)) for v in K_DEPTH.ravel())}
    path = _stream(tmp_path / "d.mcap", meta if with_depth_k else {}, depth_hw=(24, 32))
    m = _eval(path, tmp_path / "b")
    (k,) = seen
    # without depth_intrinsics: registered depth at half size, the colour K rescaled to it
    half = np.array([[29.0, 0, 15.5], [0, 29.0, 11.5], [0, 0, 1.0]])  # pixel centres at integers
    want = K_DEPTH if with_depth_k else half
    np.testing.assert_allclose(k, np.repeat(want[None], 4, axis=0), atol=1e-12)
    assert "depth" in m and "recon" in m
