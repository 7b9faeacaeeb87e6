"""Synthetic scenes: determinism, exact geometry, revisits, file round trip."""

from __future__ import annotations

import numpy as np

import memix_stream as ms
from memix_stream import synth


def test_deterministic_by_seed_and_varied():
    a = list(synth.generate(5, seed=4))
    b = list(synth.generate(5, seed=4))
    c = list(synth.generate(5, seed=5))
    for x, y in zip(a, b):
        assert x.image.tobytes() == y.image.tobytes() and x.depth.tobytes() == y.depth.tobytes()
        assert x.pose.tobytes() == y.pose.tobytes()
    assert a[0].image.tobytes() != c[0].image.tobytes()
    f = a[0]
    assert f.image.shape == (48, 64, 3) and f.image.dtype == np.uint8
    assert f.depth.dtype == np.float32 and (f.depth > 0).all()
    assert len(np.unique(f.image.reshape(-1, 3), axis=0)) > 50  # textured, not flat colour
    np.testing.assert_allclose(f.pose[:3, :3] @ f.pose[:3, :3].T, np.eye(3), atol=1e-12)
    assert f.timestamp_ns == 0 and a[1].timestamp_ns == 33_333_333


def _world_points(fr):
    h, w = fr.depth.shape
    k = fr.intrinsics
    jj, ii = np.mgrid[0:h, 0:w]
    cam = (
        np.stack([(ii - k[0, 2]) / k[0, 0], (jj - k[1, 2]) / k[1, 1], np.ones((h, w))], -1)
        * fr.depth[..., None]
    )
    return cam.reshape(-1, 3) @ fr.pose[:3, :3].T + fr.pose[:3, 3]


def test_depth_is_exact_geometry_across_views():
    """A point seen in frame 0 is re-rendered from frame 6's camera centre through a one-pixel
    camera aimed at it: its distance is the rendered depth unless something nearer occludes it."""
    frames = list(synth.generate(7, width=32, height=24, seed=2))
    scene = synth.make_scene(2)
    pts = _world_points(frames[0])
    lo, hi = scene.room_lo - 1e-4, scene.room_hi + 1e-4
    assert ((pts >= lo) & (pts <= hi)).all()
    on_wall = (np.abs(pts - scene.room_lo) < 1e-4) | (np.abs(pts - scene.room_hi) < 1e-4)
    assert on_wall.any(axis=1).mean() > 0.2
    c6 = frames[6].pose[:3, 3]
    k1 = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1]])
    visible = 0
    for x in pts[::37]:
        fwd = (x - c6) / np.linalg.norm(x - c6)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        rot = np.stack([right, np.cross(fwd, right), fwd], axis=1)
        from memix_stream.messages import matrix_to_quat

        _, d = synth.render(scene, np.concatenate([c6, matrix_to_quat(rot)]), k1, 1, 1)
        dist = np.linalg.norm(x - c6)
        assert d[0, 0] <= dist * (1 + 1e-5)
        visible += abs(d[0, 0] - dist) < 1e-4 * dist
    assert visible >= 0.5 * len(pts[::37])


def test_revisits_repeat_viewpoints_exactly():
    frames = list(synth.generate(130, width=8, height=6, seed=1, revisits=True))
    period = 60
    assert frames[5].pose.tobytes() == frames[5 + period].pose.tobytes()
    assert frames[5].image.tobytes() == frames[5 + period].image.tobytes()
    plain = list(synth.generate(130, width=8, height=6, seed=1))
    assert plain[5].pose.tobytes() != plain[5 + period].pose.tobytes()


def test_write_round_trips_the_rendered_frames(tmp_path):
    path = tmp_path / "s.mcap"
    assert synth.write(path, 4, width=12, height=9, seed=7) == 4
    s = ms.open(path)
    assert s.metadata["source"] == "synth"
    for want, got in zip(synth.generate(4, width=12, height=9, seed=7), s):
        assert got.timestamp_ns == want.timestamp_ns
        assert (
            got.image.tobytes() == want.image.tobytes()
            and got.depth.tobytes() == want.depth.tobytes()
        )
        assert got.intrinsics.tobytes() == want.intrinsics.tobytes()
        assert got.pose.tobytes() == want.pose.tobytes()  # the exact quaternion is stored
    synth.write(path, 3, width=12, height=9, image_format="png")
    assert ms.open(path).topics.image == "/camera/color/image/compressed"


def test_camera_keeps_clear_of_objects_on_long_trajectories():
    for seed in range(5):
        scene = synth.make_scene(seed)
        assert 4 <= len(scene.boxes) <= 9 and 1 <= len(scene.spheres) <= 3
        for revisits in (False, True):
            p = np.array(list(synth.trajectory(scene, 900, revisits=revisits, seed=seed)))[:, :3]
            assert ((p > scene.room_lo + 0.2) & (p < scene.room_hi - 0.2)).all()
            for c, hs, yaw in scene.boxes:
                q = p - c
                lx = np.cos(yaw) * q[:, 0] + np.sin(yaw) * q[:, 1]
                ly = -np.sin(yaw) * q[:, 0] + np.cos(yaw) * q[:, 1]
                out = np.maximum(np.abs(np.stack([lx, ly, q[:, 2]], 1)) - hs, 0.0)
                assert np.linalg.norm(out, axis=1).min() >= 0.3
            for c, r in scene.spheres:
                assert (np.linalg.norm(p - c, axis=1) - r).min() >= 0.3
