"""Quaternion conventions of memix_stream.messages against scipy's Rotation: (x, y, z, w) order,
w ≥ 0 canonical form, nearest rotation for a slightly non-orthonormal matrix."""

from __future__ import annotations

import builtins

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from memix_stream.messages import matrix_to_quat, pose_matrix, quat_to_matrix


def test_quarter_turn_about_z_hand_computed():
    s = np.sqrt(0.5)
    want = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(quat_to_matrix((0.0, 0.0, s, s)), want, atol=1e-15)
    np.testing.assert_allclose(matrix_to_quat(want), [0.0, 0.0, s, s], atol=1e-15)


def test_core_quat_to_matrix_agrees_with_scipy():
    rng = np.random.default_rng(3)
    for q in rng.normal(size=(200, 4)):  # not unit: both normalise first
        np.testing.assert_allclose(quat_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-14)


def test_matrix_to_quat_is_canonical_and_inverts_quat_to_matrix():
    rng = np.random.default_rng(4)
    for q in rng.normal(size=(200, 4)):
        unit = q / np.linalg.norm(q)
        got = matrix_to_quat(quat_to_matrix(q))
        assert got[3] >= 0
        assert abs(np.linalg.norm(got) - 1.0) < 1e-15
        np.testing.assert_allclose(got, unit if unit[3] >= 0 else -unit, atol=1e-12)


def test_matrix_to_quat_maps_noisy_matrix_to_nearest_rotation():
    rng = np.random.default_rng(5)
    rot = Rotation.random(random_state=6).as_matrix()
    noisy = rot + rng.normal(0, 1e-4, (3, 3))
    u, _, vt = np.linalg.svd(noisy)  # the nearest rotation (Frobenius): U Vᵀ
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(noisy)), u @ vt, atol=1e-12)


def test_pose_matrix_is_camera_to_world():
    t = pose_matrix((1.0, 2.0, 3.0), (0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)))
    # the camera's x axis (child frame) points along world +y; its origin sits at the translation
    np.testing.assert_allclose(t @ [1.0, 0.0, 0.0, 1.0], [1.0, 3.0, 3.0, 1.0], atol=1e-15)


def test_bad_inputs_are_one_line_errors(monkeypatch):
    with pytest.raises(ValueError, match="has no orientation"):
        quat_to_matrix((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"finite \[3, 3\] matrix, got shape \(2, 2\)"):
        matrix_to_quat(np.eye(2))
    real_import = builtins.__import__

    def no_scipy(name, *args, **kwargs):
        if name.startswith("scipy"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_scipy)
    with pytest.raises(ImportError, match=r"pip install 'memix\[convert\]'"):
        matrix_to_quat(np.eye(3))
