"""Paper Table 2 (b): the pose-guided projection transform (MonoEF-style), without fusion.

Data flow (docs/projection_transform.md)::

    img -> backbone -> neck -> GDE pose head -> ground rotation A (pitch, roll), pose loss
    img -> warp by H = K A^T K^-1 (level camera, same K) -> backbone -> neck -> bbox_head
        -> 3D boxes in the level camera -> rotated back by A (R^T) -> the input image's camera

The backbone and neck run twice, on the input image (for the pose) and on the rectified image
(for the head), with the same weights.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from mmdet3d.registry import MODELS
from mmdet3d.structures import Det3DDataSample
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import ConfigType, OptConfigType, OptMultiConfig
from mmengine.structures import InstanceData
from torch import Tensor

from mogde_plugin.geometry.rectify import rectify_image
from mogde_plugin.structures.boxes import (
    BBOX_MODES,
    move_instances_with_camera,
    undo_camera_rotation,
)
from mogde_plugin.structures.camera import image_name, network_input_cam2img, split_projection

from .mogde_mono3d import MoGDEMono3D

__all__ = ['MoGDERectifiedMono3D']

#: ``InstanceData`` field -> results key of the data pipeline, for the label move.
_GT_3D_KEYS = dict(
    bboxes_3d='gt_bboxes_3d',
    labels_3d='gt_labels_3d',
    centers_2d='centers_2d',
    depths='depths',
    attr_labels='attr_labels',
)
_GT_2D_KEYS = dict(bboxes='gt_bboxes', labels='gt_bboxes_labels')


@MODELS.register_module()
class MoGDERectifiedMono3D(MoGDEMono3D):
    """Monocular 3D detector on the image rectified to a level camera with the predicted pose.

    The GDE's pose head predicts the ground rotation ``A`` of the input image's camera from the
    features of the input image; the image is warped by ``H = K A^T K^-1`` (``K`` = the metas'
    ``input_cam2img``; a pure rotation keeps it), which is the image a level camera (pitch =
    roll = 0) at the same place would take; backbone + neck + head run on that image.

    - Training: the ground truth is moved into the level camera exactly as
      ``RandomCameraPose`` moves labels (:func:`move_instances_with_camera`: 3D boxes rotated
      about the camera centre, centres and depths re-projected, 2D boxes moved as the
      projected 3D boxes; instances whose new 3D centre projects outside the input image, or
      behind the camera, are dropped, as ``AffineResize`` and ``RandomCameraPose`` drop them),
      so the head is supervised on the image it sees. The pose loss trains the pose head
      against the input image's ground pose.
    - Prediction: the head's boxes (level camera) are rotated back by ``R^T`` with
      :func:`undo_camera_rotation` (the metric's own undo), so they come out in the input
      image's camera frame, the frame ``MoGDEKittiMetric`` expects (it then undoes any
      test-time ``RandomCameraPose``).

    Args:
        backbone, bbox_head, neck, train_cfg, test_cfg, data_preprocessor, init_cfg: as in
            :class:`MoGDEMono3D`.
        gde: the ground depth estimator whose pose head gives the pose (required). Its
            ``pose_source`` chooses the rectifying pose: ``'predicted'`` (Table 2 (b)),
            ``'gt'`` (oracle rectification) or ``'nominal'`` (no rectification). Its ground
            depth map is not used.
        fusion: must be None (this ablation has no fusion).
        fusion_level: the neck output the GDE reads.
        detach_pose: rectify with the pose detached from the graph (default True): the pose
            head is then trained by the pose loss only. False also back-propagates the
            detection loss through the warp into the pose head.
        bbox_mode: how the 2D ground-truth boxes move, ``'box3d'`` or ``'homography'``
            (see ``RandomCameraPose``).
    """

    def __init__(
        self,
        backbone: ConfigType,
        bbox_head: ConfigType,
        neck: OptConfigType = None,
        gde: OptConfigType = None,
        fusion: OptConfigType = None,
        fusion_level: int = 0,
        detach_pose: bool = True,
        bbox_mode: str = 'box3d',
        train_cfg: OptConfigType = None,
        test_cfg: OptConfigType = None,
        data_preprocessor: OptConfigType = None,
        init_cfg: OptMultiConfig = None,
    ) -> None:
        if gde is None:
            raise ValueError('MoGDERectifiedMono3D: needs a ground depth estimator (gde=...)')
        if fusion is not None:
            raise ValueError(
                'MoGDERectifiedMono3D: the projection-transform ablation has no fusion; set '
                f'fusion=None (got {fusion})'
            )
        super().__init__(
            backbone=backbone,
            bbox_head=bbox_head,
            neck=neck,
            gde=gde,
            fusion=None,
            fusion_level=fusion_level,
            train_cfg=train_cfg,
            test_cfg=test_cfg,
            data_preprocessor=data_preprocessor,
            init_cfg=init_cfg,
        )
        if bbox_mode not in BBOX_MODES:
            raise ValueError(
                f'MoGDERectifiedMono3D: bbox_mode must be one of {BBOX_MODES}, got {bbox_mode!r}'
            )
        self.detach_pose = bool(detach_pose)
        self.bbox_mode = bbox_mode

    def _black(self) -> Tensor | float:
        """A black pixel after the data preprocessor's normalisation (the warp's fill)."""
        pre = self.data_preprocessor
        if getattr(pre, '_enable_normalize', False):
            return (-pre.mean / pre.std).reshape(-1)
        return 0.0

    def extract_rectified_feat(
        self, batch_inputs_dict: dict, batch_data_samples: SampleList
    ) -> tuple[tuple[Tensor, ...], dict[str, Any], Tensor]:
        """Pose from the input image, then backbone + neck on the rectified image.

        Returns:
            (feats of the rectified image, the GDE's output dict on the input image,
            R ``(B, 3, 3)`` float64: the camera rotation to the level camera, ``A^T``).
        """
        _, gde_out = self.extract_feat_and_ground(batch_inputs_dict, batch_data_samples)
        img = batch_inputs_dict['imgs']
        A = gde_out['rotation'].to(torch.float64)
        if self.detach_pose:
            A = A.detach()
        K = gde_out['cam2img'].to(torch.float64)
        rectified, R = rectify_image(img, K, A, fill=self._black())
        feats = self.extract_feat(dict(batch_inputs_dict, imgs=rectified))
        return feats, gde_out, R

    def level_data_sample(self, data_sample: Det3DDataSample, R: Tensor) -> Det3DDataSample:
        """The sample's ground truth moved into the level camera ``R`` (for the head's loss).

        Args:
            data_sample: a training sample (``gt_instances_3d``, ``gt_instances``, metas with
                the network-input camera (:func:`network_input_cam2img`) and ``img_shape``).
            R: ``(3, 3)`` camera rotation (old camera -> level camera).

        Returns:
            A new sample with the same metainfo and the moved ``gt_instances_3d`` /
            ``gt_instances`` (the intrinsics and ``trans_mat`` do not change under a rotation).

        Raises:
            ValueError: a per-instance field this move does not know (it could not follow).
        """
        meta = data_sample.metainfo
        name = image_name(meta)
        K, t = split_projection(network_input_cam2img(meta))
        R = R.detach().to(torch.float64).cpu().numpy()
        height, width = meta['img_shape'][:2]
        groups = {}
        for group, keys in (('gt_instances_3d', _GT_3D_KEYS), ('gt_instances', _GT_2D_KEYS)):
            if group not in data_sample:
                continue
            inst = data_sample.get(group)
            unknown = sorted(set(inst.keys()) - set(keys))
            if unknown:
                raise ValueError(
                    f'MoGDERectifiedMono3D: {name}: cannot move the {group} fields {unknown} '
                    f'to the level camera (known: {sorted(keys)})'
                )
            groups[group] = (inst, keys)
        results: dict[str, Any] = {}
        like: dict[str, Tensor] = {}
        for inst, keys in groups.values():
            for field, key in keys.items():
                if field not in inst:
                    continue
                value = inst.get(field)
                if key == 'gt_bboxes_3d':
                    results[key] = value.clone().to('cpu')
                else:
                    like[key] = value
                    results[key] = value.detach().cpu().numpy()
        # RandomCameraPose's label move; it drops instances from every array together
        move_instances_with_camera(
            results, K, t, R, width, height, self.bbox_mode, who=type(self).__name__
        )
        if 'centers_2d' in results:
            c = np.asarray(results['centers_2d'], dtype=np.float64)
            inside = (c[:, 0] > 0) & (c[:, 0] < width) & (c[:, 1] > 0) & (c[:, 1] < height)
            for key, value in results.items():
                if key == 'gt_bboxes_3d':
                    value.tensor = value.tensor[torch.from_numpy(inside)]
                else:
                    results[key] = value[inside]
        out = Det3DDataSample(metainfo=meta)
        for group, (inst, keys) in groups.items():
            moved = InstanceData()
            for field, key in keys.items():
                if key not in results:
                    continue
                value = results[key]
                if key == 'gt_bboxes_3d':
                    device = inst.get(field).tensor.device
                    moved.set_field(value.to(device), field)
                else:
                    ref = like[key]
                    value = torch.as_tensor(value, dtype=ref.dtype, device=ref.device)
                    moved.set_field(value, field)
            out.set_field(moved, group)
        if 'ignored_instances' in data_sample:
            out.ignored_instances = data_sample.ignored_instances
        return out

    def unlevel_predictions(self, instances: InstanceData, R: Tensor, meta: dict) -> InstanceData:
        """Head predictions made in the level camera ``R``, in the input image's camera.

        Uses :func:`undo_camera_rotation`, as the metric does (3D boxes by ``R^T`` about the camera
        centre; 2D boxes, if any, by ``K R^T K^-1`` in ``cam2img`` pixels).

        Args:
            instances: one image's ``InstanceData`` from ``bbox_head.predict``.
            R: ``(3, 3)``.
            meta: the image's metainfo (``cam2img``, optional ``ori_shape``).

        Returns:
            ``instances`` with ``bboxes_3d`` (and ``bboxes``) replaced.
        """
        sample: dict[str, Any] = dict(
            cam_rotation=R.detach().to(torch.float64).cpu().numpy(),
            cam2img=meta['cam2img'],
            ori_shape=meta.get('ori_shape'),
        )
        if 'bboxes_3d' in instances:
            sample['pred_instances_3d'] = dict(bboxes_3d=instances.bboxes_3d)
        if 'bboxes' in instances:
            sample['pred_instances'] = dict(bboxes=instances.bboxes)
        undo_camera_rotation(sample, who=type(self).__name__)
        if 'bboxes_3d' in instances:
            instances.bboxes_3d = sample['pred_instances_3d']['bboxes_3d']
        if 'bboxes' in instances:
            instances.bboxes = sample['pred_instances']['bboxes']
        return instances

    def loss(self, batch_inputs_dict: dict, batch_data_samples: SampleList) -> dict:
        """Head losses on the rectified image and its levelled labels, plus the pose loss."""
        feats, gde_out, R = self.extract_rectified_feat(batch_inputs_dict, batch_data_samples)
        level = [self.level_data_sample(s, R[i]) for i, s in enumerate(batch_data_samples)]
        losses = self.bbox_head.loss(feats, level)
        return self.add_pose_losses(losses, gde_out, batch_data_samples)

    def predict(
        self, batch_inputs_dict: dict, batch_data_samples: SampleList, rescale: bool = True
    ) -> SampleList:
        """Predictions in the input image's camera frame, and ``pred_ground_pose`` per sample.

        ``pred_ground_pose``: ``pitch`` / ``roll`` (degrees) and ``height`` (metres) of the
        input image's camera, the pose the image was rectified with.
        """
        feats, gde_out, R = self.extract_rectified_feat(batch_inputs_dict, batch_data_samples)
        results = self.bbox_head.predict(feats, batch_data_samples, rescale=rescale)
        results = [
            self.unlevel_predictions(res, R[i], batch_data_samples[i].metainfo)
            for i, res in enumerate(results)
        ]
        batch_data_samples = self.add_pred_to_datasample(batch_data_samples, results)
        self.add_ground_poses(batch_data_samples, gde_out)
        return batch_data_samples

    def _forward(self, batch_inputs_dict: dict, batch_data_samples: SampleList | None = None):
        """Raw head outputs on the rectified image (level camera; no post-processing)."""
        if batch_data_samples is None:
            raise ValueError('MoGDERectifiedMono3D needs the data samples (camera metas)')
        feats, _, _ = self.extract_rectified_feat(batch_inputs_dict, batch_data_samples)
        return self.bbox_head.forward(feats)
