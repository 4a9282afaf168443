"""The ONNX part of the GUPNet core (:class:`~.head.MoGDEGUPNetHead`).

Outputs: the dense maps (``heatmap`` logits, ``offset_2d``, ``size_2d``) and the RoI stage on
the head's ``topk`` heatmap peaks (a fixed count, so the graph has static shapes):
``topk_scores``, ``topk_labels``, ``topk_cells`` (x, y), ``topk_boxes`` (cells) and the RoI
outputs ``depth``, ``depth_log_var``, ``offset_3d``, ``size_offset``, ``h3d_log_var``,
``heading``; decoded by the head's own :meth:`~.head.MoGDEGUPNetHead.boxes_from_rois`.

mmcv's ``RoIAlign`` symbolic is written for ONNX opsets below 13 (``Squeeze`` with an ``axes``
attribute, the half-pixel offset subtracted by hand), and the pose head's ``grid_sample`` needs
opset >= 16, where ONNX ``RoiAlign`` applies the half-pixel offset itself
(``coordinate_transformation_mode='half_pixel'``, the default): mmcv's symbolic would shift
every box twice. The export therefore runs the same mmcv kernel behind a symbolic written for
opset 16 (``aligned=True``, adaptive sampling).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from mmengine.structures import InstanceData
from torch import Tensor, nn

from mogde_plugin.structures.camera import network_input_projection

from ..export import OnnxCore, register_onnx_core
from .head import MoGDEGUPNetHead

__all__ = ['GUPNET_OUTPUTS', 'GUPNetOnnxCore']

GUPNET_OUTPUTS = (
    'heatmap',
    'offset_2d',
    'size_2d',
    'topk_scores',
    'topk_labels',
    'topk_cells',
    'topk_boxes',
    'depth',
    'depth_log_var',
    'offset_3d',
    'size_offset',
    'h3d_log_var',
    'heading',
)
#: the RoI outputs among them, and the trailing shape of each per peak
_ROI_OUTPUTS = dict(
    depth=(),
    depth_log_var=(),
    offset_3d=(2,),
    size_offset=(3,),
    h3d_log_var=(),
    heading=(-1,),
)


class _RoIAlignOpset16(torch.autograd.Function):
    """mmcv's aligned RoIAlign in PyTorch; ONNX ``RoiAlign`` (opset 16, half-pixel) in export."""

    @staticmethod
    def forward(
        ctx: Any,
        feat: Tensor,
        rois: Tensor,
        output_size: tuple[int, int],
        spatial_scale: float,
        sampling_ratio: int,
    ) -> Tensor:
        from mmcv.ops import roi_align

        return roi_align(feat, rois, output_size, spatial_scale, sampling_ratio, 'avg', True)

    @staticmethod
    def symbolic(
        g: Any,
        feat: Any,
        rois: Any,
        output_size: tuple[int, int],
        spatial_scale: float,
        sampling_ratio: int,
    ) -> Any:
        """ONNX: ``RoiAlign(feat, rois[:, 1:], int64(rois[:, 0]))``, half-pixel coordinates."""
        from torch.onnx import TensorProtoDataType

        idx = g.op('Gather', rois, g.op('Constant', value_t=torch.tensor(0)), axis_i=1)
        idx = g.op('Cast', idx, to_i=TensorProtoDataType.INT64)
        boxes = g.op('Gather', rois, g.op('Constant', value_t=torch.tensor([1, 2, 3, 4])), axis_i=1)
        return g.op(
            'RoiAlign',
            feat,
            boxes,
            idx,
            coordinate_transformation_mode_s='half_pixel',
            mode_s='avg',
            output_height_i=output_size[0],
            output_width_i=output_size[1],
            sampling_ratio_i=max(0, sampling_ratio),
            spatial_scale_f=spatial_scale,
        )


