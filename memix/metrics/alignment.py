"""Trajectory alignment: Umeyama least-squares Sim(3) / SE(3).

Conventions
-----------
* Points are ``[N, 3]`` arrays (one point per row), float64.
* :func:`umeyama` returns ``(R, t, s)`` minimising ``Σ ‖y_i − (s·R·x_i + t)‖²`` (Umeyama 1991),
  i.e. the transform that maps the *source* ``x`` (estimate) onto the *target* ``y`` (reference).
  With ``with_scale=False`` the scale is fixed to 1 (SE(3) alignment).
* This is the same estimator, with the same reflection handling and the same degeneracy test, as
  ``evo.core.geometry.umeyama_alignment`` (evo passes ``3×N`` arrays; we take ``N×3``).
* Poses are ``[N, 4, 4]`` camera-to-world matrices. Aligning a trajectory by ``(R, t, s)``
  maps each pose ``P = [Rp | p]`` to ``[R·Rp | s·R·p + t]`` (scale the positions, then
  left-multiply by the rigid part), which is what ``evo``'s ``PosePath3D.align`` does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from memix.errors import MemixError

__all__ = [
    "RIGID_RULE",
    "RIGID_TOL",
    "AlignmentError",
    "Sim3",
    "align_trajectory",
    "non_rigid_poses",
    "umeyama",
]


class AlignmentError(MemixError, ValueError):
    """The point sets are degenerate (e.g. all points on a line) or have mismatched shapes."""


@dataclass(frozen=True)
class Sim3:
    """A similarity transform ``x ↦ s·R·x + t``.

    Attributes:
        rotation: [3, 3] float64 rotation matrix (det = +1).
        translation: [3] float64 translation.
        scale: positive scale factor (1.0 for SE(3)).
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform ``[..., 3]`` points."""
        pts = np.asarray(points, dtype=np.float64)
        return self.scale * pts @ self.rotation.T + self.translation

    def apply_poses(self, poses: np.ndarray) -> np.ndarray:
        """Transform ``[N, 4, 4]`` camera-to-world poses (see module docstring)."""
        poses = np.asarray(poses, dtype=np.float64)
        out = poses.copy()
        out[:, :3, :3] = self.rotation @ poses[:, :3, :3]
        out[:, :3, 3] = self.apply(poses[:, :3, 3])
        return out

    def matrix(self) -> np.ndarray:
        """The [4, 4] homogeneous matrix ``[[s·R, t], [0, 1]]``."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.translation
        return m

    def inverse(self) -> Sim3:
        """The inverse transform ``y ↦ R^T (y − t) / s``."""
        r_inv = self.rotation.T
        return Sim3(r_inv, -(r_inv @ self.translation) / self.scale, 1.0 / self.scale)


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = True) -> Sim3:
    """Least-squares similarity (or rigid) transform mapping ``source`` onto ``target``.

    Args:
        source: [N, 3] points x_i (e.g. estimated positions).
        target: [N, 3] points y_i (e.g. reference positions), same N.
        with_scale: estimate the scale (Sim(3)); otherwise scale = 1 (SE(3)).

    Returns:
        The :class:`Sim3` ``(R, t, s)`` minimising ``Σ ‖y_i − (s R x_i + t)‖²``.

    Raises:
        AlignmentError: on shape mismatch, fewer than 3 points (two points always lie on a
            line), or a degenerate covariance (rank < 2), exactly when evo raises
            ``GeometryException``.
    """
    x = np.asarray(source, dtype=np.float64)
    y = np.asarray(target, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or x.shape != y.shape:
        raise AlignmentError(
            f"umeyama: source and target must both be [N, 3]; got {x.shape} and {y.shape}"
        )
    n, m = x.shape
    if n < 3:
        raise AlignmentError(
            f"umeyama: need at least 3 points not on one line, got {n} "
            "(the covariance of 2 points has rank ≤ 1)"
        )
    mean_x = x.mean(axis=0)
    mean_y = y.mean(axis=0)
    xc = x - mean_x
    yc = y - mean_y
    sigma_x = float(np.linalg.norm(xc) ** 2) / n
    cov_xy = (yc.T @ xc) / n  # [m, m] = 1/n Σ (y_i − ȳ)(x_i − x̄)ᵀ
    u, d, vt = np.linalg.svd(cov_xy)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise AlignmentError(
            "umeyama: degenerate point sets (covariance rank < 2: "
            "all points coincide or are collinear)"
        )
    s_mat = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s_mat[m - 1, m - 1] = -1.0
    rotation = u @ s_mat @ vt
    scale = float(np.trace(np.diag(d) @ s_mat) / sigma_x) if with_scale else 1.0
    translation = mean_y - scale * (rotation @ mean_x)
    return Sim3(rotation, translation, scale)


def align_trajectory(
    est_poses: np.ndarray, ref_poses: np.ndarray, with_scale: bool = True
) -> tuple[np.ndarray, Sim3]:
    """Align estimated camera-to-world poses onto reference poses by their positions.

    Args:
        est_poses: [N, 4, 4] estimated camera-to-world poses.
        ref_poses: [N, 4, 4] reference camera-to-world poses.
        with_scale: Sim(3) (True) or SE(3) (False) alignment.

    Returns:
        ``(aligned_est_poses [N, 4, 4], transform)``.

    Raises:
        AlignmentError: a pose is malformed, the counts differ, or (exactly when :func:`umeyama`
            refuses) the positions cannot be aligned; the message then says which trajectory's
            camera positions coincide (a static camera) or lie on one line, fewer than 3 poses,
            or, if neither is, that the two sets of positions are uncorrelated.
    """
    est = _check_poses(est_poses, "est_poses")
    ref = _check_poses(ref_poses, "ref_poses")
    if est.shape != ref.shape:
        raise AlignmentError(
            f"align_trajectory: {est.shape[0]} estimated poses vs {ref.shape[0]} reference poses"
        )
    kind = "Sim(3)" if with_scale else "SE(3)"
    n = est.shape[0]
    if n < 3:
        raise AlignmentError(
            f"{kind} alignment needs at least 3 poses whose positions are not on one line, got "
            f"{n} (evo refuses too)"
        )
    try:
        transform = umeyama(est[:, :3, 3], ref[:, :3, 3], with_scale=with_scale)
    except AlignmentError:
        why = [
            f"{name}: the {n} camera positions {shape}"
            for name, pos in (("ref_poses", ref[:, :3, 3]), ("est_poses", est[:, :3, 3]))
            if (shape := _spread(pos))
        ] or ["the estimated and reference camera positions are uncorrelated"]
        raise AlignmentError(
            f"{'; '.join(why)}: no {kind} alignment (the position covariance has rank < 2; "
            "evo refuses too)"
        ) from None
    return transform.apply_poses(est), transform


def _spread(points: np.ndarray) -> str:
    """``"coincide (a static camera)"`` / ``"lie on one line"`` for degenerate [N, 3] points,
    else ``""`` (tolerances relative to the points' magnitude and spread; wording only)."""
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] <= 1e-12 * max(float(np.abs(points).max()), 1e-300) * np.sqrt(len(points)):
        return "coincide (a static camera)"
    if sv[1] <= 1e-9 * sv[0]:
        return "lie on one line"
    return ""


