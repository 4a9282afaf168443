"""The ONNX part of the SMOKE core (mmdet3d's ``SMOKEMono3DHead``): outputs ``cls_score``
``(B, classes, h, w)`` (after the head's sigmoid) and ``bbox_pred`` ``(B, 8, h, w)``, as
``SMOKEMono3DHead.forward`` returns them; decoded by the head's own ``predict_by_feat``
(metas: ``cam2img``, ``trans_mat``, ``box_type_3d``)."""

from __future__ import annotations

from collections.abc import Mapping

from mmdet3d.models.dense_heads import SMOKEMono3DHead
from mmengine.structures import InstanceData
from torch import Tensor

from ..export import OnnxCore, register_onnx_core

__all__ = ['SMOKE_OUTPUTS', 'SMOKEOnnxCore']

SMOKE_OUTPUTS = ('cls_score', 'bbox_pred')


@register_onnx_core(SMOKEMono3DHead)
class SMOKEOnnxCore(OnnxCore):
    """Exports a ``SMOKEMono3DHead`` (see the module docstring)."""

    output_names = SMOKE_OUTPUTS

    def forward(self, feats: tuple[Tensor, ...], cam2img: Tensor) -> tuple[Tensor, ...]:
        """``(cls_score, bbox_pred)`` of the first level; ``cam2img`` is not needed."""
        cls_scores, bbox_preds = self.head.forward(feats)
        return cls_scores[0], bbox_preds[0]

    def decode(
        self, outputs: Mapping[str, Tensor], batch_img_metas: list[dict]
    ) -> list[InstanceData]:
        """The head's ``predict_by_feat`` on the two outputs."""
        return self.head.predict_by_feat(
            [outputs['cls_score']], [outputs['bbox_pred']], batch_img_metas
        )
