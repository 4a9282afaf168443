"""Anchor geometry of an M3D-RPN-style detector: 2D anchors, their 3D priors, box coding, yaw.

M3D-RPN (Brazil and Liu, ICCV 2019) places ``A = num_scales x len(ratios)`` 2D anchor shapes at
every cell of a stride-s feature map. Each anchor carries 3D priors ``(z, w, h, l, alpha)``: the
mean depth, KITTI width / height / length and observation angle of the training objects whose
2D box (centred on the anchor) overlaps that anchor shape best. The network regresses, per
anchor, 2D deltas and 3D deltas relative to the anchor and its priors; after NMS the yaw is
refined so that the projected 3D box fits the predicted 2D box (M3D-RPN's hill climbing on the
L1 distance of the two boxes).

Conventions:

* boxes ``(x1, y1, x2, y2)`` in pixels of the network's input image, continuous extent
  (width ``x2 - x1``), integer coordinates at pixel centres (docs/conventions.md); the cell
  ``(i, j)`` of a stride-s map is centred at pixel ``(s j + (s - 1) / 2, s i + (s - 1) / 2)``;
* anchor sizes are given in units of the input image height (M3D-RPN's ``percent_anc_h``), so
  one set of anchors and priors serves every input resolution;
* 3D: KITTI rectified camera frame (x right, y down, z forward); dims ``(l, h, w)`` (mmdet3d's
  order) with ``l`` along the heading, yaw = KITTI ``rotation_y`` (heading
  ``(cos ry, 0, -sin ry)``), observation angle ``alpha = ry - atan2(x, z)``
  (:mod:`mogde_plugin.geometry.angles`);
* the flat anchor index of cell ``(i, j)`` and shape ``a`` is ``(i W + j) A + a``.

All functions are torch (batched where a leading ``N`` is written, differentiable) and accept
numpy arrays (numpy out). No mmdet3d imports.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor

from mogde_plugin.geometry._compat import as_tensor, numpy_compatible
from mogde_plugin.geometry.angles import wrap_angle

__all__ = [
    'PRIOR_FIELDS',
    'DELTA_FIELDS',
    'anchor_sizes',
    'centred_box_iou',
    'box_iou',
    'box_ioa',
    'anchor_grid',
    'anchor_priors',
    'assign_anchors',
    'encode_deltas',
    'decode_deltas',
    'backproject',
    'box3d_corners',
    'projected_box_2d',
    'box_l1_distance',
    'refine_yaw',
]

#: the 3D priors of an anchor, in this order
PRIOR_FIELDS = ('z', 'w', 'h', 'l', 'alpha')
#: the regression deltas of an anchor, in this order (2D, then 3D)
DELTA_FIELDS = ('dx', 'dy', 'dw', 'dh', 'dx3d', 'dy3d', 'dz', 'dw3d', 'dh3d', 'dl3d', 'dalpha')


def anchor_sizes(
    num_scales: int = 12,
    ratios: Sequence[float] = (0.5, 1.0, 1.5),
    min_height: float = 0.0625,
    max_height: float = 0.75,
) -> Tensor:
    """M3D-RPN's anchor shapes: heights in a geometric series, widths ``ratio x height``.

    Args:
        num_scales: number of heights (12 in M3D-RPN).
        ratios: width / height ratios (M3D-RPN: 0.5, 1, 1.5).
        min_height, max_height: smallest and largest height, in units of the image height
            (M3D-RPN: 32 and 384 px of a 512 px image).

    Returns:
        ``(num_scales * len(ratios), 2)`` float64 ``(w, h)``, scale-major
        (``index = scale * len(ratios) + ratio``).
    """
    if num_scales < 1 or not ratios or not 0 < min_height <= max_height:
        raise ValueError(
            f'anchor_sizes: need num_scales >= 1, ratios and 0 < min_height <= max_height, got '
            f'{num_scales}, {tuple(ratios)}, {min_height}, {max_height}'
        )
    i = torch.arange(num_scales, dtype=torch.float64)
    base = (max_height / min_height) ** (1.0 / max(num_scales - 1, 1))
    h = min_height * base**i
    r = torch.as_tensor(list(ratios), dtype=torch.float64)
    return torch.stack([(h[:, None] * r[None]).reshape(-1), h.repeat_interleave(len(r))], -1)


@numpy_compatible
def centred_box_iou(wh1: Tensor, wh2: Tensor) -> Tensor:
    """IoU of two boxes of sizes ``wh1`` and ``wh2`` placed on the same centre.

    Args:
        wh1: ``(N, 2)`` widths and heights.
        wh2: ``(M, 2)``.

    Returns:
        ``(N, M)``: ``min(w) min(h) / (w1 h1 + w2 h2 - min(w) min(h))``.
    """
    wh2 = as_tensor(wh2, wh1)
    inter = torch.minimum(wh1[:, None, 0], wh2[None, :, 0]) * torch.minimum(
        wh1[:, None, 1], wh2[None, :, 1]
    )
    area1 = wh1[:, 0] * wh1[:, 1]
    area2 = wh2[:, 0] * wh2[:, 1]
    return inter / (area1[:, None] + area2[None] - inter)


@numpy_compatible
def box_iou(boxes1: Tensor, boxes2: Tensor) -> Tensor:
    """Pairwise IoU of axis-aligned boxes.

    Args:
        boxes1: ``(N, 4)`` ``(x1, y1, x2, y2)``.
        boxes2: ``(M, 4)``.

    Returns:
        ``(N, M)``; 0 where a box has no area.
    """
    boxes2 = as_tensor(boxes2, boxes1)
    lt = torch.maximum(boxes1[:, None, :2], boxes2[None, :, :2])
    rb = torch.minimum(boxes1[:, None, 2:], boxes2[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area1 = (boxes1[:, 2:] - boxes1[:, :2]).clamp(min=0).prod(-1)
    area2 = (boxes2[:, 2:] - boxes2[:, :2]).clamp(min=0).prod(-1)
    union = area1[:, None] + area2[None] - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(union))


@numpy_compatible
def box_ioa(boxes: Tensor, regions: Tensor) -> Tensor:
    """Pairwise intersection over the area of the first box (M3D-RPN's ``iou_ign``).

    The share of each box that lies inside each region, as M3D-RPN measures an anchor against
    an ignore region.

    Args:
        boxes: ``(N, 4)`` ``(x1, y1, x2, y2)``.
        regions: ``(M, 4)``.

    Returns:
        ``(N, M)`` in ``[0, 1]``; 0 where a box has no area.
    """
    regions = as_tensor(regions, boxes)
    lt = torch.maximum(boxes[:, None, :2], regions[None, :, :2])
    rb = torch.minimum(boxes[:, None, 2:], regions[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area = (boxes[:, 2:] - boxes[:, :2]).clamp(min=0).prod(-1)[:, None]
    return torch.where(area > 0, inter / area.clamp(min=1e-12), torch.zeros_like(inter))


def anchor_grid(
    sizes: Tensor, feat_h: int, feat_w: int, stride: int, img_height: float | Tensor = 1.0
) -> Tensor:
    """Every anchor shape at every cell of a stride-s feature map.

    Args:
        sizes: ``(A, 2)`` anchor ``(w, h)`` in units of the image height.
        feat_h, feat_w: feature map size.
        stride: feature stride in input pixels.
        img_height: input image height in pixels (the unit of ``sizes``).

    Returns:
        ``(feat_h * feat_w * A, 4)`` boxes ``(x1, y1, x2, y2)`` in input pixels, index
        ``(i W + j) A + a``, same dtype and device as ``sizes``.
    """
    sizes = torch.as_tensor(sizes)
    wh = sizes * torch.as_tensor(img_height, dtype=sizes.dtype, device=sizes.device)
    kw = dict(dtype=sizes.dtype, device=sizes.device)
    cy = torch.arange(feat_h, **kw) * stride + (stride - 1) / 2
    cx = torch.arange(feat_w, **kw) * stride + (stride - 1) / 2
    cy, cx = torch.meshgrid(cy, cx, indexing='ij')
    centre = torch.stack([cx, cy], -1).reshape(-1, 1, 2)  # (HW, 1, 2)
    half = wh[None] / 2  # (1, A, 2)
    return torch.cat([centre - half, centre + half], -1).reshape(-1, 4)


@numpy_compatible
def anchor_priors(
    gt_wh: Tensor, gt_values: Tensor, sizes: Tensor, min_iou: float = 0.2
) -> tuple[Tensor, Tensor]:
    """Per-anchor means of ground-truth values, each object assigned to its best anchor shape.

    M3D-RPN's rule: an object's 2D box and every anchor shape are centred on the same point; the
    object goes to the anchor of highest IoU if that IoU exceeds ``min_iou``.

    Args:
        gt_wh: ``(N, 2)`` object 2D box sizes, in the unit of ``sizes``.
        gt_values: ``(N, K)`` values to average (e.g. ``z, w, h, l, alpha``).
        sizes: ``(A, 2)`` anchor shapes.
        min_iou: smallest IoU (exclusive) that assigns an object.

    Returns:
        (priors ``(A, K)``, NaN for an anchor no object was assigned to; counts ``(A,)``
        float, the number of objects per anchor).
    """
    sizes = as_tensor(sizes, gt_wh)
    gt_values = as_tensor(gt_values, gt_wh)
    A, K = sizes.shape[0], gt_values.shape[-1]
    sums = gt_values.new_zeros(A, K)
    counts = gt_values.new_zeros(A)
    if gt_wh.shape[0]:
        best_iou, best = centred_box_iou(gt_wh, sizes).max(dim=1)
        keep = best_iou > min_iou
        sums = sums.index_add(0, best[keep], gt_values[keep])
        counts = counts.index_add(0, best[keep], torch.ones_like(best_iou[keep]))
    priors = sums / counts[:, None]
    return torch.where(counts[:, None] > 0, priors, torch.full_like(priors, math.nan)), counts


def assign_anchors(
    ious: Tensor,
    fg_iou: float = 0.5,
    bg_iou: float = 0.5,
    best_iou: float = 0.35,
    ignore_ioa: Tensor | None = None,
    ignore_thr: float = 0.5,
) -> Tensor:
    """M3D-RPN's anchor assignment (``compute_targets``) from the anchor-object IoU matrix.

    An anchor is foreground for the object it overlaps most when that IoU is at least
    ``fg_iou``; each object's best anchor is foreground too if their IoU is at least
    ``best_iou`` (for the object that anchor overlaps most); the remaining anchors whose best
    IoU is below ``bg_iou`` are background, unless at least ``ignore_thr`` of the anchor lies
    inside an ignore region; everything else is ignored.

    Args:
        ious: ``(N, M)`` IoU of N anchors with M objects (M may be 0).
        fg_iou, bg_iou, best_iou: thresholds (M3D-RPN's ``fg_thresh``, ``bg_thresh_hi``,
            ``best_thresh``: 0.5, 0.5, 0.35).
        ignore_ioa: ``(N, K)`` share of each anchor inside each of K ignore regions
            (:func:`box_ioa`); None or K = 0 for none.
        ignore_thr: M3D-RPN's ``ign_thresh`` (0.5).

    Returns:
        ``(N,)`` int64: the object index of a foreground anchor, -1 background, -2 ignored.
    """
    n, m = ious.shape
    out = torch.full((n,), -1, dtype=torch.long, device=ious.device)
    if ignore_ioa is not None and ignore_ioa.shape[1]:
        out[ignore_ioa.amax(dim=1) >= ignore_thr] = -2
    if m == 0:
        return out
    best_iou_anchor, best_gt = ious.max(dim=1)
    out[best_iou_anchor >= bg_iou] = -2
    fg = best_iou_anchor >= fg_iou
    out[fg] = best_gt[fg]
    gt_best_iou, gt_best_anchor = ious.max(dim=0)
    keep = gt_best_iou >= best_iou
    anchors = gt_best_anchor[keep]
    out[anchors] = best_gt[anchors]
    return out


def _centre_size(boxes: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    w = boxes[:, 2] - boxes[:, 0]
    h = boxes[:, 3] - boxes[:, 1]
    return boxes[:, 0] + w / 2, boxes[:, 1] + h / 2, w, h


@numpy_compatible
def encode_deltas(
    anchors: Tensor,
    priors: Tensor,
    boxes_2d: Tensor,
    centers_2d: Tensor,
    depths: Tensor,
    dims: Tensor,
    alphas: Tensor,
) -> Tensor:
    """Regression targets of objects relative to their anchors (M3D-RPN's box transforms).

    Args:
        anchors: ``(N, 4)`` anchor boxes (input pixels).
        priors: ``(N, 5)`` the anchors' priors ``(z, w, h, l, alpha)``.
        boxes_2d: ``(N, 4)`` object 2D boxes.
        centers_2d: ``(N, 2)`` projected 3D centres ``(u, v)``.
        depths: ``(N,)`` depth of the 3D centre.
        dims: ``(N, 3)`` ``(l, h, w)``.
        alphas: ``(N,)`` observation angles.

    Returns:
        ``(N, 11)`` in :data:`DELTA_FIELDS` order: 2D centre offsets over the anchor size and
        log size ratios; projected-centre offsets over the anchor size, depth difference, log
        ratios of w, h, l to the priors, and ``alpha - alpha_prior`` (not wrapped, as M3D-RPN).
    """
    ax, ay, aw, ah = _centre_size(anchors)
    gx, gy, gw, gh = _centre_size(as_tensor(boxes_2d, anchors))
    priors = as_tensor(priors, anchors)
    centers_2d = as_tensor(centers_2d, anchors)
    dims = as_tensor(dims, anchors)
    l, h, w = dims.unbind(-1)
    return torch.stack(
        [
            (gx - ax) / aw,
            (gy - ay) / ah,
            torch.log(gw / aw),
            torch.log(gh / ah),
            (centers_2d[:, 0] - ax) / aw,
            (centers_2d[:, 1] - ay) / ah,
            as_tensor(depths, anchors) - priors[:, 0],
            torch.log(w / priors[:, 1]),
            torch.log(h / priors[:, 2]),
            torch.log(l / priors[:, 3]),
            as_tensor(alphas, anchors) - priors[:, 4],
        ],
        -1,
    )


@numpy_compatible
def decode_deltas(
    anchors: Tensor, priors: Tensor, deltas: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Inverse of :func:`encode_deltas`.

    Args:
        anchors: ``(N, 4)``.
        priors: ``(N, 5)``.
        deltas: ``(N, 11)``.

    Returns:
        (boxes_2d ``(N, 4)``, centers_2d ``(N, 2)``, depths ``(N,)``, dims ``(N, 3)``
        ``(l, h, w)``, alphas ``(N,)``, not wrapped).
    """
    ax, ay, aw, ah = _centre_size(anchors)
    priors = as_tensor(priors, anchors)
    d = as_tensor(deltas, anchors)
    cx, cy = ax + d[:, 0] * aw, ay + d[:, 1] * ah
    bw, bh = aw * torch.exp(d[:, 2]), ah * torch.exp(d[:, 3])
    boxes = torch.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], -1)
    centers = torch.stack([ax + d[:, 4] * aw, ay + d[:, 5] * ah], -1)
    depths = priors[:, 0] + d[:, 6]
    w = priors[:, 1] * torch.exp(d[:, 7])
    h = priors[:, 2] * torch.exp(d[:, 8])
    l = priors[:, 3] * torch.exp(d[:, 9])
    return boxes, centers, depths, torch.stack([l, h, w], -1), priors[:, 4] + d[:, 10]


