from __future__ import annotations

import argparse

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

import memix_stream as ms
from memix import stream_cli
from memix_stream import synth


@pytest.fixture(scope="session")
def synth_file(tmp_path_factory) -> str:
    """A 12-frame 16x12 synthetic stream (rgb8, depth, intrinsics, poses)."""
    path = str(tmp_path_factory.mktemp("synth") / "s.mcap")
    synth.write(path, 12, width=16, height=12, seed=3)
    return path


def random_frames(n: int, h: int = 4, w: int = 6, seed: int = 0) -> list[ms.Frame]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        depth = rng.uniform(0.1, 9.0, (h, w)).astype(np.float32)
        depth[0, 0] = 0.0
        depth[0, 1] = np.nan
        k = np.array(
            [
                [rng.uniform(100, 600), 0, rng.uniform(1, 5)],
                [0, rng.uniform(100, 600), 2.5],
                [0, 0, 1],
            ]
        )
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pose7 = np.concatenate([rng.normal(size=3) * 3, q])
        t = 1305031102_175304123 + i * 33_333_367 + int(rng.integers(0, 1000))
        out.append(ms.Frame(i, t, rng.integers(0, 256, (h, w, 3), dtype=np.uint8), k, depth, pose7))
    return out


# ---- dataset-layout fixtures for the converter tests (test_converter_layouts*.py)

RED = (255, 0, 0)


def write_rgb(path, w, h, red_at=(0, 0), fill=(40, 80, 120), fmt="PNG"):
    """A w×h RGB image of one colour with a pure-red pixel at ``red_at`` = (row, col)."""
    a = np.empty((h, w, 3), np.uint8)
    a[:] = fill
    r, c = red_at
    if fmt == "JPEG":  # JPEG is lossy: a red 16×16 block keeps its centre pure enough
        a[r : r + 16, c : c + 16] = RED
    else:
        a[r, c] = RED
    Image.fromarray(a).save(path, format=fmt, quality=95)
    return a


def write_depth16(path, arr):
    Image.fromarray(np.asarray(arr, dtype=np.uint16)).save(path)


def depth_map(h, w, unit, metres=1.5, invalid=0):
    """uint16 depth: ``metres`` everywhere, 1 m at (1, 2), ``invalid`` at (0, 0)."""
    d = np.full((h, w), round(metres * unit), np.int64)
    d[1, 2] = unit
    d[0, 0] = invalid
    return d


def rigid_pose(angle_deg=30.0, t=(1.0, -2.0, 0.5)):
    """A non-identity camera-to-world [4, 4]."""
    p = np.eye(4)
    p[:3, :3] = Rotation.from_euler("zyx", [angle_deg, 10, -5], degrees=True).as_matrix()
    p[:3, 3] = t
    return p


def run_cli(argv: list[str]) -> int:
    """``memix <argv>`` through the stream plugin's commands; the exit code."""
    parser = argparse.ArgumentParser(prog="memix")
    stream_cli.add_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def summary_line(log) -> str:
    """The one summary line of a conversion that wrote one stream."""
    (line,) = log.summary()
    return line