class _ExportableRoIAlign(nn.Module):
    """Stands in for an mmcv ``RoIAlign(aligned=True, pool_mode='avg')`` during export."""

    def __init__(self, mmcv_roi_align: nn.Module) -> None:
        super().__init__()
        if not mmcv_roi_align.aligned or mmcv_roi_align.pool_mode != 'avg':
            raise NotImplementedError('ONNX export: only aligned average RoIAlign is supported')
        self.output_size = tuple(int(v) for v in mmcv_roi_align.output_size)
        self.spatial_scale = float(mmcv_roi_align.spatial_scale)
        self.sampling_ratio = int(mmcv_roi_align.sampling_ratio)

    def forward(self, feat: Tensor, rois: Tensor) -> Tensor:
        """``feat (B, C, h, w)``, ``rois (N, 5)`` (batch, x1, y1, x2, y2) -> ``(N, C, k, k)``."""
        return _RoIAlignOpset16.apply(
            feat, rois, self.output_size, self.spatial_scale, self.sampling_ratio
        )


@register_onnx_core(MoGDEGUPNetHead)
class GUPNetOnnxCore(OnnxCore):
    """Exports a :class:`~.head.MoGDEGUPNetHead` (see the module docstring)."""

    output_names = GUPNET_OUTPUTS

    def __init__(self, head: MoGDEGUPNetHead) -> None:
        super().__init__(head)
        self.roi_align = _ExportableRoIAlign(head.roi_align)

    def forward(self, feats: tuple[Tensor, ...], cam2img: Tensor) -> tuple[Tensor, ...]:
        """The dense outputs and the RoI stage on the ``topk`` peaks of each image.

        Returns:
            the outputs of :data:`GUPNET_OUTPUTS`: the dense maps ``(B, ., h, w)``, then per
            peak ``(B, k, ...)``: scores, labels, cells ``(B, k, 2)``, boxes ``(B, k, 4)``
            and the RoI outputs of :meth:`~.head.MoGDEGUPNetHead.roi_forward`.
        """
        head = self.head
        heatmap, offset_2d, size_2d, feat = head.forward(feats)
        peaks = head.select_peaks(heatmap, offset_2d, size_2d, head.test_cfg)
        bsz = heatmap.shape[0]
        k = peaks['scores'].shape[0] // bsz
        proj = cam2img.index_select(0, peaks['batch_idx'])
        mmcv_roi_align = head.roi_align
        head.roi_align = self.roi_align
        try:
            roi = head.roi_forward(feat, peaks['batch_idx'], peaks['boxes'], peaks['labels'], proj)
        finally:
            head.roi_align = mmcv_roi_align
        return (
            heatmap,
            offset_2d,
            size_2d,
            peaks['scores'].reshape(bsz, k),
            peaks['labels'].reshape(bsz, k),
            peaks['cells'].reshape(bsz, k, 2),
            peaks['boxes'].reshape(bsz, k, 4),
        ) + tuple(roi[name].reshape(bsz, k, *shape) for name, shape in _ROI_OUTPUTS.items())

    def decode(
        self, outputs: Mapping[str, Tensor], batch_img_metas: list[dict]
    ) -> list[InstanceData]:
        """The head's :meth:`~.head.MoGDEGUPNetHead.boxes_from_rois` on the peak outputs
        (metas: the network-input camera, ``box_type_3d``)."""
        bsz, k = outputs['topk_scores'].shape
        b = torch.arange(bsz).repeat_interleave(k)
        peaks = dict(
            batch_idx=b,
            scores=outputs['topk_scores'].reshape(-1),
            labels=outputs['topk_labels'].reshape(-1).long(),
            cells=outputs['topk_cells'].reshape(-1, 2).long(),
        )
        roi = {name: outputs[name].reshape(bsz * k, *shape) for name, shape in _ROI_OUTPUTS.items()}
        P = network_input_projection(
            batch_img_metas, outputs['depth'].dtype, down_ratio=self.head.stride
        )[b]
        return self.head.boxes_from_rois(
            peaks, roi, P, batch_img_metas, self.head.test_cfg['score_thr']
        )
