"""Exact overlaps of rotated boxes in the KITTI camera convention (BEV and 3D).

Pure functions (torch, float64 by default; numpy in, numpy out), no mmdet3d imports.

Conventions (KITTI rectified camera frame, as mmdet3d ``CameraInstance3DBoxes``):

- A 3D box is ``(x, y, z, l, h, w, ry)``: ``(x, y, z)`` is the BOTTOM centre (y points down,
  so the box spans ``y - h .. y``), ``l`` runs along the heading, ``w`` across it, ``ry`` is the
  rotation about the camera y axis. The KITTI devkit's rotation
  ``R_y(ry) = [[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]]`` maps the local length axis
  ``(1, 0, 0)`` to ``(cos ry, 0, -sin ry)``.
- A BEV box is ``(x, z, l, w, ry)`` on the x-z ground plane. Written in (x, z) coordinates the
  length axis is ``(cos ry, -sin ry)`` and the width axis ``(sin ry, cos ry)``: a positive ``ry``
  turns the box clockwise in a plot with x to the right and z up (the sign is flipped
  relative to the usual counter-clockwise angle in an x-y plane).

The intersection of two rectangles is computed by Sutherland-Hodgman clipping of one by the
four half-planes of the other. Each step emits interpolated intersection points, so the
result is continuous in the input and exact up to rounding: identical boxes give IoU 1.0,
boxes that only touch give 0 (to ~1e-15 of their area). Works on any torch device.

``criterion`` follows the KITTI devkit and mmdet3d's ``image_box_overlap`` /
``d3_box_overlap_kernel``: ``-1`` intersection over union, ``0`` intersection over the area
(volume) of the FIRST box, ``1`` over that of the SECOND box, ``2`` the raw intersection.
"""

from __future__ import annotations

from typing import Union

import numpy as np
import torch

ArrayLike = Union[np.ndarray, torch.Tensor]

#: Pairs processed per vectorised chunk (bounds the temporary memory to ~50 MB).
_CHUNK = 1 << 16


def _as_tensor(x: ArrayLike, name: str, width: int) -> tuple[torch.Tensor, bool]:
    """Return ``x`` as a float tensor of shape ``(N, width)`` and whether it was numpy."""
    was_numpy = not isinstance(x, torch.Tensor)
    t = torch.as_tensor(np.asarray(x, dtype=np.float64)) if was_numpy else x
    if not t.is_floating_point():
        t = t.double()
    if t.dim() != 2 or t.shape[1] != width:
        raise ValueError(f'{name} must have shape (N, {width}), got {tuple(t.shape)}')
    return t, was_numpy


def _out(t: torch.Tensor, as_numpy: bool) -> ArrayLike:
    return t.cpu().numpy() if as_numpy else t


def bev_box_corners(boxes: torch.Tensor) -> torch.Tensor:
    """Corners of BEV boxes in (x, z), counter-clockwise in the (x, z) axes.

    Args:
        boxes: ``(N, 5)`` as ``(x, z, l, w, ry)``. Negative sizes (KITTI DontCare uses -1) are
            taken by magnitude.

    Returns:
        ``(N, 4, 2)`` corners ``c + u * (cos ry, -sin ry) + v * (sin ry, cos ry)`` for
        ``(u, v) = (l/2, w/2), (-l/2, w/2), (-l/2, -w/2), (l/2, -w/2)``.
    """
    cx, cz, length, width, ry = boxes.unbind(-1)
    half_l, half_w = length.abs() / 2, width.abs() / 2
    cos, sin = torch.cos(ry), torch.sin(ry)
    su = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=boxes.dtype, device=boxes.device)
    sv = torch.tensor([1.0, 1.0, -1.0, -1.0], dtype=boxes.dtype, device=boxes.device)
    u = su * half_l[:, None]  # (N, 4)
    v = sv * half_w[:, None]
    x = cx[:, None] + u * cos[:, None] + v * sin[:, None]
    z = cz[:, None] - u * sin[:, None] + v * cos[:, None]
    return torch.stack([x, z], dim=-1)


def _polygon_area(poly: torch.Tensor) -> torch.Tensor:
    """Signed shoelace area of closed polygons ``(P, M, 2)`` -> ``(P,)``."""
    x, y = poly[..., 0], poly[..., 1]
    return 0.5 * (x * y.roll(-1, dims=1) - x.roll(-1, dims=1) * y).sum(dim=1)


