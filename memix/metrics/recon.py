"""Multi-view reconstruction metrics: accuracy, completeness, normal consistency.

Conventions (CUT3R-family ``eval/mv_recon``)
--------------------------------------------
* Point clouds are ``[N, 3]`` float arrays in the same (world) frame and unit (m); normals are
  ``[N, 3]`` finite, non-zero vectors, normalised to unit length before use (sign irrelevant).
* **Accuracy**: for every *predicted* point, the distance to its nearest GT point (mean, median).
* **Completeness**: for every *GT* point, the distance to its nearest predicted point
  (mean, median).
* **Normal consistency**: NC1 = |n_gt[nn(pred)] · n_pred| over predicted points, NC2 =
  |n_pred[nn(gt)] · n_gt| over GT points; reported ``nc = (mean NC1 + mean NC2) / 2`` and
  ``nc_median = (median NC1 + median NC2) / 2``.
* Nearest neighbours: :class:`scipy.spatial.cKDTree`. Normals, when not given, are the PCA normal
  of the ``k = 30`` nearest neighbours (Open3D's ``estimate_normals`` default KNN search).
* Optional ICP refinement (:func:`icp_refine`) before the metrics: point-to-point, identity init,
  no scale, correspondence threshold 0.1 m, 30 iterations, relative fitness/RMSE 1e-6, i.e. Open3D's
  ``registration_icp`` defaults. ``backend="open3d"`` needs the ``recon`` extra
  (``pip install 'memix[recon]'``); ``backend="numpy"`` is a dependency-free re-implementation,
  which stops early, keeping the transform found so far, when the correspondences cannot fix a
  rigid motion (fewer than 3, or all on one line).
"""

from __future__ import annotations

import importlib.util
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from memix.metrics.alignment import AlignmentError, umeyama

__all__ = [
    "ReconMetrics",
    "estimate_normals",
    "evaluate_recon",
    "have_open3d",
    "icp_refine",
    "recon_metrics",
]


@dataclass(frozen=True)
class ReconMetrics:
    """Reconstruction errors of one scene (distances in the cloud's unit)."""

    acc: float
    acc_median: float
    comp: float
    comp_median: float
    nc: float
    nc_median: float
    num_pred: int
    num_gt: int

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def have_open3d() -> bool:
    """True if the optional ``open3d`` package (extra ``recon``) is importable."""
    return importlib.util.find_spec("open3d") is not None


def _points(x: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty [N, 3] point array; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf points; mask them out first")
    return arr


def _normals(normals: np.ndarray, points: np.ndarray, name: str) -> np.ndarray:
    """Unit normals for ``points`` from the given ``normals`` (checked, then normalised)."""
    arr = np.asarray(normals, dtype=np.float64)
    if arr.shape != points.shape:
        raise ValueError(
            f"{name} must match their points: got {arr.shape} for points {points.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contain NaN or inf")
    length = np.linalg.norm(arr, axis=1)
    if not np.all(length > 0):
        raise ValueError(
            f"{name}: {int((length <= 0).sum())} normals are zero vectors (first at row "
            f"{int(np.argmax(length <= 0))}); a normal needs a direction"
        )
    return arr / length[:, None]


def estimate_normals(points: np.ndarray, k: int = 30) -> np.ndarray:
    """Unit PCA normals of ``[N, 3]`` points from their ``min(k, N)`` nearest neighbours."""
    pts = _points(points, "points")
    kk = min(k, pts.shape[0])
    if kk < 3:
        raise ValueError(f"estimate_normals: need at least 3 points, got {pts.shape[0]}")
    _, idx = cKDTree(pts).query(pts, k=kk)
    nb = pts[idx]  # [N, k, 3]
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / kk
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    return vecs[:, :, 0]


def recon_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    pred_normals: np.ndarray | None = None,
    gt_normals: np.ndarray | None = None,
) -> ReconMetrics:
    """Accuracy, completeness and normal consistency of ``pred`` against ``gt``.

    Args:
        pred: [N, 3] predicted points; gt: [M, 3] ground-truth points (same frame and unit).
        pred_normals / gt_normals: [N, 3] / [M, 3] normals (finite, non-zero; normalised here);
            estimated by PCA when None.

    Raises:
        ValueError: a cloud is empty, not [N, 3] or not finite; given normals of another shape,
            non-finite or zero; fewer than 3 points where normals must be estimated.
    """
    p = _points(pred, "pred")
    g = _points(gt, "gt")
    n_p = estimate_normals(p) if pred_normals is None else _normals(pred_normals, p, "pred_normals")
    n_g = estimate_normals(g) if gt_normals is None else _normals(gt_normals, g, "gt_normals")
    d_acc, i_acc = cKDTree(g).query(p, k=1)
    d_comp, i_comp = cKDTree(p).query(g, k=1)
    nc1 = np.abs(np.sum(n_g[i_acc] * n_p, axis=-1))
    nc2 = np.abs(np.sum(n_p[i_comp] * n_g, axis=-1))
    return ReconMetrics(
        acc=float(np.mean(d_acc)),
        acc_median=float(np.median(d_acc)),
        comp=float(np.mean(d_comp)),
        comp_median=float(np.median(d_comp)),
        nc=float((np.mean(nc1) + np.mean(nc2)) / 2),
        nc_median=float((np.median(nc1) + np.median(nc2)) / 2),
        num_pred=int(p.shape[0]),
        num_gt=int(g.shape[0]),
    )