def _check_poses(poses: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise AlignmentError(f"{name} must be [N, 4, 4] camera-to-world matrices; got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr).all(axis=(1, 2)))[0, 0])
        raise AlignmentError(f"{name}: pose {bad} contains NaN or inf")
    bad_rows = non_rigid_poses(arr)
    if bad_rows.size:
        i = int(bad_rows[0])
        raise AlignmentError(
            f"{name}: pose {i} is not a rigid camera-to-world matrix ({RIGID_RULE}); got "
            f"{np.array2string(arr[i], precision=4, separator=', ')}"
        )
    return arr


RIGID_TOL = 1e-3
"""Largest |RᵀR − I| entry accepted for a pose's rotation block (float32 round-off is ~1e-6)."""

RIGID_RULE = (
    f"its rotation block must be orthonormal with det +1 within {RIGID_TOL:g}, its last row 0 0 0 1"
)
"""What :func:`non_rigid_poses` checks, worded for error messages."""


def non_rigid_poses(poses: np.ndarray) -> np.ndarray:
    """Indices (ascending, int64) of the poses in finite ``[N, 4, 4]`` ``poses`` that are not
    rigid camera-to-world matrices: rotation block not orthonormal within :data:`RIGID_TOL`
    (scaled or sheared), det ≤ 0 (mirrored), or last row not ``0 0 0 1`` within 1e-6."""
    arr = np.asarray(poses, dtype=np.float64)
    rot = arr[:, :3, :3]
    ortho = np.abs(np.swapaxes(rot, 1, 2) @ rot - np.eye(3)).max(axis=(1, 2), initial=0.0)
    bottom = np.abs(arr[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1, initial=0.0)
    return np.flatnonzero((ortho > RIGID_TOL) | (np.linalg.det(rot) <= 0) | (bottom > 1e-6))
