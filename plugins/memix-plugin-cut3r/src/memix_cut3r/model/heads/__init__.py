"""Prediction heads of CUT3R: linear (224 checkpoint) and DPT (512 checkpoint)."""

from .dpt import DPTPts3dPose
from .linear import LinearPts3dPose

__all__ = ["DPTPts3dPose", "LinearPts3dPose"]
