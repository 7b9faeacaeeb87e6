"""Evaluation metrics (numpy/scipy only): pose (ATE/RPE), video depth, reconstruction.

See each module's docstring for the exact conventions:

* :mod:`memix.metrics.alignment`: Umeyama Sim(3)/SE(3).
* :mod:`memix.metrics.pose`: ATE and RPE with evo's definitions.
* :mod:`memix.metrics.depth`: Abs Rel, δ<1.25 and friends with the official alignment modes.
* :mod:`memix.metrics.recon`: accuracy, completeness, normal consistency, optional ICP.
* :mod:`memix.metrics.trajectory_io`: TUM trajectory files.
"""

from memix.metrics.alignment import AlignmentError, Sim3, align_trajectory, umeyama
from memix.metrics.depth import (
    ALIGN_MODES,
    DepthMetrics,
    aggregate,
    align_depth,
    depth_metrics,
    evaluate_depth,
)
from memix.metrics.pose import ErrorStats, PoseMetrics, ate, evaluate_poses, rpe
from memix.metrics.recon import (
    ReconMetrics,
    estimate_normals,
    evaluate_recon,
    icp_refine,
    recon_metrics,
)
from memix.metrics.trajectory_io import read_tum, write_tum

__all__ = [
    "ALIGN_MODES",
    "AlignmentError",
    "DepthMetrics",
    "ErrorStats",
    "PoseMetrics",
    "ReconMetrics",
    "Sim3",
    "aggregate",
    "align_depth",
    "align_trajectory",
    "ate",
    "depth_metrics",
    "estimate_normals",
    "evaluate_depth",
    "evaluate_poses",
    "evaluate_recon",
    "icp_refine",
    "read_tum",
    "recon_metrics",
    "rpe",
    "umeyama",
    "write_tum",
]
