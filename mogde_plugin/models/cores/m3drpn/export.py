"""The ONNX part of the M3D-RPN core (:class:`~.head.MoGDEM3DRPNHead`).

Outputs: ``cls_logits`` ``(B, A (num_classes + 1), h, w)`` (anchor-major class logits) and
``deltas`` ``(B, 11 A, h, w)`` (field-major normalised deltas), as
:meth:`~.head.MoGDEM3DRPNHead.forward` returns them. Both towers are in the graph, the global
one and the depth-aware one (:class:`~.depth_aware_conv.BandedConv2d`: its row bands are cut
at trace time, from the exported map height, into constant row gathers). The anchors depend on
the input height and the feature-map size only, both fixed by the export; they are laid out
again in Python by the head's own :meth:`~.head.MoGDEM3DRPNHead.predict_by_feat`, with the
rest of the decoding (top anchors, 2D NMS, back-projection through the input image's camera,
yaw refinement) that has data-dependent shapes (metas: ``img_shape``, the network-input
camera, ``box_type_3d``).
"""

from __future__ import annotations

from collections.abc import Mapping

from mmengine.structures import InstanceData
from torch import Tensor

from ..export import OnnxCore, register_onnx_core
from .head import MoGDEM3DRPNHead

__all__ = ['M3DRPN_OUTPUTS', 'M3DRPNOnnxCore']

M3DRPN_OUTPUTS = ('cls_logits', 'deltas')


@register_onnx_core(MoGDEM3DRPNHead)
class M3DRPNOnnxCore(OnnxCore):
    """Exports a :class:`~.head.MoGDEM3DRPNHead` (see the module docstring)."""

    output_names = M3DRPN_OUTPUTS

    def forward(self, feats: tuple[Tensor, ...], cam2img: Tensor) -> tuple[Tensor, ...]:
        """``(cls_logits, deltas)`` on the head's feature level; ``cam2img`` is not needed."""
        return tuple(self.head.forward(feats))

    def decode(
        self, outputs: Mapping[str, Tensor], batch_img_metas: list[dict]
    ) -> list[InstanceData]:
        """The head's ``predict_by_feat`` on the two outputs."""
        return self.head.predict_by_feat(outputs['cls_logits'], outputs['deltas'], batch_img_metas)
