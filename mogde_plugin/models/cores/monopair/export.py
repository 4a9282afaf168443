"""The ONNX part of the MonoPair core (:class:`~.head.MoGDEMonoPairHead`).

Outputs: the raw branch maps (``heatmap`` logits, ``offset_2d``, ``size_2d``, ``offset_3d``,
``depth``, ``size_3d``, ``heading``, ``pair_heatmap`` logits, ``pair_offset``, each
``(B, C, h, w)``), then the head's whole batched inference
:meth:`~.head.MoGDEMonoPairHead.decode_batch` on the ``topk`` heatmap peaks with the input
``cam2img``: ``scores``, ``labels`` ``(B, K)``, ``boxes_3d`` ``(B, K, 7)``, ``centers_init``,
``centers_3d`` ``(B, K, 3)`` (before / after the pair adjustment), ``bboxes_2d``
``(B, K, 4)``, ``pairs`` ``(B, Q, 2)`` and ``pair_mask`` ``(B, Q)``, ``K = topk``,
``Q = K (K - 1) / 2``. Every shape is static: all ``i < j`` slots are candidate pairs and the
range-circle rule and the score thresholds are masks. The pair adjustment is in the graph too:
its ``3K x 3K`` least-squares system (float64) goes through the ``linalg_solve`` symbolic of
:func:`mogde_plugin.deployment.register_onnx_symbolics` (Gauss-Jordan elimination with
partial pivoting, unrolled). Decoded by the head's own
:meth:`~.head.MoGDEMonoPairHead.instances_from_decoded` (metas: ``box_type_3d``).
"""

from __future__ import annotations

from collections.abc import Mapping

from mmengine.structures import InstanceData
from torch import Tensor

from ..export import OnnxCore, register_onnx_core
from .head import MoGDEMonoPairHead

__all__ = ['MONOPAIR_DECODED', 'MONOPAIR_MAPS', 'MONOPAIR_OUTPUTS', 'MonoPairOnnxCore']

MONOPAIR_MAPS = (
    'heatmap',
    'offset_2d',
    'size_2d',
    'offset_3d',
    'depth',
    'size_3d',
    'heading',
    'pair_heatmap',
    'pair_offset',
)
MONOPAIR_DECODED = (
    'scores',
    'labels',
    'boxes_3d',
    'centers_init',
    'centers_3d',
    'bboxes_2d',
    'pairs',
    'pair_mask',
)
MONOPAIR_OUTPUTS = MONOPAIR_MAPS + MONOPAIR_DECODED


@register_onnx_core(MoGDEMonoPairHead)
class MonoPairOnnxCore(OnnxCore):
    """Exports a :class:`~.head.MoGDEMonoPairHead` (see the module docstring)."""

    output_names = MONOPAIR_OUTPUTS

    def __init__(self, head: MoGDEMonoPairHead) -> None:
        super().__init__(head)
        if set(head.branch_channels) != set(MONOPAIR_MAPS):
            raise NotImplementedError(
                f'ONNX export: MonoPair branches {sorted(head.branch_channels)}, expected '
                f'{sorted(MONOPAIR_MAPS)}'
            )

    def forward(self, feats: tuple[Tensor, ...], cam2img: Tensor) -> tuple[Tensor, ...]:
        """The branch maps, then :meth:`~.head.MoGDEMonoPairHead.decode_batch` with the head's
        ``test_cfg`` on them and ``cam2img`` ``(B, 3, 4)``."""
        (preds,) = self.head.forward(feats)
        decoded = self.head.decode_batch(preds, cam2img, self.head.test_cfg)
        return tuple(preds[name] for name in MONOPAIR_MAPS) + tuple(
            decoded[name] for name in MONOPAIR_DECODED
        )

    def decode(
        self, outputs: Mapping[str, Tensor], batch_img_metas: list[dict]
    ) -> list[InstanceData]:
        """The head's :meth:`~.head.MoGDEMonoPairHead.instances_from_decoded` on the decoded
        outputs, with the head's ``score_thr``."""
        decoded = {name: outputs[name] for name in MONOPAIR_DECODED}
        decoded['labels'] = decoded['labels'].long()
        return self.head.instances_from_decoded(
            decoded, batch_img_metas, self.head.test_cfg['score_thr']
        )
