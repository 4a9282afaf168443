"""Horizon line and forward vanishing point of a posed camera, and their inverse g.

The pose head of MoGDE regresses two image-space quantities, the ground plane (here: its
horizon line) and the vanishing point, and turns them into the rotation A (the paper's
``g: (R^2, R^2) -> A``). This module holds the forward maps (pose -> horizon, vp), the inverse
g, and a pixel parameterisation of the horizon that a network can regress directly.

Horizon: the image of the plane through the camera centre parallel to the ground, i.e. the
pixels whose ray ``r = K^-1 (u, v, 1)`` satisfies ``n . r = 0``. As a homogeneous line it is
``l ~ K^-T n``. We scale it so that ``(l0, l1)`` has unit length and ``l . (u, v, 1) > 0`` for
pixels that see the ground; ``l . (u, v, 1)`` is then the signed distance (in pixels) from the
horizon, positive below it.

Forward vanishing point: the image of the ground-aligned forward direction ``A e_z``
(the direction of travel for a camera facing along the road); it lies on the horizon because
``A e_z`` is perpendicular to ``n = A e_y``. For ``A = R_x(p) R_z(r)``, ``A e_z = (0, -sin p,
cos p)`` does not depend on roll: the vp carries the pitch (``v_vp = c_y - f_y tan p`` for a
zero-skew K) and the horizon's slope carries the roll.

All functions are batched over leading dims ``(...)``, differentiable and accept numpy arrays.
K may be any invertible 3x3 intrinsics (skew and the output of ``affine_intrinsics`` included).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._compat import as_tensor, numpy_compatible, solve3
from .pose import normal_to_pose, pose_to_rotation

__all__ = [
    'horizon_line',
    'vanishing_point',
    'pose_from_horizon_vp',
    'pose_from_horizon',
    'horizon_to_params',
    'params_to_horizon',
]


def _check_k(K: Tensor, name: str) -> None:
    if K.shape[-2:] != (3, 3):
        raise ValueError(f'{name}: expected K of shape (..., 3, 3), got {tuple(K.shape)}')


def _normalise_line(line: Tensor) -> Tensor:
    return line / torch.hypot(line[..., 0], line[..., 1])[..., None]


@numpy_compatible
def horizon_line(K: Tensor, A: Tensor) -> Tensor:
    """Horizon line of the camera ``(K, A)``.

    Args:
        K: ``(..., 3, 3)`` intrinsics of the image.
        A: ``(..., 3, 3)`` rotation P0 -> camera (``pose_to_rotation``).

    Returns:
        l: ``(..., 3)`` with ``l ~ K^-T A e_y``, ``hypot(l0, l1) = 1`` and
        ``l . (u, v, 1) > 0`` below the horizon (pixels that see the ground).
    """
    _check_k(K, 'horizon_line')
    line = solve3(K.transpose(-1, -2), A[..., :, 1])
    return _normalise_line(line)


@numpy_compatible
def vanishing_point(K: Tensor, A: Tensor) -> Tensor:
    """Forward vanishing point: the pixel of the direction ``A e_z``.

    Args:
        K: ``(..., 3, 3)``.
        A: ``(..., 3, 3)``.

    Returns:
        vp: ``(..., 2)`` pixel ``(u, v)`` of ``K A (0, 0, 1)^T``.
    """
    _check_k(K, 'vanishing_point')
    p = (K @ A[..., :, 2:3])[..., 0]
    return p[..., :2] / p[..., 2:3]


def _pitch_from_vp(vp: Tensor, K: Tensor) -> Tensor:
    p = torch.cat([vp, torch.ones_like(vp[..., :1])], dim=-1)
    f = solve3(K, p)  # ray of the vp, (f_x, f_y, f_z)
    # A e_z = (0, -sin p, cos p): pitch = atan2(-f_y, f_z); f_x (the vp's u) carries no pose.
    return torch.atan2(-f[..., 1], f[..., 2])


@numpy_compatible
def pose_from_horizon_vp(horizon: Tensor, vp: Tensor, K: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The paper's g: (horizon, vanishing point) -> (pitch, roll, A).

    Information used (a horizon and a vp carry 3 numbers for 2 unknowns, so one is dropped):

    * pitch from the vp's ray ``f = K^-1 (u_vp, v_vp, 1)``: ``pitch = atan2(-f_y, f_z)``
      (``= atan((c_y - v_vp) / f_y)`` for a zero-skew K). The vp's column is not used.
    * roll from the horizon's direction (its slope), given that pitch: the horizon direction
      ``t = (l1, -l0)`` back-projects to ``w = K^-1 (t, 0)``, which must be perpendicular to
      ``n(p, r)``: ``roll = atan2(cos p w_y + sin p w_z, w_x)`` (for a zero-skew K the image
      slope of the horizon is ``dv/du = f_y tan r / (f_x cos p)``). The horizon's offset
      ``l2`` is not used.

    The result is always self-consistent (its vp lies on its horizon), whatever the inputs: its
    horizon has the given slope and its vp the given elevation (for a zero-skew K the given
    row; its column is the model's, ``c_x``, since the pose has no yaw). Every step is a smooth
    function (solve, atan2), so gradients flow to both inputs; it is singular only for a
    degenerate horizon (``l0 = l1 = 0``) or a vp at infinity (``f_z = 0``).

    Args:
        horizon: ``(..., 3)`` line, oriented as ``horizon_line`` (``l . (u, v, 1) > 0`` on the
            ground side; the scale does not matter, the sign does: a negated line gives a roll
            180 degrees off), e.g. from ``params_to_horizon``.
        vp: ``(..., 2)`` pixel ``(u, v)``.
        K: ``(..., 3, 3)``.

    Returns:
        (pitch ``(...)``, roll ``(...)``, A ``(..., 3, 3)``).
    """
    _check_k(K, 'pose_from_horizon_vp')
    if horizon.shape[-1] != 3 or vp.shape[-1] != 2:
        raise ValueError(
            'pose_from_horizon_vp: expected horizon (..., 3) and vp (..., 2), got '
            f'{tuple(horizon.shape)} and {tuple(vp.shape)}'
        )
    pitch = _pitch_from_vp(vp, K)
    t = torch.stack([horizon[..., 1], -horizon[..., 0], torch.zeros_like(horizon[..., 0])], -1)
    w = solve3(K, t)
    pitch = pitch.expand(torch.broadcast_shapes(pitch.shape, w.shape[:-1]))
    roll = torch.atan2(torch.cos(pitch) * w[..., 1] + torch.sin(pitch) * w[..., 2], w[..., 0])
    return pitch, roll, pose_to_rotation(pitch, roll)


