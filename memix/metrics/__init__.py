"""Evaluation metrics (numpy/scipy only): pose (ATE/RPE), video depth, reconstruction; each
name is imported on first access.

See each module's docstring for the exact conventions:

* :mod:`memix.metrics.alignment`: Umeyama Sim(3)/SE(3).
* :mod:`memix.metrics.pose`: ATE and RPE with evo's definitions.
* :mod:`memix.metrics.depth`: Abs Rel, δ<1.25 and friends with the official alignment modes.
* :mod:`memix.metrics.recon`: accuracy, completeness, normal consistency, optional ICP.
* :mod:`memix.metrics.trajectory_io`: TUM trajectory files.
"""

import importlib
from typing import Any

_SOURCES = {
    "alignment": ("AlignmentError", "Sim3", "align_trajectory", "umeyama"),
    "depth": (
        "ALIGN_MODES",
        "DepthMetrics",
        "aggregate",
        "align_depth",
        "depth_metrics",
        "evaluate_depth",
    ),
    "pose": ("ErrorStats", "PoseMetrics", "ate", "evaluate_poses", "rpe"),
    "recon": ("ReconMetrics", "estimate_normals", "evaluate_recon", "icp_refine", "recon_metrics"),
    "trajectory_io": ("read_tum", "write_tum"),
}
"""Module of each public name: imported on first access, so ``memix.metrics.depth`` (numpy
only) loads without scipy, which pose, recon and trajectory_io need (the ``eval`` extra)."""

_MODULE_OF = {name: mod for mod, names in _SOURCES.items() for name in names}


def __getattr__(name: str) -> Any:
    mod = _MODULE_OF.get(name)
    if mod is None:
        raise AttributeError(f"module 'memix.metrics' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"memix.metrics.{mod}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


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
