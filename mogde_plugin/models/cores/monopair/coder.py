"""The MonoPair box code: CenterNet object keypoints at the 2D box centre with 2D offset and
size, the projected 3D centre as an offset from the keypoint's cell, depth, log-size ratios to
the class means and a binned observation angle; pair keypoints at the midpoint of the 2D
centres of each range-circle pair (:mod:`.pair_adjust`) with the pair's
3D offset in the midpoint's viewing frame.

Units: every map and offset is in feature-map cells (input pixels / ``stride``); a cell ``j``
spans the continuous coordinates ``[j, j + 1)``, so a point belongs to cell ``floor(c)``. The
camera is the network input's (:func:`mogde_plugin.structures.camera.network_input_projection`).
Sizes are mmdet3d's camera-box order ``(l, h, w)``; locations are gravity centres (the head
converts to KITTI's bottom centres).

Raw channels and what they decode to (``o`` the network output):

- depth ``z = exp(-o)``, which is MonoPair's ``1 / sigmoid(o) - 1`` written out;
- size ``(l, h, w) = mean[label] * exp(o)``;
- heading: ``num_heading_bins`` logits, then one residual per bin (:func:`heading_to_bin`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from mmdet.models.utils.gaussian_target import gen_gaussian_target
from mmdet3d.registry import TASK_UTILS
from torch import Tensor

from mogde_plugin.geometry.angles import alpha_to_yaw, yaw_to_alpha
from mogde_plugin.geometry.box3d_coding import decode_heading, heading_to_bin, project, unproject

from ..centernet_targets import KITTI_MEAN_SIZES, as_mean_sizes, centernet_radii, keypoints_in_map
from .pair_adjust import order_pairs, pair_offset_local, range_circle_pairs, upper_pairs

__all__ = ['MoGDEMonoPairCoder']


@TASK_UTILS.register_module()
class MoGDEMonoPairCoder:
    """Encoder / decoder of the MonoPair box and pair code.

    Args:
        mean_sizes: ``(num_classes, 3)`` class mean sizes ``(l, h, w)`` in label order.
        stride: output stride of the feature map (input pixels per cell).
        num_heading_bins: bins of the observation angle alpha.
        min_overlap: IoU bound of the heatmap radius (:func:`centernet_gaussian_radius`).
        pair_same_class: pairs only join objects of the same class.
    """

    def __init__(
        self,
        mean_sizes: Sequence[Sequence[float]] = KITTI_MEAN_SIZES,
        stride: int = 4,
        num_heading_bins: int = 4,
        min_overlap: float = 0.7,
        pair_same_class: bool = True,
    ) -> None:
        self.mean_sizes = as_mean_sizes(mean_sizes, 'MoGDEMonoPairCoder')
        self.num_classes = self.mean_sizes.shape[0]
        self.stride = stride
        self.num_heading_bins = num_heading_bins
        self.min_overlap = min_overlap
        self.pair_same_class = pair_same_class

    def _means(self, labels: Tensor, like: Tensor) -> Tensor:
        return self.mean_sizes.to(like)[labels.long()]

    def encode(
        self,
        centers_3d: Tensor,
        dims: Tensor,
        yaw: Tensor,
        labels: Tensor,
        bboxes_2d: Tensor,
        cam2img: Tensor,
        feat_size: tuple[int, int],
    ) -> dict[str, Tensor]:
        """Object and pair targets of one image.

        Objects whose 2D box centre falls outside the feature map, with depth <= 0 or with a
        label outside ``[0, num_classes)`` get no target and take no part in pairs.

        Args:
            centers_3d: ``(M, 3)`` gravity centres in the camera frame (m).
            dims: ``(M, 3)`` sizes ``(l, h, w)`` (m).
            yaw: ``(M,)`` KITTI ``rotation_y``.
            labels: ``(M,)`` class indices.
            bboxes_2d: ``(M, 4)`` 2D boxes ``(x1, y1, x2, y2)`` in input pixels.
            cam2img: ``(3, 4)`` or ``(4, 4)`` projection of the input image.
            feat_size: ``(h, w)`` of the feature map.

        Returns:
            Object targets (K kept objects): ``heatmap`` ``(num_classes, h, w)``, ``keep``
            ``(M,)`` bool, ``labels`` ``(K,)``, ``cells`` ``(K, 2)`` int64 ``(x, y)``,
            ``indices`` ``(K,)`` ``y * w + x``, ``centers_2d`` ``(K, 2)`` cells,
            ``offset_2d`` / ``size_2d`` / ``offset_3d`` ``(K, 2)`` cells, ``depth`` ``(K,)``,
            ``log_size`` ``(K, 3)``, ``heading_bin`` ``(K,)`` int64, ``heading_res`` ``(K,)``,
            ``centers_3d`` ``(K, 3)``, ``dims`` ``(K, 3)``, ``yaw`` ``(K,)``.
            Pair targets (Q pairs): ``pair_heatmap`` ``(1, h, w)``, ``pairs`` ``(Q, 2)``
            indices into the kept objects, ``pair_cells`` ``(Q, 2)``, ``pair_indices``
            ``(Q,)``, ``pair_offset`` ``(Q, 3)`` (m, midpoint viewing frame).
        """
        h, w = feat_size
        dtype = bboxes_2d.dtype if bboxes_2d.is_floating_point() else torch.float32
        device = bboxes_2d.device
        P = torch.as_tensor(cam2img, dtype=dtype, device=device)[:3, :4]
        centers_3d, dims, yaw = (t.to(device, dtype) for t in (centers_3d, dims, yaw))
        labels = labels.to(device).long()
        boxes = bboxes_2d.to(dtype) / self.stride
        c2d = (boxes[:, :2] + boxes[:, 2:]) / 2
        cells = torch.floor(c2d)
        keep = keypoints_in_map(cells, labels, feat_size, self.num_classes) & (centers_3d[:, 2] > 0)
        labels, cells, c2d, boxes = labels[keep], cells[keep], c2d[keep], boxes[keep]
        centers, dims, yaw = centers_3d[keep], dims[keep], yaw[keep]
        c3d = project(centers, P) / self.stride
        size_2d = boxes[:, 2:] - boxes[:, :2]
        cells_int = cells.long()
        heatmap = boxes.new_zeros((self.num_classes, h, w))
        radii = centernet_radii(size_2d, self.min_overlap)
        for k, radius in enumerate(radii):  # training targets only
            gen_gaussian_target(heatmap[labels[k]], cells_int[k].tolist(), radius)
        alpha = yaw_to_alpha(yaw, centers[:, 0], centers[:, 2])
        heading_bin, heading_res = heading_to_bin(alpha, self.num_heading_bins)

        # pairs: range circle on the 2D centres, keypoint at their midpoint
        adjacency = range_circle_pairs(c2d, labels=labels if self.pair_same_class else None)
        slots, mask = upper_pairs(adjacency)
        pairs = order_pairs(slots[mask], c2d)
        pair_c2d = 0.5 * (c2d[pairs[:, 0]] + c2d[pairs[:, 1]])
        pair_cells = torch.floor(pair_c2d).long()
        pair_heatmap = boxes.new_zeros((1, h, w))
        for (i, j), cell in zip(pairs.tolist(), pair_cells.tolist()):
            gen_gaussian_target(pair_heatmap[0], cell, min(radii[i], radii[j]))
        return dict(
            heatmap=heatmap,
            keep=keep,
            labels=labels,
            cells=cells_int,
            indices=cells_int[:, 1] * w + cells_int[:, 0],
            centers_2d=c2d,
            offset_2d=c2d - cells,
            size_2d=size_2d,
            offset_3d=c3d - cells,
            depth=centers[:, 2],
            log_size=torch.log(dims / self._means(labels, dims)),
            heading_bin=heading_bin,
            heading_res=heading_res,
            centers_3d=centers,
            dims=dims,
            yaw=yaw,
            pair_heatmap=pair_heatmap,
            pairs=pairs,
            pair_cells=pair_cells,
            pair_indices=pair_cells[:, 1] * w + pair_cells[:, 0],
            pair_offset=pair_offset_local(centers[pairs[:, 0]], centers[pairs[:, 1]]),
        )

    @staticmethod
    def decode_depth(raw: Tensor) -> Tensor:
        """Depth (m) from the depth channel: ``exp(-raw)``. ``(...)``."""
        return torch.exp(-raw)

    @staticmethod
    def encode_depth(depth: Tensor) -> Tensor:
        """Inverse of :meth:`decode_depth`: ``-log(depth)``. ``(...)``."""
        return -torch.log(depth)

    def decode(
        self,
        labels: Tensor,
        cells: Tensor,
        offset_2d: Tensor,
        size_2d: Tensor,
        offset_3d: Tensor,
        depth_raw: Tensor,
        log_size: Tensor,
        heading: Tensor,
        cam2img: Tensor,
    ) -> dict[str, Tensor]:
        """Boxes from the code, for any leading shape ``(...)`` (e.g. ``(B, K)``).

        Args:
            labels: ``(...)`` class indices.
            cells: ``(..., 2)`` ``(x, y)`` cells of the heatmap peaks.
            offset_2d: ``(..., 2)`` 2D box centre minus cell (cells).
            size_2d: ``(..., 2)`` 2D box ``(w, h)`` (cells).
            offset_3d: ``(..., 2)`` projected 3D centre minus cell (cells).
            depth_raw: ``(...)`` depth channel.
            log_size: ``(..., 3)`` ``log((l, h, w) / mean)``.
            heading: ``(..., 2 * num_heading_bins)`` bin logits, then per-bin residuals.
            cam2img: ``(..., 3|4, 4)`` projection of each object's input image (broadcast).

        Returns:
            ``centers_2d`` ``(..., 2)`` cells, ``bboxes_2d`` ``(..., 4)`` input pixels,
            ``centers_3d`` ``(..., 3)`` gravity centres, ``dims`` ``(..., 3)`` ``(l, h, w)``,
            ``yaw`` ``(...)``, ``depth`` ``(...)``.
        """
        cells = cells.to(offset_3d)
        c2d = cells + offset_2d
        half = 0.5 * size_2d
        bboxes_2d = torch.cat([c2d - half, c2d + half], dim=-1) * self.stride
        uv = (cells + offset_3d) * self.stride
        depth = self.decode_depth(depth_raw)
        centers = unproject(uv, depth, cam2img.to(offset_3d))
        dims = self._means(labels, log_size) * torch.exp(log_size)
        alpha = decode_heading(heading, self.num_heading_bins)
        yaw = alpha_to_yaw(alpha, centers[..., 0], centers[..., 2])
        return dict(
            centers_2d=c2d,
            bboxes_2d=bboxes_2d,
            centers_3d=centers,
            dims=dims,
            yaw=yaw,
            depth=depth,
        )
