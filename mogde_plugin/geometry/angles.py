"""Angles of KITTI camera boxes: wrapping, and yaw <-> observation angle.

Conventions: KITTI rectified camera (x right, y down, z forward); ``yaw`` is KITTI's
``rotation_y`` (= mmdet3d's camera-box yaw); ``alpha`` is KITTI's observation angle,
``alpha = yaw - atan2(x, z)`` for a box centred at ``(x, y, z)``. Every angle is in radians and
every result is wrapped to ``[-pi, pi)``. Torch in, torch out (differentiable); numpy arrays in,
numpy out.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ._compat import as_tensor, numpy_compatible

__all__ = ['wrap_angle', 'yaw_to_alpha', 'alpha_to_yaw']


@numpy_compatible
def wrap_angle(angle: Tensor) -> Tensor:
    """Angles wrapped to ``[-pi, pi)``. ``(...)`` -> ``(...)``."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


@numpy_compatible
def yaw_to_alpha(yaw: Tensor, x: Tensor, z: Tensor) -> Tensor:
    """Observation angle ``alpha = yaw - atan2(x, z)`` of boxes centred at ``(x, ., z)``.

    Args:
        yaw: ``(...)`` KITTI ``rotation_y``.
        x, z: ``(...)`` the box centres' x and z (tensors or Python numbers, broadcast).

    Returns:
        ``(...)`` alpha in ``[-pi, pi)``.
    """
    return wrap_angle(yaw - torch.atan2(as_tensor(x, yaw), as_tensor(z, yaw)))


@numpy_compatible
def alpha_to_yaw(alpha: Tensor, x: Tensor, z: Tensor) -> Tensor:
    """Inverse of :func:`yaw_to_alpha`: ``yaw = alpha + atan2(x, z)``.

    Args:
        alpha: ``(...)`` observation angles.
        x, z: ``(...)`` the box centres' x and z (tensors or Python numbers, broadcast).

    Returns:
        ``(...)`` yaw in ``[-pi, pi)``.
    """
    return wrap_angle(alpha + torch.atan2(as_tensor(x, alpha), as_tensor(z, alpha)))
