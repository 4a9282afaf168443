"""The MoGDE detector: any mmdet3d monocular head with ground depth estimation and fusion.

Data flow (one feature level, stride ``s``)::

    img -> backbone -> neck -> feats[level] (B, C, h, w)
        -> GDE(feats, metas)  -> ground depth map (B, 1, h, w), pose (pitch, roll), pose loss
        -> fusion(feats, ground depth) -> fused feats (B, C, h, w)
        -> bbox_head (unchanged mmdet3d head: SMOKE, ...)

With ``gde=None`` the detector is exactly :class:`SingleStageMono3DDetector` (the baseline);
with ``fusion=None`` the GDE is trained (pose loss) but the head sees the plain features.

The channels and stride of ``feats[fusion_level]`` that the GDE and the fusion need are read
from the built backbone and neck (one forward of a zero image, see :func:`probe_level`) when
their configs do not state them, so ``gde=dict(type='MoGDEGroundDepthEstimator')`` and
``fusion=dict(type='MoGDEGroundAwareFusion')`` fit any backbone and neck.

Which level: ``fusion_level=0``, the first neck output, which is the finest map of every
mmdet3d mono3D neck (SMOKE's DLANeck has one stride-4 output; PGD's KITTI FPN has four, at
strides 4, 8, 16 and 32, and level 0 is P2 at stride 4). One level, as in the paper (its
detectors fuse one stride-4 map): the ground depth changes fastest from row to row near the
horizon, where far objects are small and, in an FPN, assigned to the finest level (PGD's P2
takes objects under 64 px); the other levels reach the head unchanged.
"""

from __future__ import annotations

from typing import Any, Optional

import torch
from mmdet3d.models.detectors.single_stage_mono3d import SingleStageMono3DDetector
from mmdet3d.registry import MODELS
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import ConfigType, OptConfigType, OptMultiConfig
from torch import Tensor, nn

#: side of the zero image :func:`probe_level` runs (a multiple of every mmdet3d neck's
#: coarsest stride, 128 for FPN's P7)
PROBE_SIZE = 128