def _pad4(P: Tensor) -> Tensor:
    if P.shape[-2:] not in ((3, 3), (3, 4), (4, 4)):
        raise ValueError(f'a projection must be 3x3, 3x4 or 4x4, got shape {tuple(P.shape)}')
    out = torch.eye(4, dtype=P.dtype, device=P.device).expand(*P.shape[:-2], 4, 4).clone()
    out[..., : P.shape[-2], : P.shape[-1]] = P
    return out


@numpy_compatible
def backproject(centers_2d: Tensor, depths: Tensor, P: Tensor) -> Tensor:
    """3D points whose projection through P is ``centers_2d`` with homogeneous depth ``depths``.

    Args:
        centers_2d: ``(N, 2)`` pixels.
        depths: ``(N,)``: the third homogeneous coordinate of ``P [X; 1]`` (the z of X for a
            P without offset; KITTI's P2 adds its 4th-column z term).
        P: ``(3, 3)``, ``(3, 4)`` or ``(4, 4)`` projection.

    Returns:
        ``(N, 3)`` points X with ``P [X; 1] = depth (u, v, 1)``.
    """
    P4 = _pad4(as_tensor(P, centers_2d))
    d = as_tensor(depths, centers_2d)
    homo = torch.stack([centers_2d[:, 0] * d, centers_2d[:, 1] * d, d, torch.ones_like(d)], -1)
    return (homo @ torch.linalg.inv(P4).transpose(-1, -2))[:, :3]