def _clip_halfplane(poly: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """One Sutherland-Hodgman step: keep the part of each polygon left of the line a -> b.

    Args:
        poly: ``(P, M, 2)`` convex polygons; unused slots repeat a real vertex (repeated
            vertices leave the area unchanged and are handled like any other vertex).
        a, b: ``(P, 2)`` points on the clip line; the kept side is where
            ``cross(b - a, p - a) >= 0``.

    Returns:
        ``(P, M + 1, 2)`` clipped polygons in the same padded form (an empty result is a
        single point repeated, area 0).
    """
    n_pairs, m = poly.shape[:2]
    edge = (b - a)[:, None, :]
    rel = poly - a[:, None, :]
    dist = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]  # (P, M)
    nxt = poly.roll(-1, dims=1)
    dist_nxt = dist.roll(-1, dims=1)
    inside, inside_nxt = dist >= 0, dist_nxt >= 0
    crossing = inside != inside_nxt
    # On a crossing one distance is >= 0 and the other < 0, so the denominator is nonzero.
    denom = torch.where(crossing, dist - dist_nxt, torch.ones_like(dist))
    t = (dist / denom).clamp(0.0, 1.0)
    cross_pt = poly + t[..., None] * (nxt - poly)
    # Per input edge (cur -> nxt) emit [intersection if it crosses, nxt if nxt is inside].
    cand = torch.stack([cross_pt, nxt], dim=2).reshape(n_pairs, 2 * m, 2)
    keep = torch.stack([crossing, inside_nxt], dim=2).reshape(n_pairs, 2 * m)
    count = keep.sum(dim=1)
    m_out = m + 1  # a convex n-gon cut by a half-plane has at most n + 1 vertices
    slot = torch.where(keep, keep.cumsum(dim=1) - 1, torch.full_like(count[:, None], m_out))
    packed = poly.new_zeros(n_pairs, m_out + 1, 2)
    packed.scatter_(1, slot[..., None].expand(-1, -1, 2), cand)
    # Pad the unused slots with the last kept vertex (slot 0 when nothing is kept).
    last = (count - 1).clamp(min=0)
    idx = torch.minimum(torch.arange(m_out, device=poly.device)[None, :], last[:, None])
    return packed.gather(1, idx[..., None].expand(-1, -1, 2))


def _intersection_area_chunk(c1: torch.Tensor, c2: torch.Tensor) -> torch.Tensor:
    poly = c1
    for k in range(4):
        poly = _clip_halfplane(poly, c2[:, k], c2[:, (k + 1) % 4])
    return _polygon_area(poly).clamp(min=0.0)


def bev_intersection_aligned(boxes1: ArrayLike, boxes2: ArrayLike) -> ArrayLike:
    """Intersection area of BEV box pairs ``boxes1[i]`` and ``boxes2[i]``.

    Args:
        boxes1, boxes2: ``(P, 5)`` as ``(x, z, l, w, ry)`` (see module docstring).

    Returns:
        ``(P,)`` intersection areas (same type and dtype as ``boxes1``: numpy float64 for
        numpy input, a tensor on the input's device for tensors).
    """
    b1, as_numpy = _as_tensor(boxes1, 'boxes1', 5)
    b2, _ = _as_tensor(boxes2, 'boxes2', 5)
    if b1.shape[0] != b2.shape[0]:
        raise ValueError(f'aligned boxes need equal lengths, got {b1.shape[0]} and {b2.shape[0]}')
    b2 = b2.to(device=b1.device, dtype=b1.dtype)
    # Work relative to the second box's centre: fewer digits lost in the shoelace sum.
    origin = torch.zeros_like(b2)
    origin[:, :2] = b2[:, :2]
    b1, b2 = b1 - origin, b2 - origin
    # Only pairs whose circumscribed circles meet can intersect; the rest are exactly 0.
    radius1 = 0.5 * torch.hypot(b1[:, 2], b1[:, 3])
    radius2 = 0.5 * torch.hypot(b2[:, 2], b2[:, 3])
    near = torch.hypot(b1[:, 0], b1[:, 1]) <= (radius1 + radius2) * (1 + 1e-9)
    cand = near.nonzero().squeeze(1)
    out = b1.new_zeros(b1.shape[0])
    for s in range(0, cand.numel(), _CHUNK):
        idx = cand[s : s + _CHUNK]
        out[idx] = _intersection_area_chunk(bev_box_corners(b1[idx]), bev_box_corners(b2[idx]))
    return _out(out, as_numpy)


