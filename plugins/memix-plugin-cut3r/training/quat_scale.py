"""Undo the scale trap of the pose head's quaternion output (issue #28).

The pose head's raw 7-vector is (t, q), and only q / ‖q‖ is used
(``objective.postprocess_pose``). Such a scale-invariant output has a gradient that shrinks
as 1/‖q‖, and gradient steps, being orthogonal to q, only lengthen it. In
``cut3r-synth-tiny`` the raw q is about (26, 0.01, 0.01, 0.01): a 5° rotation needs its
x, y, z outputs to move 26 times further than at unit norm, and the network has learnt no
rotation at all (it predicts under 0.5° where the camera turns by 120°, so its poses track
nothing but a forward drift).

:func:`rescale_quaternion_output` divides the quaternion rows of the head's last layer by
a factor, and :func:`hold_quaternion_block_norm` keeps their norm fixed from step to step.
The normalised quaternion, and so every output of the network, is unchanged up to
rounding; only the step size of the rotation is restored. It is an optimisation
reparametrisation, not an architecture change: the file format and the plugin's model are
untouched.
"""

from __future__ import annotations

import torch
from rollout import rollout
from torch import nn

QUAT_ROWS = slice(3, 7)
"""Rows of the pose head's 7-vector output that hold the (unnormalised) quaternion."""


def _last_layer(model: nn.Module) -> nn.Linear:
    return model.downstream_head.pose_head.mlp.fc2


def raw_quaternion_norm(model: nn.Module, imgs: torch.Tensor) -> float:
    """Mean ‖raw q‖ of the pose head over a rollout of ``imgs`` [B, T, 3, H, W] (no grad)."""
    norms: list[torch.Tensor] = []

    def grab(_m: nn.Module, _inp: tuple, out: torch.Tensor) -> None:
        norms.append(out[..., QUAT_ROWS].norm(dim=-1).flatten())

    handle = model.downstream_head.pose_head.register_forward_hook(grab)
    try:
        with torch.no_grad():
            rollout(model, imgs)
    finally:
        handle.remove()
    return float(torch.cat(norms).mean())


def rescale_quaternion_output(model: nn.Module, factor: float) -> None:
    """Divide the quaternion rows (weight and bias) of the pose head's last layer by
    ``factor`` > 0, in place."""
    if not factor > 0:
        raise ValueError(f"factor must be > 0, got {factor}")
    fc = _last_layer(model)
    with torch.no_grad():
        fc.weight[QUAT_ROWS] /= factor
        fc.bias[QUAT_ROWS] /= factor


def normalise_quaternion_output(model: nn.Module, imgs: torch.Tensor) -> float:
    """Rescale so that the mean raw quaternion norm over a rollout of ``imgs`` is about 1.

    The factor is rounded to two significant digits, so that worker processes that
    measure it in floating point each arrive at the same one. Returns the factor.
    """
    measured = raw_quaternion_norm(model, imgs)
    factor = float(f"{measured:.2g}")
    rescale_quaternion_output(model, factor)
    return factor


def quaternion_block_norm(model: nn.Module) -> float:
    """Frobenius norm of the quaternion rows (weight and bias) of the pose head's last layer."""
    fc = _last_layer(model)
    with torch.no_grad():
        return float(torch.cat([fc.weight[QUAT_ROWS].flatten(), fc.bias[QUAT_ROWS]]).norm())


def hold_quaternion_block_norm(model: nn.Module, target: float) -> None:
    """Scale the quaternion rows back to Frobenius norm ``target`` (in place).

    Called after every optimiser step, this stops the raw quaternion from growing again
    (it went from norm 1 to 4.5 in 250 steps at lr 5e-4 without it); the network's function
    is unchanged, since only the direction of each raw quaternion is used.
    """
    rescale_quaternion_output(model, quaternion_block_norm(model) / target)
