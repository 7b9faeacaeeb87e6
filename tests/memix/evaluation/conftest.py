"""Fixtures: tiny synthetic streams with exact depth, intrinsics and poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

ROOM_LO = np.array([-2.0, -1.5, -2.0])
ROOM_HI = np.array([2.0, 1.5, 4.0])


def render_box_room(
    pose: np.ndarray, k: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """RGB [H, W, 3] uint8 and z-depth [H, W] of a checker-textured box room from a c2w pose."""
    h, w = size
    v, u = np.meshgrid(np.arange(h) + 0.0, np.arange(w) + 0.0, indexing="ij")
    d_cam = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], -1)
    d = d_cam @ pose[:3, :3].T
    c = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = (ROOM_HI - c) / d
        t_lo = (ROOM_LO - c) / d
    t_axis = np.where(d > 0, t_hi, t_lo)
    t_axis = np.where(np.isfinite(t_axis) & (t_axis > 0), t_axis, np.inf)
    axis = np.argmin(t_axis, axis=-1)
    t = np.take_along_axis(t_axis, axis[..., None], -1)[..., 0]
    hit = c + t[..., None] * d
    checker = (np.floor(hit * 2.0).astype(int).sum(-1) % 2).astype(float)
    base = np.array([[200, 80, 60], [60, 180, 90], [70, 90, 210]], dtype=float)[axis]
    rgb = base * (0.55 + 0.45 * checker[..., None])
    return rgb.clip(0, 255).astype(np.uint8), t.astype(np.float32)


def make_stream(path: Path, frames: int, size: tuple[int, int] = (48, 64), seed: int = 0) -> Path:
    """Write a stream of a camera orbiting in the box room (with GT depth, K and poses)."""
    from memix_stream import Recorder

    rng = np.random.default_rng(seed)
    h, w = size
    k = np.array([[0.9 * w, 0, (w - 1) / 2], [0, 0.9 * w, (h - 1) / 2], [0, 0, 1.0]])
    phase = rng.uniform(0, 2 * np.pi)
    with Recorder(path) as rec:
        for i in range(frames):
            a = phase + 0.05 * i
            pose = np.eye(4)
            pose[:3, :3] = Rotation.from_euler("y", 0.4 * np.sin(a)).as_matrix()
            pose[:3, 3] = [0.8 * np.sin(a), 0.1 * np.sin(2 * a), 0.8 * np.cos(a) - 0.3]
            rgb, depth = render_box_room(pose, k, size)
            rec.add_frame(1_000_000_000 + i * 33_333_333, rgb, depth=depth, intrinsics=k, pose=pose)
    return path


def synth_stream(path: Path, frames: int, seed: int = 0) -> Path:
    """``memix stream synth`` (the stream helper's procedural scenes), 64x48."""
    from memix_stream import Recorder
    from memix_stream.synth import generate

    with Recorder(path) as rec:
        for frame in generate(frames, width=64, height=48, seed=seed):
            rec.add(frame)
    return path


@pytest.fixture(scope="session")
def streams(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two short synthetic streams (memix_stream.synth scenes, seeds 0 and 1)."""
    d = tmp_path_factory.mktemp("streams")
    return [
        synth_stream(d / "room_a.mcap", 16, seed=0),
        synth_stream(d / "room_b.mcap", 16, seed=1),
    ]


@pytest.fixture(scope="session")
def box_stream(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A stream of the analytic box room above (independent of memix_stream.synth)."""
    return make_stream(tmp_path_factory.mktemp("box") / "box.mcap", 8)
