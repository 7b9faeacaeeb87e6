"""Camera-pose metrics: ATE and RPE, with evo's exact definitions.

Conventions
-----------
* Trajectories are ``[N, 4, 4]`` **camera-to-world** matrices (float64), reference and estimate
  with the same N and already associated frame by frame.
* **ATE** (absolute trajectory error) = evo ``ape(traj_ref, traj_est, PoseRelation.translation_part,
  align=True, correct_scale=True)``: the estimate is Umeyama-Sim(3)-aligned to the reference on the
  camera positions, and the error of frame i is ``‖p̂_i − p_i‖`` in the reference's unit (m).
* **RPE** (relative pose error) = evo ``rpe(..., delta=1, delta_unit=frames, all_pairs=True,
  align=True, correct_scale=True)``: after the same Sim(3) alignment, for every pair ``(i, i+Δ)``
  ``E_i = (Q_i⁻¹ Q_{i+Δ})⁻¹ (P_i⁻¹ P_{i+Δ})`` (Q reference, P estimate). RPE-trans is ``‖t(E_i)‖``
  (m); RPE-rot is the angle of ``R(E_i)`` in **degrees** (norm of its rotation vector, as evo).
* Each metric returns :class:`ErrorStats` (rmse, mean, median, std, min, max, sse over the per-frame
  or per-pair errors). The papers report ``rmse``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from memix.metrics.alignment import AlignmentError, Sim3, _check_poses, align_trajectory

__all__ = ["ErrorStats", "PoseMetrics", "ate", "evaluate_poses", "rpe"]


@dataclass(frozen=True)
class ErrorStats:
    """Summary statistics of a vector of non-negative errors (evo's ``Result.stats`` keys)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    count: int

    @classmethod
    def of(cls, errors: np.ndarray) -> ErrorStats:
        """Statistics of a 1-D error array (population std, as numpy/evo)."""
        e = np.asarray(errors, dtype=np.float64)
        if e.ndim != 1 or e.size == 0:
            raise ValueError(
                f"ErrorStats.of: need a non-empty 1-D error array, got shape {e.shape}"
            )
        sq = np.power(e, 2)
        return cls(
            rmse=float(np.sqrt(np.mean(sq))),
            mean=float(np.mean(e)),
            median=float(np.median(e)),
            std=float(np.std(e)),
            min=float(np.min(e)),
            max=float(np.max(e)),
            sse=float(np.sum(sq)),
            count=int(e.size),
        )

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class PoseMetrics:
    """ATE and RPE of one sequence (RMSE values) plus the alignment used."""

    ate: float
    rpe_trans: float
    rpe_rot_deg: float
    scale: float
    num_frames: int

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def _prepare(
    est_poses: np.ndarray, ref_poses: np.ndarray, align: bool, with_scale: bool
) -> tuple[np.ndarray, np.ndarray, Sim3]:
    est = _check_poses(est_poses, "est_poses")
    ref = _check_poses(ref_poses, "ref_poses")
    if est.shape[0] != ref.shape[0]:
        raise AlignmentError(
            f"{est.shape[0]} estimated poses vs {ref.shape[0]} reference poses: "
            "associate them first"
        )
    if est.shape[0] == 0:
        raise AlignmentError("est_poses and ref_poses hold no poses")
    if align:
        est, transform = align_trajectory(est, ref, with_scale=with_scale)
    else:
        transform = Sim3(np.eye(3), np.zeros(3), 1.0)
    return est, ref, transform


def ate(
    est_poses: np.ndarray,
    ref_poses: np.ndarray,
    *,
    align: bool = True,
    with_scale: bool = True,
) -> ErrorStats:
    """Absolute trajectory error of the camera positions (see module docstring).

    Args:
        est_poses: [N, 4, 4] estimated camera-to-world poses.
        ref_poses: [N, 4, 4] reference camera-to-world poses.
        align: Umeyama-align the estimate to the reference first (evo ``align``).
        with_scale: include the scale in the alignment (evo ``correct_scale``; Sim(3)).

    Raises:
        AlignmentError: a malformed or non-rigid pose (named), different counts, no poses, or,
            with ``align``, positions that cannot be aligned (fewer than 3, or a trajectory whose
            positions coincide or lie on one line, named; evo refuses these too).
    """
    est, ref, _ = _prepare(est_poses, ref_poses, align, with_scale)
    errors = np.linalg.norm(est[:, :3, 3] - ref[:, :3, 3], axis=1)
    return ErrorStats.of(errors)


def _inv_se3(p: np.ndarray) -> np.ndarray:
    """Inverse of [..., 4, 4] rigid transforms, as evo's ``se3_inverse`` (Rᵀ, −Rᵀt)."""
    out = np.zeros_like(p)
    r_t = np.swapaxes(p[..., :3, :3], -1, -2)
    out[..., :3, :3] = r_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", r_t, p[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def relative_errors(
    est_poses: np.ndarray,
    ref_poses: np.ndarray,
    *,
    delta: int = 1,
    align: bool = True,
    with_scale: bool = True,
) -> np.ndarray:
    """Per-pair RPE error matrices ``E_i`` for pairs ``(i, i+delta)``, shape [N − delta, 4, 4].

    Raises:
        ValueError: ``delta`` is not an integer ≥ 1, or there are ≤ ``delta`` poses.
        AlignmentError: as :func:`ate`.
    """
    if isinstance(delta, (bool, np.bool_)) or not isinstance(delta, (int, np.integer)):
        raise ValueError(f"rpe: delta must be an integer number of frames ≥ 1, got {delta!r}")
    if delta < 1:
        raise ValueError(f"rpe: delta must be ≥ 1 frame, got {delta}")
    delta = int(delta)
    est, ref, _ = _prepare(est_poses, ref_poses, align, with_scale)
    n = est.shape[0]
    if n <= delta:
        raise ValueError(f"rpe: need more than delta={delta} poses, got {n}")
    q_rel = _inv_se3(ref[:-delta]) @ ref[delta:]
    p_rel = _inv_se3(est[:-delta]) @ est[delta:]
    return _inv_se3(q_rel) @ p_rel