@numpy_compatible
def box3d_corners(centers: Tensor, dims: Tensor, yaws: Tensor) -> Tensor:
    """The 8 corners of KITTI camera boxes.

    Args:
        centers: ``(..., 3)`` box centres (the gravity centre, not KITTI's bottom centre).
        dims: ``(..., 3)`` ``(l, h, w)``.
        yaws: ``(...)`` KITTI ``rotation_y``.

    Returns:
        ``(..., 8, 3)``: local ``(+-l/2, +-h/2, +-w/2)`` rotated by
        ``R_y(ry) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]`` and moved to the centre.
    """
    dims = as_tensor(dims, centers)
    yaws = as_tensor(yaws, centers)
    signs = torch.tensor(
        [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
        dtype=centers.dtype,
        device=centers.device,
    )
    local = signs * dims[..., None, :] / 2  # (..., 8, 3)
    c, s = torch.cos(yaws)[..., None], torch.sin(yaws)[..., None]
    x = c * local[..., 0] + s * local[..., 2]
    z = -s * local[..., 0] + c * local[..., 2]
    return torch.stack([x, local[..., 1], z], -1) + centers[..., None, :]


@numpy_compatible
def projected_box_2d(P: Tensor, corners: Tensor, min_depth: float = 0.1) -> tuple[Tensor, Tensor]:
    """The 2D box around the projection of 3D box corners.

    Args:
        P: ``(3, 3)``, ``(3, 4)`` or ``(4, 4)``.
        corners: ``(..., 8, 3)``.
        min_depth: a box with a corner at a homogeneous depth below this is invalid.

    Returns:
        (boxes ``(..., 4)`` ``(x1, y1, x2, y2)``; valid ``(...)`` bool).
    """
    P4 = _pad4(as_tensor(P, corners))
    homo = torch.cat([corners, torch.ones_like(corners[..., :1])], -1)
    p = homo @ P4[..., :3, :].transpose(-1, -2)
    depth = p[..., 2]
    valid = (depth > min_depth).all(-1)
    uv = p[..., :2] / depth.clamp(min=min_depth)[..., None]
    return torch.cat([uv.amin(-2), uv.amax(-2)], -1), valid


@numpy_compatible
def box_l1_distance(boxes1: Tensor, boxes2: Tensor) -> Tensor:
    """Sum of the absolute differences of the four coordinates of paired boxes.

    Args:
        boxes1: ``(N, 4)`` ``(x1, y1, x2, y2)``.
        boxes2: ``(N, 4)``.

    Returns:
        ``(N,)``: ``|x1 - x1'| + |y1 - y1'| + |x2 - x2'| + |y2 - y2'|``.
    """
    return (boxes1 - as_tensor(boxes2, boxes1)).abs().sum(-1)


def _fit(
    P: Tensor, boxes_2d: Tensor, centers: Tensor, dims: Tensor, yaws: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """``-L1`` of the projected boxes to ``boxes_2d``, their validity and the projected boxes."""
    proj, valid = projected_box_2d(P, box3d_corners(centers, dims, yaws))
    return -box_l1_distance(proj, boxes_2d), valid, proj


@numpy_compatible
def refine_yaw(
    P: Tensor,
    boxes_2d: Tensor,
    centers: Tensor,
    dims: Tensor,
    yaws: Tensor,
    step: float = 0.3 * math.pi,
    min_step: float = 0.01,
    num_candidates: int = 25,
    max_iters: int = 1000,
) -> tuple[Tensor, Tensor]:
    """Post-hoc yaw refinement (M3D-RPN's ``hill_climb``), all boxes at once.

    The fit of a yaw is minus the L1 distance (:func:`box_l1_distance`) between ``boxes_2d``
    and the 2D box around the projected corners of the 3D box at that yaw (M3D-RPN's
    ``test_projection``). The climb, per box, from a start yaw and a first step: score
    ``yaw + step`` and ``yaw - step``; if neither improves the fit, halve the step; else move
    up if that improves the fit, beats the move down and keeps the box in front of the camera,
    else move down if that improves the fit and keeps the box in front, else halve the step;
    stop once the step is at most ``min_step``. Centre and size are not changed.

    ``num_candidates = 1`` is M3D-RPN's search: the climb starts at the predicted yaw with the
    first step ``step``. With ``num_candidates = K > 1``, K yaws evenly spaced over
    ``yaw +- step`` are scored first and the climb starts at the best of them with the grid
    spacing as its first step (a plain climb from a yaw 0.4 rad off can end in the local
    optimum of a near-mirror pose; the grid finds the right basin first). A box that reaches
    behind the camera at its predicted yaw (K = 1) or at every grid yaw is left as it is.

    Args:
        P: ``(3, 3)``, ``(3, 4)`` or ``(4, 4)`` projection of the image.
        boxes_2d: ``(N, 4)`` target 2D boxes.
        centers: ``(N, 3)`` 3D box centres (gravity centre).
        dims: ``(N, 3)`` ``(l, h, w)``.
        yaws: ``(N,)`` initial KITTI ``rotation_y``.
        step: M3D-RPN's first step ``step_r_init`` (0.3 pi); the grid's half-width.
        min_step: M3D-RPN's ``r_lim`` (0.01).
        num_candidates: yaws of the grid stage (1: no grid, M3D-RPN).
        max_iters: bound on the climb's rounds (each moves or halves every active box).

    Returns:
        (yaws ``(N,)`` wrapped to ``[-pi, pi)``; iou ``(N,)``: the 2D IoU of the final
        projected box with ``boxes_2d``, -1 where the box reaches behind the camera).
    """
    boxes_2d = as_tensor(boxes_2d, yaws).to(yaws)
    centers = as_tensor(centers, yaws).to(yaws)
    dims = as_tensor(dims, yaws).to(yaws)
    P = as_tensor(P, yaws).to(yaws)
    if num_candidates < 1:
        raise ValueError(f'refine_yaw: num_candidates must be >= 1, got {num_candidates}')
    n, k = yaws.shape[0], int(num_candidates)
    with torch.no_grad():
        yaw = yaws.detach().clone()
        if k > 1:
            offsets = torch.linspace(-step, step, k, dtype=yaw.dtype, device=yaw.device)
            cand = yaw[:, None] + offsets[None]  # (N, K)
            fits, valid, _ = _fit(
                P,
                boxes_2d.repeat_interleave(k, 0),
                centers.repeat_interleave(k, 0),
                dims.repeat_interleave(k, 0),
                cand.reshape(-1),
            )
            fits = torch.where(valid, fits, torch.full_like(fits, -math.inf)).view(n, k)
            pick = fits.argmax(dim=1)
            yaw = torch.where(valid.view(n, k).any(1), cand.gather(1, pick[:, None])[:, 0], yaw)
            first = 2 * step / (k - 1)
        else:
            first = step
        best, valid, _ = _fit(P, boxes_2d, centers, dims, yaw)
        steps = torch.where(valid, torch.full_like(yaw, first), torch.zeros_like(yaw))
        for _ in range(max_iters):
            active = steps > min_step
            if not bool(active.any()):
                break
            up, up_valid, _ = _fit(P, boxes_2d, centers, dims, yaw + steps)
            down, down_valid, _ = _fit(P, boxes_2d, centers, dims, yaw - steps)
            gain_up, gain_down = up - best > 0, down - best > 0
            go_up = active & gain_up & (up > down) & up_valid
            go_down = active & ~go_up & gain_down & down_valid
            yaw = torch.where(go_up, yaw + steps, torch.where(go_down, yaw - steps, yaw))
            best = torch.where(go_up, up, torch.where(go_down, down, best))
            steps = torch.where(active & ~go_up & ~go_down, steps / 2, steps)
        _, valid, proj = _fit(P, boxes_2d, centers, dims, yaw)
        lt = torch.maximum(proj[:, :2], boxes_2d[:, :2])
        rb = torch.minimum(proj[:, 2:], boxes_2d[:, 2:])
        inter = (rb - lt).clamp(min=0).prod(-1)
        union = (proj[:, 2:] - proj[:, :2]).prod(-1) + (boxes_2d[:, 2:] - boxes_2d[:, :2]).clamp(
            min=0
        ).prod(-1)
        iou = inter / (union - inter).clamp(min=1e-12)
    return wrap_angle(yaw), torch.where(valid, iou, torch.full_like(iou, -1.0))
