"""The GUPNet box code: CenterNet heatmap targets at the projected 3D centre, 2D box, 3D offset,
depth, size offsets from class means and binned heading (encode), and its inverse (decode).

Units: every map and offset is in feature-map cells (input pixels / ``stride``); a cell ``j``
spans the continuous coordinates ``[j, j + 1)``, so an object belongs to cell
``floor(c / stride)``. The camera is the network input's
(:func:`mogde_plugin.structures.camera.network_input_projection`). Sizes are mmdet3d's
camera-box order ``(l, h, w)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from mmdet.models.utils.gaussian_target import gen_gaussian_target
from mmdet3d.registry import TASK_UTILS
from torch import Tensor

from mogde_plugin.geometry.angles import alpha_to_yaw, yaw_to_alpha
from mogde_plugin.geometry.box3d_coding import (
    decode_heading,
    geometric_depth,
    geometric_depth_log_variance,
    heading_to_bin,
    project,
    sum_log_variance,
    unproject,
)

from ..centernet_targets import KITTI_MEAN_SIZES, as_mean_sizes, centernet_radii, keypoints_in_map

__all__ = ['MoGDEGUPNetCoder', 'depth_bias_from_logit']


def depth_bias_from_logit(logit: Tensor) -> Tensor:
    """GUPNet's learned depth term ``1 / (sigmoid(x) + 1e-6) - 1`` in metres. ``(...)``."""
    return 1.0 / (torch.sigmoid(logit) + 1e-6) - 1.0