def _ratio(inter: torch.Tensor, size1: torch.Tensor, size2: torch.Tensor, criterion: int):
    if criterion == -1:
        denom = size1 + size2 - inter
    elif criterion == 0:
        denom = size1
    elif criterion == 1:
        denom = size2
    elif criterion == 2:
        return inter
    else:
        raise ValueError(f'criterion must be -1, 0, 1 or 2, got {criterion}')
    ratio = torch.where(denom > 0, inter / denom.clamp(min=1e-300), torch.zeros_like(inter))
    return ratio.clamp(max=1.0)


def bev_overlap_aligned(boxes1: ArrayLike, boxes2: ArrayLike, criterion: int = -1) -> ArrayLike:
    """BEV overlap of box pairs ``boxes1[i]``, ``boxes2[i]``.

    Args:
        boxes1, boxes2: ``(P, 5)`` as ``(x, z, l, w, ry)``.
        criterion: -1 IoU, 0 / 1 intersection over the area of the first / second box,
            2 raw intersection area.

    Returns:
        ``(P,)`` overlaps (0 where the denominator is 0).
    """
    b1, as_numpy = _as_tensor(boxes1, 'boxes1', 5)
    b2, _ = _as_tensor(boxes2, 'boxes2', 5)
    b2 = b2.to(device=b1.device, dtype=b1.dtype)
    inter = bev_intersection_aligned(b1, b2)
    area1 = (b1[:, 2] * b1[:, 3]).abs()
    area2 = (b2[:, 2] * b2[:, 3]).abs()
    return _out(_ratio(inter, area1, area2, criterion), as_numpy)


def box3d_overlap_aligned(boxes1: ArrayLike, boxes2: ArrayLike, criterion: int = -1) -> ArrayLike:
    """3D overlap of camera-frame box pairs ``boxes1[i]``, ``boxes2[i]``.

    Intersection volume = BEV intersection area * height overlap, where box ``k`` spans
    ``y_k - h_k .. y_k`` (y is the bottom, pointing down); the height overlap is
    ``max(0, min(y1, y2) - max(y1 - h1, y2 - h2))`` (KITTI devkit ``box3DOverlap``).

    Args:
        boxes1, boxes2: ``(P, 7)`` as ``(x, y, z, l, h, w, ry)``.
        criterion: -1 IoU, 0 / 1 intersection over the volume of the first / second box,
            2 raw intersection volume.

    Returns:
        ``(P,)`` overlaps (0 where the denominator is 0).
    """
    b1, as_numpy = _as_tensor(boxes1, 'boxes1', 7)
    b2, _ = _as_tensor(boxes2, 'boxes2', 7)
    b2 = b2.to(device=b1.device, dtype=b1.dtype)
    bev_cols = [0, 2, 3, 5, 6]
    inter_area = bev_intersection_aligned(b1[:, bev_cols], b2[:, bev_cols])
    y1, h1 = b1[:, 1], b1[:, 4].abs()
    y2, h2 = b2[:, 1], b2[:, 4].abs()
    height = (torch.minimum(y1, y2) - torch.maximum(y1 - h1, y2 - h2)).clamp(min=0.0)
    inter = inter_area * height
    vol1 = (b1[:, 3] * b1[:, 4] * b1[:, 5]).abs()
    vol2 = (b2[:, 3] * b2[:, 4] * b2[:, 5]).abs()
    return _out(_ratio(inter, vol1, vol2, criterion), as_numpy)


def _all_pairs(boxes1: ArrayLike, boxes2: ArrayLike, width: int, fn, criterion: int):
    b1, as_numpy = _as_tensor(boxes1, 'boxes1', width)
    b2, _ = _as_tensor(boxes2, 'boxes2', width)
    b2 = b2.to(device=b1.device, dtype=b1.dtype)
    n, k = b1.shape[0], b2.shape[0]
    i = torch.arange(n, device=b1.device).repeat_interleave(k)
    j = torch.arange(k, device=b1.device).repeat(n)
    return _out(fn(b1[i], b2[j], criterion).reshape(n, k), as_numpy)


def bev_overlap(boxes1: ArrayLike, boxes2: ArrayLike, criterion: int = -1) -> ArrayLike:
    """All-pairs BEV overlap: ``(N, 5)`` x ``(K, 5)`` -> ``(N, K)``; see `bev_overlap_aligned`."""
    return _all_pairs(boxes1, boxes2, 5, bev_overlap_aligned, criterion)


def box3d_overlap(boxes1: ArrayLike, boxes2: ArrayLike, criterion: int = -1) -> ArrayLike:
    """All-pairs 3D overlap: ``(N, 7)`` x ``(K, 7)`` -> ``(N, K)``; see `box3d_overlap_aligned`."""
    return _all_pairs(boxes1, boxes2, 7, box3d_overlap_aligned, criterion)