def icp_refine(
    pred: np.ndarray,
    gt: np.ndarray,
    *,
    threshold: float = 0.1,
    max_iteration: int = 30,
    relative_fitness: float = 1e-6,
    relative_rmse: float = 1e-6,
    backend: Literal["numpy", "open3d"] = "numpy",
) -> np.ndarray:
    """Rigid point-to-point ICP of ``pred`` onto ``gt``; returns the [4, 4] transform for ``pred``.

    Raises:
        ImportError: ``backend="open3d"`` without the ``recon`` extra installed.
    """
    p = _points(pred, "pred")
    g = _points(gt, "gt")
    if backend == "open3d":
        if not have_open3d():
            raise ImportError(
                "icp_refine(backend='open3d') needs open3d: pip install 'memix[recon]' "
                "(or use backend='numpy')"
            )
        import open3d as o3d

        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(g))
        res = o3d.pipelines.registration.registration_icp(
            src,
            dst,
            threshold,
            np.eye(4),
            o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(
                relative_fitness=relative_fitness,
                relative_rmse=relative_rmse,
                max_iteration=max_iteration,
            ),
        )
        return np.asarray(res.transformation, dtype=np.float64)
    if backend != "numpy":
        raise ValueError(f"icp_refine: unknown backend {backend!r}; valid: numpy, open3d")
    tree = cKDTree(g)
    transform = np.eye(4)
    cur = p.copy()

    def _score(points: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        d, i = tree.query(points, k=1, distance_upper_bound=threshold)
        ok = np.isfinite(d)
        fit = float(ok.mean())
        rmse = float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else 0.0
        return fit, rmse, ok, i

    fitness, rmse, ok, idx = _score(cur)
    for _ in range(max_iteration):
        if ok.sum() < 3:
            break
        try:
            step = umeyama(cur[ok], g[idx[ok]], with_scale=False)
        except AlignmentError:  # collinear correspondences: the rotation about the line is free
            break
        cur = step.apply(cur)
        transform = step.matrix() @ transform
        new_fit, new_rmse, ok, idx = _score(cur)
        # Open3D compares the absolute changes against the "relative_*" criteria.
        converged = (
            abs(new_fit - fitness) < relative_fitness and abs(new_rmse - rmse) < relative_rmse
        )
        fitness, rmse = new_fit, new_rmse
        if converged:
            break
    return transform


def evaluate_recon(
    pred: np.ndarray,
    gt: np.ndarray,
    *,
    icp: Literal["none", "numpy", "open3d"] = "none",
    icp_threshold: float = 0.1,
) -> ReconMetrics:
    """Optionally ICP-refine ``pred`` onto ``gt``, then :func:`recon_metrics` with PCA normals."""
    p = _points(pred, "pred")
    if icp != "none":
        t = icp_refine(p, gt, threshold=icp_threshold, backend=icp)
        p = p @ t[:3, :3].T + t[:3, 3]
    return recon_metrics(p, gt)