@numpy_compatible
def pose_from_horizon(horizon: Tensor, K: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Pose from the horizon alone: ``n ~ K^T l``, then ``normal_to_pose``.

    A horizon line determines both angles (slope and offset); this is the alternative to
    :func:`pose_from_horizon_vp` when no vp is available.

    Args:
        horizon: ``(..., 3)`` oriented as ``horizon_line``.
        K: ``(..., 3, 3)``.

    Returns:
        (pitch ``(...)``, roll ``(...)``, A ``(..., 3, 3)``).
    """
    _check_k(K, 'pose_from_horizon')
    n = (K.transpose(-1, -2) @ horizon[..., :, None])[..., 0]
    pitch, roll = normal_to_pose(n)
    return pitch, roll, pose_to_rotation(pitch, roll)


@numpy_compatible
def horizon_to_params(horizon: Tensor, width: Tensor | float) -> Tensor:
    """Horizon -> regression target: its row ``v`` at the first and last pixel column.

    ``params = (v_left, v_right)`` with ``v_left`` at ``u = 0`` and ``v_right`` at
    ``u = width - 1`` (pixel centres of the image's outermost columns), in pixels of the image
    K describes. A horizontal flip (``u -> W - 1 - u``) just swaps the two; a resize by ``s``
    scales them (up to the half-pixel shift). Valid for horizons that are not vertical
    (``|roll| < 90 deg``).

    Args:
        horizon: ``(..., 3)`` line (any scale or sign; must not be vertical, ``l1 != 0``).
        width: image width W in pixels (scalar or ``(...)``).

    Returns:
        params: ``(..., 2)``.
    """
    w = as_tensor(width, horizon)
    l0, l1, l2 = horizon.unbind(-1)
    v_left = -l2 / l1
    v_right = -(l0 * (w - 1) + l2) / l1
    return torch.stack(torch.broadcast_tensors(v_left, v_right), dim=-1)


@numpy_compatible
def params_to_horizon(params: Tensor, width: Tensor | float) -> Tensor:
    """Inverse of :func:`horizon_to_params`: the oriented, normalised horizon line.

    The line through ``(0, v_left)`` and ``(W - 1, v_right)``, oriented with the ground (larger
    v) on the positive side and scaled so ``hypot(l0, l1) = 1``, as ``horizon_line`` returns.

    Args:
        params: ``(..., 2)`` = ``(v_left, v_right)`` pixels.
        width: image width W (scalar or ``(...)``); must be > 1.

    Returns:
        l: ``(..., 3)``.
    """
    if params.shape[-1] != 2:
        raise ValueError(f'params_to_horizon: expected (..., 2) params, got {tuple(params.shape)}')
    v_left, v_right = params.unbind(-1)
    span = as_tensor(width, params) - 1
    v_left, v_right, span = torch.broadcast_tensors(v_left, v_right, span)
    # (0, vL, 1) x (span, vR, 1) = (vL - vR, span, -vL span); l1 = span > 0 keeps the ground on +.
    line = torch.stack([v_left - v_right, span, -v_left * span], dim=-1)
    return _normalise_line(line)