@TASK_UTILS.register_module()
class MoGDEGUPNetCoder:
    """Encoder / decoder of the GUPNet box code.

    Args:
        mean_sizes: ``(num_classes, 3)`` class mean sizes ``(l, h, w)`` in label order.
        stride: output stride of the feature map (input pixels per cell).
        num_heading_bins: bins of the observation angle alpha.
        min_overlap: IoU bound of the heatmap radius (:func:`centernet_gaussian_radius`).
        min_depth: objects nearer than this (m) get no target (GUPNet: 2 m).
        min_h2d: lower clamp of the 2D height in the geometric depth (input pixels).
    """

    def __init__(
        self,
        mean_sizes: Sequence[Sequence[float]] = KITTI_MEAN_SIZES,
        stride: int = 4,
        num_heading_bins: int = 12,
        min_overlap: float = 0.7,
        min_depth: float = 2.0,
        min_h2d: float = 1.0,
    ) -> None:
        self.mean_sizes = as_mean_sizes(mean_sizes, 'MoGDEGUPNetCoder')
        self.num_classes = self.mean_sizes.shape[0]
        self.stride = stride
        self.num_heading_bins = num_heading_bins
        self.min_overlap = min_overlap
        self.min_depth = min_depth
        self.min_h2d = min_h2d

    def _means(self, labels: Tensor, like: Tensor) -> Tensor:
        return self.mean_sizes.to(like)[labels]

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
        """Targets of one image.

        Objects whose projected 3D centre falls outside the feature map, nearer than
        ``min_depth`` or with a label outside ``[0, num_classes)`` get no target.

        Args:
            centers_3d: ``(M, 3)`` gravity centres in the camera frame (m).
            dims: ``(M, 3)`` sizes ``(l, h, w)`` (m).
            yaw: ``(M,)`` KITTI ``rotation_y``.
            labels: ``(M,)`` class indices.
            bboxes_2d: ``(M, 4)`` 2D boxes ``(x1, y1, x2, y2)`` in input pixels.
            cam2img: ``(3, 4)`` or ``(4, 4)`` projection of the input image.
            feat_size: ``(h, w)`` of the feature map.

        Returns:
            ``heatmap`` ``(num_classes, h, w)`` and, for the K kept objects: ``keep`` ``(M,)``
            bool; ``labels`` ``(K,)``; ``cells`` ``(K, 2)`` int64 ``(x, y)``; ``indices``
            ``(K,)`` ``y * w + x``; ``boxes_2d`` ``(K, 4)`` cells; ``offset_2d`` /
            ``size_2d`` / ``offset_3d`` ``(K, 2)`` cells; ``depth`` ``(K,)``; ``size_offset``
            ``(K, 3)``; ``heading_bin`` ``(K,)`` int64; ``heading_res`` ``(K,)``.
        """
        h, w = feat_size
        dtype = bboxes_2d.dtype if bboxes_2d.is_floating_point() else torch.float32
        P = torch.as_tensor(cam2img, dtype=dtype, device=centers_3d.device)[:3, :4]
        centers_3d, dims, yaw = centers_3d.to(dtype), dims.to(dtype), yaw.to(dtype)
        heatmap = centers_3d.new_zeros((self.num_classes, h, w))
        c3d = project(centers_3d, P) / self.stride
        cells = torch.floor(c3d)
        keep = keypoints_in_map(cells, labels, feat_size, self.num_classes) & (
            centers_3d[:, 2] >= self.min_depth
        )
        labels, cells, c3d = labels[keep].long(), cells[keep], c3d[keep]
        boxes = bboxes_2d[keep].to(dtype) / self.stride
        centers, dims, yaw = centers_3d[keep], dims[keep], yaw[keep]
        size_2d = boxes[:, 2:] - boxes[:, :2]
        c2d = (boxes[:, :2] + boxes[:, 2:]) / 2
        cells_int = cells.long()
        for k, radius in enumerate(centernet_radii(size_2d, self.min_overlap)):
            gen_gaussian_target(heatmap[labels[k]], cells_int[k].tolist(), radius)
        alpha = yaw_to_alpha(yaw, centers[:, 0], centers[:, 2])
        heading_bin, heading_res = heading_to_bin(alpha, self.num_heading_bins)
        return dict(
            heatmap=heatmap,
            keep=keep,
            labels=labels,
            cells=cells_int,
            indices=cells_int[:, 1] * w + cells_int[:, 0],
            boxes_2d=boxes,
            offset_2d=c2d - cells,
            size_2d=size_2d,
            offset_3d=c3d - cells,
            depth=centers[:, 2],
            size_offset=dims - self._means(labels, dims),
            heading_bin=heading_bin,
            heading_res=heading_res,
        )

    def decode_depth(
        self,
        depth_logit: Tensor,
        depth_log_variance: Tensor,
        h3d: Tensor,
        h3d_log_variance: Tensor,
        h2d: Tensor,
        focal: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """GUPNet's depth: geometric depth + learned bias, with the combined log-variance.

        ``z = f h3d / h2d + depth_bias_from_logit(x)``; the two terms are independent, so
        ``log Var z = logaddexp(s_net, s_geo)`` with ``s_geo`` from
        :func:`geometric_depth_log_variance`.

        Args:
            depth_logit, depth_log_variance: ``(N,)`` the depth branch's two outputs.
            h3d, h3d_log_variance: ``(N,)`` 3D height (m) and its log-variance.
            h2d: ``(N,)`` 2D box height (input pixels).
            focal: ``(N,)`` ``f_y`` of the input image.

        Returns:
            (depth, log_variance): ``(N,)`` each.
        """
        geo = geometric_depth(h3d, h2d, focal, self.min_h2d)
        geo_log_var = geometric_depth_log_variance(h3d_log_variance, h2d, focal, self.min_h2d)
        depth = geo + depth_bias_from_logit(depth_logit)
        return depth, sum_log_variance(depth_log_variance, geo_log_var)

    @staticmethod
    def decode_score(heat: Tensor, depth_log_variance: Tensor) -> Tensor:
        """GUPNet's detection score: the heatmap peak times the confidence of its depth.

        ``score = heat * exp(-sigma)`` with ``sigma = exp(s / 2)`` the standard deviation (m)
        of the depth and ``s`` its log-variance (:meth:`decode_depth`), as GUPNet's decoder.

        Args:
            heat: ``(...)`` sigmoid heatmap value of each peak.
            depth_log_variance: ``(...)`` ``log sigma_z^2`` of each peak's depth.

        Returns:
            ``(...)`` scores, in ``(0, heat]``.
        """
        return heat * torch.exp(-torch.exp(0.5 * depth_log_variance))

    def decode(
        self,
        labels: Tensor,
        cells: Tensor,
        offset_3d: Tensor,
        depth: Tensor,
        size_offset: Tensor,
        heading: Tensor,
        cam2img: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """3D boxes from the code.

        Args:
            labels: ``(N,)`` class indices.
            cells: ``(N, 2)`` ``(x, y)`` cells of the heatmap peaks.
            offset_3d: ``(N, 2)`` projected 3D centre minus cell (cells).
            depth: ``(N,)`` centre depth (m).
            size_offset: ``(N, 3)`` ``(l, h, w)`` minus the class means.
            heading: ``(N, 2 * num_heading_bins)`` bin logits, then per-bin residuals.
            cam2img: ``(N, 3|4, 4)`` projection of each object's input image.

        Returns:
            (centers_3d, dims, yaw): ``(N, 3)`` gravity centres, ``(N, 3)`` ``(l, h, w)``,
            ``(N,)`` yaw.
        """
        uv = (cells.to(offset_3d) + offset_3d) * self.stride
        centers = unproject(uv, depth, cam2img.to(offset_3d))
        dims = self._means(labels.long(), size_offset) + size_offset
        alpha = decode_heading(heading, self.num_heading_bins)
        yaw = alpha_to_yaw(alpha, centers[:, 0], centers[:, 2])
        return centers, dims, yaw