def probe_level(detector: nn.Module, level: int, size: int = PROBE_SIZE) -> tuple[int, int]:
    """Channels and stride of ``detector.extract_feat(...)[level]``, from one forward.

    Args:
        detector: a built detector with ``extract_feat(dict(imgs=(B, 3, H, W)))``.
        level: index of the feature map.
        size: side of the zero RGB image run (in eval mode, without gradients; the train /
            eval mode is restored).

    Returns:
        (C, s): ``feats[level]`` is ``(1, C, size / s, size / s)``.

    Raises:
        ValueError: ``level`` is not a feature index, or the map is not ``size / s`` on both
            sides for an integer s.
    """
    was_training = detector.training
    detector.eval()
    try:
        with torch.no_grad():
            feats = detector.extract_feat(dict(imgs=torch.zeros(1, 3, size, size)))
    finally:
        detector.train(was_training)
    if not -len(feats) <= level < len(feats):
        raise ValueError(
            f'MoGDEMono3D: fusion_level {level} is not one of the {len(feats)} neck outputs'
        )
    _, channels, h, w = feats[level].shape
    stride = size // h
    if h != w or h * stride != size:
        raise ValueError(
            f'MoGDEMono3D: neck output {level} of a {size}x{size} image is {h}x{w}, not '
            'size / stride on both sides; state the GDE stride and the in_channels'
        )
    return int(channels), int(stride)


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
        fusion_level: index of the neck output that GDE reads and fusion replaces (see the
            module docstring for the choice of 0).

    The GDE's ``stride`` and ``in_channels`` and the fusion's ``in_channels`` default to the
    channels and stride of that neck output (:func:`probe_level`); values the configs state
    are checked against it.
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
        if gde is not None:
            gde, fusion = self._fill_level_settings(gde, fusion, fusion_level)
        self.gde = MODELS.build(gde) if gde is not None else None
        self.fusion = MODELS.build(fusion) if fusion is not None else None
        self.fusion_level = fusion_level

    def _fill_level_settings(
        self, gde: dict, fusion: Optional[dict], level: int
    ) -> tuple[dict, Optional[dict]]:
        """The GDE and fusion configs with the stride and channels of neck output ``level``
        filled in where they do not state them, and checked where they do."""
        gde = dict(gde)
        fusion = None if fusion is None else dict(fusion)
        head = gde.get('pose_head')
        gde_wants_channels = 'in_channels' not in gde and (
            'pose_head' not in gde or (head is not None and 'in_channels' not in head)
        )
        fusion_wants_channels = fusion is not None and 'in_channels' not in fusion
        if 'stride' in gde and not gde_wants_channels and not fusion_wants_channels:
            return gde, fusion
        channels, stride = probe_level(self, level)
        checks = [('gde.stride', gde.setdefault('stride', stride), stride)]
        for key, cfg in (
            ('gde.in_channels', gde),
            ('gde.pose_head.in_channels', head or {}),
            ('fusion.in_channels', fusion or {}),
        ):
            if 'in_channels' in cfg:
                checks.append((key, cfg['in_channels'], channels))
        for key, value, probed in checks:
            if value != probed:
                raise ValueError(
                    f'MoGDEMono3D: {key} is {value}, but neck output {level} has {channels} '
                    f'channels at stride {stride}'
                )
        if gde_wants_channels:
            gde['in_channels'] = channels
        if fusion_wants_channels:
            fusion['in_channels'] = channels
        return gde, fusion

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
            self.add_pose_losses(losses, gde_out, batch_data_samples)
        return losses

    def add_pose_losses(
        self, losses: dict, gde_out: dict[str, Any], batch_data_samples: SampleList
    ) -> dict:
        """Adds the GDE's pose losses to the head's ``losses`` (in place) and returns them.

        Raises:
            KeyError: a pose loss has the name of a head loss.
        """
        metas = [sample.metainfo for sample in batch_data_samples]
        pose_losses = self.gde.loss(gde_out, metas)
        clash = set(pose_losses) & set(losses)
        if clash:
            raise KeyError(f'GDE loss names clash with the head losses: {sorted(clash)}')
        losses.update(pose_losses)
        return losses

    def add_ground_poses(self, batch_data_samples: SampleList, gde_out: dict[str, Any]) -> None:
        """Sets each sample's ``pred_ground_pose``: ``pitch`` / ``roll`` (degrees) and
        ``height`` (metres), the pose the GDE built its ground depth map with."""
        for sample, pose in zip(batch_data_samples, self.gde.pose_results(gde_out)):
            sample.pred_ground_pose = dict(
                pitch=pose['pitch'], roll=pose['roll'], height=pose['height']
            )

    def predict(
        self, batch_inputs_dict: dict, batch_data_samples: SampleList, rescale: bool = True
    ) -> SampleList:
        """Head predictions; with GDE on, each sample also gets ``pred_ground_pose``.

        ``pred_ground_pose`` is a dict with ``pitch`` and ``roll`` (degrees) and ``height``
        (metres) of the camera relative to the ground, as the GDE estimated them.
        """
        feats, gde_out = self.extract_feat_and_ground(batch_inputs_dict, batch_data_samples)
        results = self.bbox_head.predict(feats, batch_data_samples, rescale=rescale)
        # heads with 2D outputs (FCOS3D, PGD) return (3D results, 2D results), as
        # FCOSMono3D.predict reads them; the others a list of 3D results
        results_3d, results_2d = results if isinstance(results, tuple) else (results, None)
        batch_data_samples = self.add_pred_to_datasample(batch_data_samples, results_3d, results_2d)
        if gde_out is not None:
            self.add_ground_poses(batch_data_samples, gde_out)
        return batch_data_samples

    def _forward(self, batch_inputs_dict: dict, batch_data_samples: SampleList | None = None):
        """Raw head outputs (no post-processing), with GDE and fusion applied."""
        feats, _ = self.extract_feat_and_ground(batch_inputs_dict, batch_data_samples)
        return self.bbox_head.forward(feats)