def rpe(
    est_poses: np.ndarray,
    ref_poses: np.ndarray,
    *,
    delta: int = 1,
    align: bool = True,
    with_scale: bool = True,
) -> tuple[ErrorStats, ErrorStats]:
    """Relative pose error over frame pairs ``(i, i + delta)``.

    Returns:
        ``(translation stats in the reference unit, rotation stats in degrees)``.
    """
    err = relative_errors(est_poses, ref_poses, delta=delta, align=align, with_scale=with_scale)
    trans = np.linalg.norm(err[:, :3, 3], axis=1)
    rot = np.rad2deg(np.linalg.norm(Rotation.from_matrix(err[:, :3, :3]).as_rotvec(), axis=1))
    return ErrorStats.of(trans), ErrorStats.of(np.abs(rot))


def evaluate_poses(est_poses: np.ndarray, ref_poses: np.ndarray) -> PoseMetrics:
    """The papers' pose numbers for one sequence: ATE, RPE-trans, RPE-rot (RMSE, Sim(3), Δ = 1)."""
    est, ref, transform = _prepare(est_poses, ref_poses, True, True)
    errors = np.linalg.norm(est[:, :3, 3] - ref[:, :3, 3], axis=1)
    if est.shape[0] >= 2:
        r_t, r_r = rpe(est, ref, delta=1, align=False)
        rpe_t, rpe_r = r_t.rmse, r_r.rmse
    else:  # pragma: no cover - alignment already needs ≥ 3 poses
        rpe_t = rpe_r = float("nan")
    return PoseMetrics(
        ate=ErrorStats.of(errors).rmse,
        rpe_trans=rpe_t,
        rpe_rot_deg=rpe_r,
        scale=transform.scale,
        num_frames=int(est.shape[0]),
    )
