from __future__ import annotations

import numpy as np
import pytest

import memix_stream as ms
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
