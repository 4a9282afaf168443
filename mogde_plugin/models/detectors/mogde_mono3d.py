"""The MoGDE detector: any mmdet3d monocular head with ground depth estimation and fusion.

Data flow (one feature level, stride ``s``)::

    img -> backbone -> neck -> feats[level] (B, C, h, w)
        -> GDE(feats, metas)  -> ground depth map (B, 1, h, w), pose (pitch, roll), pose loss
        -> fusion(feats, ground depth) -> fused feats (B, C, h, w)
        -> bbox_head (unchanged mmdet3d head: SMOKE, ...)

With ``gde=None`` the detector is exactly :class:`SingleStageMono3DDetector` (the baseline);
with ``fusion=None`` the GDE is trained (pose loss) but the head sees the plain features.
"""

from __future__ import annotations

from typing import Any

from mmdet3d.models.detectors.single_stage_mono3d import SingleStageMono3DDetector
from mmdet3d.registry import MODELS
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import ConfigType, OptConfigType, OptMultiConfig
from torch import Tensor


@MODELS.register_module()
class MoGDEMono3D(SingleStageMono3DDetector):
    """Monocular 3D detector with MoGDE's ground depth estimation (GDE) and fusion (GDF).

    Args:
        backbone, neck, bbox_head: as in mmdet3d's single-stage monocular detectors; every
            field is passed on unchanged, so a SMOKE config only changes ``type`` and adds
            ``gde`` / ``fusion``.
        gde: config of the ground depth estimator (e.g. ``MoGDEGroundDepthEstimator``), or
            None to switch MoGDE off.
        fusion: config of the fusion neck (``MoGDEGroundAwareFusion``, ``MoGDEConvFusion``),
            or None for no fusion. Needs ``gde``.
        fusion_level: index of the neck output that GDE reads and fusion replaces.
    """

    def __init__(
        self,
        backbone: ConfigType,
        bbox_head: ConfigType,
        neck: OptConfigType = None,
        gde: OptConfigType = None,
        fusion: OptConfigType = None,
        fusion_level: int = 0,
        train_cfg: OptConfigType = None,
        test_cfg: OptConfigType = None,
        data_preprocessor: OptConfigType = None,
        init_cfg: OptMultiConfig = None,
    ) -> None:
        super().__init__(
            backbone=backbone,
            neck=neck,
            bbox_head=bbox_head,
            train_cfg=train_cfg,
            test_cfg=test_cfg,
            data_preprocessor=data_preprocessor,
            init_cfg=init_cfg,
        )
        if fusion is not None and gde is None:
            raise ValueError('MoGDEMono3D: fusion needs a ground depth estimator (gde=...)')
        self.gde = MODELS.build(gde) if gde is not None else None
        self.fusion = MODELS.build(fusion) if fusion is not None else None
        self.fusion_level = fusion_level

    @property
    def with_gde(self) -> bool:
        """Whether ground depth estimation is on."""
        return self.gde is not None

    def extract_feat_and_ground(
        self, batch_inputs_dict: dict, batch_data_samples: SampleList | None
    ) -> tuple[tuple[Tensor, ...], dict[str, Any] | None]:
        """Backbone + neck, then GDE and fusion on ``feats[fusion_level]``.

        Returns:
            (feats, gde_out): the (possibly fused) multi-level features and the GDE's output
            dict (``ground_depth`` (B, 1, h, w), ``pitch``/``roll`` (B,) degrees, ...), or
            None when GDE is off.
        """
        feats = self.extract_feat(batch_inputs_dict)
        if self.gde is None:
            return feats, None
        if batch_data_samples is None:
            raise ValueError('MoGDEMono3D needs the data samples (camera metas) for GDE')
        metas = [sample.metainfo for sample in batch_data_samples]
        level_feats = feats[self.fusion_level]
        gde_out = self.gde(level_feats, metas)
        if self.fusion is not None:
            fused = self.fusion(level_feats, gde_out['ground_depth'])
            feats = list(feats)
            feats[self.fusion_level] = fused
        return tuple(feats), gde_out

    def loss(self, batch_inputs_dict: dict, batch_data_samples: SampleList) -> dict:
        """Head losses plus the pose loss of the GDE."""
        feats, gde_out = self.extract_feat_and_ground(batch_inputs_dict, batch_data_samples)
        losses = self.bbox_head.loss(feats, batch_data_samples)
        if gde_out is not None:
            metas = [sample.metainfo for sample in batch_data_samples]
            pose_losses = self.gde.loss(gde_out, metas)
            clash = set(pose_losses) & set(losses)
            if clash:
                raise KeyError(f'GDE loss names clash with the head losses: {sorted(clash)}')
            losses.update(pose_losses)
        return losses

    def predict(
        self, batch_inputs_dict: dict, batch_data_samples: SampleList, rescale: bool = True
    ) -> SampleList:
        """Head predictions; with GDE on, each sample also gets ``pred_ground_pose``.

        ``pred_ground_pose`` is a dict with ``pitch`` and ``roll`` (degrees) and ``height``
        (metres) of the camera relative to the ground, as the GDE estimated them.
        """
        feats, gde_out = self.extract_feat_and_ground(batch_inputs_dict, batch_data_samples)
        results = self.bbox_head.predict(feats, batch_data_samples, rescale=rescale)
        batch_data_samples = self.add_pred_to_datasample(batch_data_samples, results)
        if gde_out is not None:
            for i, sample in enumerate(batch_data_samples):
                sample.pred_ground_pose = dict(
                    pitch=float(gde_out['pitch'][i]),
                    roll=float(gde_out['roll'][i]),
                    height=float(gde_out['cam_height'][i]),
                )
        return batch_data_samples

    def _forward(self, batch_inputs_dict: dict, batch_data_samples: SampleList | None = None):
        """Raw head outputs (no post-processing), with GDE and fusion applied."""
        feats, _ = self.extract_feat_and_ground(batch_inputs_dict, batch_data_samples)
        return self.bbox_head.forward(feats)
