"""An M3D-RPN-style head: 2D-3D region proposals on anchors with 3D priors, depth-aware.

On a stride-s feature map (B, C, H, W) the head predicts, for each of the A anchors of every
cell, class scores (``num_classes`` + background, softmax) and 11 regression deltas (2D box,
projected 3D centre, depth, 3D size, observation angle; :mod:`.anchors`).
As in M3D-RPN two towers read the features, a global one (3x3 conv + ReLU + 1x1 outputs) and a
depth-aware one (the same with a kernel per horizontal band of rows,
:class:`~.depth_aware_conv.BandedConv2d`), and each output group
(classes, and each of the 11 deltas) blends the two with its own learned weight. With
``depth_aware`` off only the global tower runs (M3D-RPN's warm-up model);
:meth:`MoGDEM3DRPNHead.init_depth_aware_from_global` starts the depth-aware stage from it.

Training (M3D-RPN's ``RPN_3D_loss``, :mod:`.sampling`): objects of an ignore class (negative
label), of low visibility (``attr_labels``: KITTI occlusion state, -1 not recorded) or low
height are ignore regions; anchors are assigned to the other objects by 2D IoU
(:func:`~.anchors.assign_anchors`), background anchors mostly inside an ignore region are
dropped; per image a fixed share of the anchors is sampled, the hardest first; an image
without any target object is left out. Classification is softmax cross-entropy over the
sampled anchors, foreground weighted to ``fg_fraction`` of the total, each sample's loss
clipped at ``max_cls_loss``, averaged over the samples; the 2D loss is ``-log IoU`` of the
decoded 2D box with its object's box, the 3D loss smooth-L1 on the 7 normalised 3D deltas
(summed over the deltas), both averaged over the sampled foreground anchors.

Inference: the best foreground class per anchor, the ``nms_pre`` best anchors scoring above
``score_thr`` decoded, 2D NMS, ``max_per_img`` kept, the 3D centre back-projected through the
input image's camera, yaw from the observation angle, then optionally the yaw refinement
(:func:`~.anchors.refine_yaw`: the projected 3D box fitted to the 2D box in L1). Predictions
are ``box_type_3d`` (``CameraInstance3DBoxes``) in the camera frame of the labels.

Metas read: ``img_shape`` (the anchor sizes are fractions of its height), the projection of
the network's input image (:func:`mogde_plugin.structures.camera.network_input_cam2img`),
``box_type_3d``.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from mmcv.ops import batched_nms
from mmdet3d.registry import MODELS, TASK_UTILS
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import ConfigType, OptConfigType, OptMultiConfig
from mmengine.model import BaseModule
from mmengine.structures import InstanceData
from torch import Tensor, nn

from mogde_plugin.geometry.angles import yaw_to_alpha
from mogde_plugin.structures.camera import image_name, network_input_cam2img

from .anchor_coder import MoGDEM3DRPNAnchorCoder  # noqa: F401  (registers it)
from .anchors import DELTA_FIELDS, assign_anchors, box_ioa, box_iou, refine_yaw
from .depth_aware_conv import BandedConv2d, DepthAwareConv2d
from .sampling import foreground_weight, hardest, ignored_objects, sample_counts

__all__ = ['MoGDEM3DRPNHead']

#: M3D-RPN's training settings (scripts/config/kitti_3d_multi_main.py), under the names of
#: this head (M3D-RPN's: fg_thresh, bg_thresh_hi, best_thresh, ign_thresh, box_samples,
#: fg_fraction, min_gt_vis, min_gt_h / test_scale, the clamp of its classification loss)
TRAIN_DEFAULTS = dict(
    fg_iou=0.5,
    bg_iou=0.5,
    best_iou=0.35,
    ignore_ioa=0.5,
    box_samples=0.2,
    fg_fraction=0.2,
    min_visibility=0.65,
    min_height=0.0625,
    max_cls_loss=2000.0,
)
#: M3D-RPN's test settings (nms_topN_pre, nms_thres, nms_topN_post, its 0.75 output threshold,
#: hill climbing) and the yaw refinement's grid (1: M3D-RPN's plain climb)
TEST_DEFAULTS = dict(
    score_thr=0.75,
    nms_pre=3000,
    nms_thr=0.4,
    max_per_img=40,
    class_agnostic_nms=True,
    refine_yaw=True,
    yaw_candidates=25,
)
NUM_DELTAS = len(DELTA_FIELDS)
_DEFAULT_LOSS_CLS = dict(type='mmdet.CrossEntropyLoss', use_sigmoid=False, loss_weight=1.0)
_DEFAULT_LOSS_BBOX_2D = dict(type='mmdet.IoULoss', mode='log', eps=1e-6, loss_weight=1.0)
_DEFAULT_LOSS_BBOX_3D = dict(type='mmdet.SmoothL1Loss', beta=1.0, loss_weight=1.0)


def _settings(given: Any, defaults: dict, what: str) -> dict:
    """``defaults`` updated by ``given``; an unknown key is an error naming it."""
    given = dict(given or {})
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise KeyError(
            f'MoGDEM3DRPNHead: unknown {what} keys {unknown} (known: {sorted(defaults)})'
        )
    return {**defaults, **given}


@MODELS.register_module()
class MoGDEM3DRPNHead(BaseModule):
    """M3D-RPN-style anchor head with depth-aware convolution (see the module docstring).

    Args:
        num_classes: foreground classes.
        in_channels: channels of the input feature map.
        bbox_coder: config of the anchor coder (``MoGDEM3DRPNAnchorCoder`` with the anchor
            priors fragment and the stride).
        feat_channels: channels of each tower's 3x3 layer (512 in M3D-RPN).
        num_bands: row bands of the depth-aware tower (32 in M3D-RPN; the feature map needs at
            least that many rows).
        depth_aware: run the depth-aware tower (off: M3D-RPN's warm-up model, global tower
            only). Saved with the weights (the module's extra state).
        loss_cls: classification loss over ``num_classes + 1`` (background last), called with
            per-sample weights and ``reduction_override='none'``; default softmax
            cross-entropy (``mmdet.CrossEntropyLoss``).
        loss_bbox_2d: loss of the decoded 2D boxes against the objects' boxes; default
            M3D-RPN's ``-log IoU`` (``mmdet.IoULoss`` with ``mode='log'``).
        loss_bbox_3d: loss of the 7 normalised 3D deltas; default ``mmdet.SmoothL1Loss`` with
            ``beta=1``.
        feat_level: which input feature map the head reads.
        train_cfg: :data:`TRAIN_DEFAULTS` keys: ``fg_iou``, ``bg_iou``, ``best_iou``,
            ``ignore_ioa`` (anchor assignment), ``box_samples``, ``fg_fraction`` (sampling and
            weights), ``min_visibility``, ``min_height`` (ignored objects; the height in input
            image heights), ``max_cls_loss``.
        test_cfg: :data:`TEST_DEFAULTS` keys: ``score_thr``, ``nms_pre``, ``nms_thr``,
            ``max_per_img``, ``class_agnostic_nms``, ``refine_yaw``, ``yaw_candidates``.
        init_cfg: mmengine init config.
    """

    def __init__(
        self,
        num_classes: int,
        in_channels: int,
        bbox_coder: ConfigType,
        feat_channels: int = 512,
        num_bands: int = 32,
        depth_aware: bool = True,
        loss_cls: OptConfigType = None,
        loss_bbox_2d: OptConfigType = None,
        loss_bbox_3d: OptConfigType = None,
        feat_level: int = 0,
        train_cfg: OptConfigType = None,
        test_cfg: OptConfigType = None,
        init_cfg: OptMultiConfig = None,
    ) -> None:
        super().__init__(init_cfg=init_cfg)
        self.num_classes = num_classes
        self.bbox_coder = TASK_UTILS.build(bbox_coder)
        self.num_anchors = self.bbox_coder.num_anchors
        self.feat_level = feat_level
        self.depth_aware = bool(depth_aware)
        self.train_cfg = _settings(train_cfg, TRAIN_DEFAULTS, 'train_cfg')
        self.test_cfg = _settings(test_cfg, TEST_DEFAULTS, 'test_cfg')
        A = self.num_anchors
        self.prop_global = nn.Conv2d(in_channels, feat_channels, 3, padding=1)
        self.prop_banded = BandedConv2d(in_channels, feat_channels, 3, num_bands)
        self.outputs = DepthAwareConv2d(
            feat_channels,
            A * (num_classes + 1) + A * NUM_DELTAS,
            kernel_size=1,
            num_bands=num_bands,
            blend_groups=[A * (num_classes + 1)] + [A] * NUM_DELTAS,
        )
        self.loss_cls = MODELS.build(loss_cls or _DEFAULT_LOSS_CLS)
        self.loss_bbox_2d = MODELS.build(loss_bbox_2d or _DEFAULT_LOSS_BBOX_2D)
        self.loss_bbox_3d = MODELS.build(loss_bbox_3d or _DEFAULT_LOSS_BBOX_3D)

    def init_weights(self) -> None:
        """Small normal init of the output layers (mmengine's default elsewhere)."""
        super().init_weights()
        for conv in (self.outputs.global_conv, self.outputs.banded_conv.conv):
            nn.init.normal_(conv.weight, std=0.01)
            nn.init.zeros_(conv.bias)

    @torch.no_grad()
    def init_depth_aware_from_global(self) -> None:
        """Start M3D-RPN's depth-aware stage from the warm-up model: every band of both banded
        layers gets the kernel of its global twin, every blend weight its initial value, and
        ``depth_aware`` is switched on."""
        self.prop_banded.copy_from(self.prop_global)
        self.outputs.banded_from_global()
        self.depth_aware = True

    def get_extra_state(self) -> dict:
        """``{'depth_aware': bool}``, saved with the weights."""
        return dict(depth_aware=self.depth_aware)

    def set_extra_state(self, state: dict) -> None:
        """Restore :meth:`get_extra_state`'s dict."""
        self.depth_aware = bool(state['depth_aware'])

    # ------------------------------------------------------------------ forward
    def forward(self, feats: tuple[Tensor, ...] | list[Tensor]) -> tuple[Tensor, Tensor]:
        """Raw outputs on ``feats[feat_level]`` (B, C, H, W).

        Returns:
            (cls ``(B, A (num_classes + 1), H, W)``, anchor-major; deltas
            ``(B, 11 A, H, W)``, field-major: channel ``f A + a`` is delta ``f`` of anchor a).
        """
        x = feats[self.feat_level]
        prop = F.relu(self.prop_global(x))
        if self.depth_aware:
            out = self.outputs(prop, F.relu(self.prop_banded(x)))
        else:
            out = self.outputs.global_conv(prop)
        n_cls = self.num_anchors * (self.num_classes + 1)
        return out[:, :n_cls], out[:, n_cls:]

    def _flatten(self, cls: Tensor, deltas: Tensor) -> tuple[Tensor, Tensor]:
        """``(B, H W A, num_classes + 1)`` and ``(B, H W A, 11)`` in the anchor-grid order."""
        B, _, H, W = cls.shape
        A = self.num_anchors
        cls = cls.view(B, A, self.num_classes + 1, H, W).permute(0, 3, 4, 1, 2)
        deltas = deltas.view(B, NUM_DELTAS, A, H, W).permute(0, 3, 4, 2, 1)
        return cls.reshape(B, H * W * A, -1), deltas.reshape(B, H * W * A, NUM_DELTAS)

    def _anchors(self, meta: dict, feat_hw: tuple[int, int], device) -> tuple[Tensor, Tensor]:
        img_h = float(meta['img_shape'][0])
        return self.bbox_coder.grid(*feat_hw, img_h, device)

    # --------------------------------------------------------------------- loss
    def loss(self, feats: tuple[Tensor, ...], batch_data_samples: SampleList) -> dict:
        """Classification, 2D and 3D losses of a batch (see the module docstring)."""
        cls, deltas = self(feats)
        feat_hw = tuple(cls.shape[-2:])
        cls, deltas = self._flatten(cls, deltas)
        probs = cls.detach().float().softmax(-1)
        cfg = self.train_cfg
        bg_label = self.num_classes
        fg_logits, fg_labels, bg_logits = [], [], []
        pred_2d, tgt_2d, pred_3d, tgt_3d = [], [], [], []
        for i, sample in enumerate(batch_data_samples):
            meta = sample.metainfo
            anchors, priors = self._anchors(meta, feat_hw, cls.device)
            gt3d = sample.gt_instances_3d
            boxes_2d = sample.gt_instances.bboxes.to(anchors)
            if len(boxes_2d) != len(gt3d.bboxes_3d):
                raise ValueError(
                    f'MoGDEM3DRPNHead: {image_name(meta, i)} has {len(boxes_2d)} 2D and '
                    f'{len(gt3d.bboxes_3d)} 3D boxes; the head needs one of each per object'
                )
            labels = gt3d.labels_3d.to(anchors.device).long()
            occluded = (
                gt3d.attr_labels.to(labels)
                if 'attr_labels' in gt3d
                else torch.full_like(labels, -1)
            )
            ignored = ignored_objects(
                labels,
                occluded,
                boxes_2d[:, 3] - boxes_2d[:, 1],
                float(meta['img_shape'][0]),
                cfg['min_visibility'],
                cfg['min_height'],
            )
            targets = torch.nonzero(~ignored)[:, 0]
            if not len(targets):  # M3D-RPN leaves such an image out
                continue
            assigned = assign_anchors(
                box_iou(anchors, boxes_2d[targets]),
                cfg['fg_iou'],
                cfg['bg_iou'],
                cfg['best_iou'],
                ignore_ioa=box_ioa(anchors, boxes_2d[ignored]),
                ignore_thr=cfg['ignore_ioa'],
            )
            fg = torch.nonzero(assigned >= 0)[:, 0]
            bg = torch.nonzero(assigned == -1)[:, 0]
            n_fg, n_bg = sample_counts(
                len(anchors), len(fg), len(bg), cfg['box_samples'], cfg['fg_fraction']
            )
            fg_label = labels[targets[assigned[fg]]]
            fg = hardest(fg, probs[i, fg, fg_label], n_fg)
            bg = hardest(bg, probs[i, bg, bg_label], n_bg)
            gt = targets[assigned[fg]]
            fg_logits.append(cls[i, fg])
            fg_labels.append(labels[gt])
            bg_logits.append(cls[i, bg])
            if not len(fg):
                continue
            boxes_3d = gt3d.bboxes_3d.to(anchors.device)
            centre = boxes_3d.gravity_center.to(anchors)[gt]
            yaw = boxes_3d.yaw.to(anchors)[gt]
            target = self.bbox_coder.encode(
                anchors[fg],
                priors[fg],
                boxes_2d[gt],
                gt3d.centers_2d.to(anchors)[gt],
                gt3d.depths.to(anchors)[gt],
                boxes_3d.dims.to(anchors)[gt],
                yaw_to_alpha(yaw, centre[:, 0], centre[:, 2]),
            )
            decoded_2d = self.bbox_coder.decode(anchors[fg], priors[fg], deltas[i, fg])[0]
            pred_2d.append(decoded_2d)
            tgt_2d.append(boxes_2d[gt])
            pred_3d.append(deltas[i, fg, 4:])
            tgt_3d.append(target[:, 4:])
        num_fg = sum(len(x) for x in fg_logits)
        num_bg = sum(len(x) for x in bg_logits)
        zero = deltas.sum() * 0 + cls.sum() * 0  # no sample: zero, but keep the graph
        if num_fg + num_bg == 0:
            return dict(loss_cls=zero, loss_bbox_2d=zero, loss_bbox_3d=zero)
        fg_w = foreground_weight(num_fg, num_bg, cfg['fg_fraction']) if num_fg else 1.0
        logits = torch.cat(fg_logits + bg_logits)
        bg_labels = torch.full((num_bg,), bg_label, dtype=torch.long, device=logits.device)
        target_labels = torch.cat([*fg_labels, bg_labels])
        weights = torch.cat([logits.new_full((num_fg,), fg_w), logits.new_ones(num_bg)])
        per_sample = self.loss_cls(logits, target_labels, weights, reduction_override='none')
        loss_cls = per_sample.clamp(min=0, max=cfg['max_cls_loss']).mean()
        if num_fg:
            n = float(num_fg)
            loss_2d = self.loss_bbox_2d(torch.cat(pred_2d), torch.cat(tgt_2d), avg_factor=n)
            pred, tgt = torch.cat(pred_3d), torch.cat(tgt_3d).to(deltas.dtype)
            loss_3d = self.loss_bbox_3d(pred, tgt, avg_factor=n)
        else:
            loss_2d = loss_3d = zero
        return dict(loss_cls=loss_cls, loss_bbox_2d=loss_2d, loss_bbox_3d=loss_3d)

    # ------------------------------------------------------------------ predict
    def predict(
        self, feats: tuple[Tensor, ...], batch_data_samples: SampleList, rescale: bool = True
    ) -> list[InstanceData]:
        """3D detections per image (``bboxes_3d``, ``scores_3d``, ``labels_3d``).

        ``rescale`` has no effect: the 3D boxes are in the labels' camera frame whatever the
        input resolution.
        """
        cls, deltas = self(feats)
        return self.predict_by_feat(cls, deltas, [s.metainfo for s in batch_data_samples])

    def predict_by_feat(
        self, cls: Tensor, deltas: Tensor, batch_img_metas: list[dict]
    ) -> list[InstanceData]:
        """Post-processing of the raw outputs of :meth:`forward` (one InstanceData per image).

        Args:
            cls: ``(B, A (num_classes + 1), H, W)`` class logits.
            deltas: ``(B, 11 A, H, W)`` normalised deltas.
            batch_img_metas: one meta dict per image.
        """
        feat_hw = tuple(cls.shape[-2:])
        cls, deltas = self._flatten(cls, deltas)
        probs = cls.float().softmax(-1)[..., : self.num_classes]
        return [
            self._predict_one(probs[i], deltas[i].float(), meta, feat_hw, i)
            for i, meta in enumerate(batch_img_metas)
        ]

    def _predict_one(
        self, probs: Tensor, deltas: Tensor, meta: dict, feat_hw: tuple[int, int], index: int
    ) -> InstanceData:
        cfg = self.test_cfg
        anchors, priors = self._anchors(meta, feat_hw, probs.device)
        scores, labels = probs.max(-1)
        top = scores.topk(min(int(cfg['nms_pre']), len(scores))).indices
        top = top[scores[top] > cfg['score_thr']]
        boxes_2d, centers_2d, depths, dims, alphas = self.bbox_coder.decode(
            anchors[top], priors[top], deltas[top]
        )
        scores, labels = scores[top], labels[top]
        if len(top):
            _, keep = batched_nms(
                boxes_2d,
                scores,
                labels,
                dict(
                    type='nms',
                    iou_threshold=cfg['nms_thr'],
                    class_agnostic=cfg['class_agnostic_nms'],
                ),
            )
            keep = keep[: int(cfg['max_per_img'])]
        else:
            keep = top
        P = torch.from_numpy(network_input_cam2img(meta, index)).to(boxes_2d)
        boxes = self.bbox_coder.decode_boxes_3d(
            centers_2d[keep], depths[keep], dims[keep], alphas[keep], P
        )
        if cfg['refine_yaw'] and len(keep):
            yaw, _ = refine_yaw(
                P,
                boxes_2d[keep],
                boxes[:, :3],
                boxes[:, 3:6],
                boxes[:, 6],
                num_candidates=int(cfg['yaw_candidates']),
            )
            boxes = torch.cat([boxes[:, :6], yaw[:, None]], -1)
        result = InstanceData()
        result.bboxes_3d = meta['box_type_3d'](boxes, box_dim=7, origin=(0.5, 0.5, 0.5))
        result.scores_3d = scores[keep]
        result.labels_3d = labels[keep]
        return result

    def extra_repr(self) -> Any:
        return f'num_classes={self.num_classes}, num_anchors={self.num_anchors}'
