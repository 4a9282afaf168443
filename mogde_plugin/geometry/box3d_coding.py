"""Pure formulas of a monocular 3D box code (GUPNet-style): heading bins, back-projection and
geometric depth with its propagated uncertainty. No mmdet3d imports.

Conventions: KITTI rectified camera (x right, y down, z forward); angles as in
:mod:`mogde_plugin.geometry.angles` (which holds the yaw <-> observation angle conversion).
Uncertainties are **log-variances** ``s = log sigma^2`` throughout (sigma in the quantity's own
unit).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .angles import wrap_angle

__all__ = [
    'heading_to_bin',
    'bin_to_heading',
    'decode_heading',
    'project',
    'unproject',
    'geometric_depth',
    'geometric_depth_log_variance',
    'sum_log_variance',
    'box_ray_grid',
]


def heading_to_bin(angle: Tensor, num_bins: int = 12) -> tuple[Tensor, Tensor]:
    """Bin index and residual of an angle; bin ``k`` is centred at ``k * 2 pi / num_bins``.

    Bin ``k`` covers ``[k w - w/2, k w + w/2)`` (modulo 2 pi) with ``w = 2 pi / num_bins``;
    the residual is ``angle - k w`` wrapped into ``[-w/2, w/2)``.

    Args:
        angle: ``(...)`` radians, any range.
        num_bins: number of bins.

    Returns:
        (bin, residual): ``(...)`` int64 in ``[0, num_bins)`` and ``(...)`` radians.
    """
    width = 2 * math.pi / num_bins
    shifted = torch.remainder(angle + width / 2, 2 * math.pi)
    bins = torch.div(shifted, width, rounding_mode='floor').long().clamp_(0, num_bins - 1)
    residual = shifted - bins.to(angle.dtype) * width - width / 2
    return bins, residual


def bin_to_heading(bins: Tensor, residual: Tensor, num_bins: int = 12) -> Tensor:
    """Inverse of :func:`heading_to_bin`: ``bin * 2 pi / num_bins + residual``, in ``[-pi, pi)``.

    Args:
        bins: ``(...)`` integer bin indices.
        residual: ``(...)`` radians.
        num_bins: number of bins.

    Returns:
        ``(...)`` radians.
    """
    return wrap_angle(bins.to(residual.dtype) * (2 * math.pi / num_bins) + residual)


def decode_heading(heading: Tensor, num_bins: int) -> Tensor:
    """The angle of a bin-and-residual head: the best bin's centre plus its residual.

    Args:
        heading: ``(..., 2 * num_bins)`` bin logits, then one residual per bin (radians).
        num_bins: number of bins.

    Returns:
        ``(...)`` radians in ``[-pi, pi)`` (:func:`bin_to_heading` of the argmax bin).
    """
    bins = heading[..., :num_bins].argmax(dim=-1)
    residual = heading[..., num_bins:].gather(-1, bins[..., None])[..., 0]
    return bin_to_heading(bins, residual, num_bins)


def project(X: Tensor, P: Tensor) -> Tensor:
    """Pixel coordinates of 3D points under a 3x4 projection: ``(P X)_xy / (P X)_z``.

    Args:
        X: ``(N, 3)`` points in the camera frame of ``P``.
        P: ``(3, 4)`` projection (a ``(4, 4)`` one is cut to its first three rows).

    Returns:
        ``(N, 2)`` pixel coordinates ``(u, v)``; the inverse of :func:`unproject` at the
        points' depth.
    """
    P = P[:3, :4]
    proj = X @ P[:, :3].T + P[:, 3]
    return proj[:, :2] / proj[:, 2:3]


def unproject(uv: Tensor, depth: Tensor, P: Tensor) -> Tensor:
    """The 3D point at camera depth ``z = depth`` that the 3x4 projection ``P`` maps to ``uv``.

    Solves ``u (P[2] . X) = P[0] . X`` and ``v (P[2] . X) = P[1] . X`` for ``x, y`` with
    ``X = (x, y, z, 1)``: exact for any ``P`` (KITTI's ``P2`` with its translation column, after
    any image affine ``T P``).

    Args:
        uv: ``(..., 2)`` pixel coordinates.
        depth: ``(...)`` z in the camera frame of ``P``'s 3D points.
        P: ``(..., 3, 4)`` or ``(..., 4, 4)`` projection (broadcast against ``uv``).

    Returns:
        ``(..., 3)`` points ``(x, y, z)``.
    """
    P = P[..., :3, :4]
    u, v, z = uv[..., 0], uv[..., 1], depth
    r0, r1, r2 = P[..., 0, :], P[..., 1, :], P[..., 2, :]
    # a x + b y = c, one row per image coordinate
    a0 = r0[..., 0] - u * r2[..., 0]
    b0 = r0[..., 1] - u * r2[..., 1]
    c0 = u * (r2[..., 2] * z + r2[..., 3]) - r0[..., 2] * z - r0[..., 3]
    a1 = r1[..., 0] - v * r2[..., 0]
    b1 = r1[..., 1] - v * r2[..., 1]
    c1 = v * (r2[..., 2] * z + r2[..., 3]) - r1[..., 2] * z - r1[..., 3]
    det = a0 * b1 - a1 * b0
    x = (c0 * b1 - c1 * b0) / det
    y = (a0 * c1 - a1 * c0) / det
    return torch.stack([x, y, z.expand_as(x)], dim=-1)


def geometric_depth(h3d: Tensor, h2d: Tensor, focal: Tensor, min_h2d: float = 1.0) -> Tensor:
    """Pinhole depth of an upright object: ``z = f_y * h3d / max(h2d, min_h2d)``.

    Args:
        h3d: ``(...)`` 3D height (m).
        h2d: ``(...)`` 2D box height in pixels of the image that ``focal`` belongs to.
        focal: ``(...)`` vertical focal length ``f_y`` in the same pixels.
        min_h2d: lower clamp of ``h2d`` (pixels).

    Returns:
        ``(...)`` depth (m).
    """
    return focal * h3d / h2d.clamp(min=min_h2d)


def geometric_depth_log_variance(
    h3d_log_variance: Tensor, h2d: Tensor, focal: Tensor, min_h2d: float = 1.0
) -> Tensor:
    """Log-variance of :func:`geometric_depth` from the log-variance of ``h3d``.

    ``z = (f / h2d) h3d`` is linear in ``h3d``, so ``Var z = (f / h2d)^2 Var h3d`` and
    ``log Var z = log Var h3d + 2 (log f - log h2d)`` (``h2d`` clamped as in
    :func:`geometric_depth`; ``h2d`` and ``f`` are treated as exact).

    Args:
        h3d_log_variance: ``(...)`` ``log sigma_h3d^2`` (sigma in m).
        h2d, focal, min_h2d: as in :func:`geometric_depth`.

    Returns:
        ``(...)`` ``log sigma_z^2`` (sigma in m).
    """
    return h3d_log_variance + 2 * (torch.log(focal) - torch.log(h2d.clamp(min=min_h2d)))


def sum_log_variance(log_var_a: Tensor, log_var_b: Tensor) -> Tensor:
    """Log-variance of the sum of two independent quantities: ``log(e^a + e^b)``. ``(...)``."""
    return torch.logaddexp(log_var_a, log_var_b)


def box_ray_grid(boxes: Tensor, P: Tensor, size: int = 7) -> Tensor:
    """Normalised camera coordinates ``(x, y)`` at depth 1 on a ``size x size`` grid in each box.

    The grid points are the centres of the ``size x size`` bins of the box (where RoIAlign
    samples), each back-projected with :func:`unproject` at ``z = 1``.

    Args:
        boxes: ``(N, 4)`` boxes ``(x1, y1, x2, y2)`` in the pixels of ``P``.
        P: ``(N, 3|4, 4)`` projection of each box's image.
        size: grid size.

    Returns:
        ``(N, 2, size, size)``: channel 0 is ``x``, channel 1 ``y``; index ``[n, c, i, j]`` is
        grid row ``i`` (image ``v``) and column ``j`` (image ``u``).
    """
    steps = (torch.arange(size, dtype=boxes.dtype, device=boxes.device) + 0.5) / size
    us = boxes[:, 0:1] + steps * (boxes[:, 2:3] - boxes[:, 0:1])  # (N, size)
    vs = boxes[:, 1:2] + steps * (boxes[:, 3:4] - boxes[:, 1:2])
    uv = torch.stack(
        [us[:, None, :].expand(-1, size, -1), vs[:, :, None].expand(-1, -1, size)], dim=-1
    )
    xyz = unproject(uv, torch.ones_like(uv[..., 0]), P[:, None, None])
    return xyz[..., :2].permute(0, 3, 1, 2)
