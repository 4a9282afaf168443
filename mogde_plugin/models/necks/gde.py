"""Ground depth estimation (GDE) of MoGDE: camera pose -> virtual flat ground -> depth map.

``MoGDEGroundDepthEstimator`` runs the camera pose head on the image features, picks the pose
the virtual scene is built with (predicted, ground truth or nominal), and renders the ground
depth every feature cell sees, encoded as the paper's virtual-stereo disparity
(``mogde_plugin.geometry.ground_disparity_map``) in the coordinates of the image the network
actually sees: the intrinsics are that image's (below) and the cell ``(i, j)`` of a
stride-s map is centred at input pixel ``(s j + (s - 1) / 2, s i + (s - 1) / 2)``. The map
handed to the fusion (``ground_depth``) is that disparity divided by the input image's f_y
(``ground_disparity_encoding``: ``B / z`` for ``b = 0``), so that a detector trained at one
input resolution and its copy at another see the same values (docs/ground_depth.md).

Metas read (``batch_input_metas``, one dict per image, from ``data_samples.metainfo``):

* the intrinsics of the network's input image, by the package's one rule
  (:func:`mogde_plugin.structures.camera.network_input_intrinsics`: ``input_cam2img``, else
  ``cam2img`` when no transform moved the pixels, else derived from the records of mmdet3d's
  stock transforms, with ``stride`` as the ``down_ratio`` of a stock AffineResize's
  ``trans_mat``; otherwise a ``KeyError`` naming the image);
* ``ground_pose``: ``dict(pitch=deg, roll=deg, height=m, plane=[4], source=str)`` after
  augmentation; needed for the pose loss (whenever there is a pose head) and for
  ``pose_source='gt'`` / ``height_source='gt'`` (``needs_ground_pose``). ``LoadGroundPose``
  (MoGDE pipelines) or ``MoGDEGroundPoseHook`` (any pipeline) puts it there. The pose is read
  from ``pitch`` / ``roll`` / ``height`` (``plane`` is not used).
* ``batch_input_shape`` (optional): checked against the feature size and ``stride``.
* ``img_path`` / ``sample_idx`` (optional): name the image in error messages.

:meth:`MoGDEGroundDepthEstimator.ground_from_features` is the tensor part (features and
intrinsics in, pose and map out) that :meth:`~MoGDEGroundDepthEstimator.forward` and the ONNX
export both run.
"""

from __future__ import annotations

import math
from types import MappingProxyType
from typing import Any, Mapping, Optional, Sequence

import numpy as np
import torch
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import Tensor, nn

from mogde_plugin.geometry import (
    DEFAULT_BASELINE,
    DEFAULT_SOFTENING,
    ground_normal,
    pose_to_rotation,
)
from mogde_plugin.geometry.ground_depth import ground_disparity_encoding
from mogde_plugin.structures.camera import image_name, network_input_intrinsics

__all__ = ['MoGDEGroundDepthEstimator', 'parse_ground_poses']

POSE_SOURCES = ('predicted', 'gt', 'nominal')
HEIGHT_SOURCES = ('fixed', 'gt', 'predicted')

_DEFAULT_POSE_HEAD = MappingProxyType(dict(type='MoGDECameraPoseHead'))


def parse_ground_poses(
    batch_input_metas: Sequence[dict],
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> dict[str, Any]:
    """Ground-truth ground poses of a batch, validated.

    Args:
        batch_input_metas: one meta dict per image, each with ``ground_pose``
            (``dict(pitch=deg, roll=deg, height=m, ...)``).
        dtype: dtype of the tensors.
        device: device of the tensors.

    Returns:
        dict with ``pitch``, ``roll`` ``(B,)`` radians, ``height`` ``(B,)`` metres and
        ``source`` (list of str, ``''`` where the pose has none).

    Raises:
        KeyError: an image has no ``ground_pose`` or it lacks pitch / roll / height.
        ValueError: a value is not finite, or the height is not positive.
    """
    pitch, roll, height, source = [], [], [], []
    for i, meta in enumerate(batch_input_metas):
        name = image_name(meta, i)
        pose = meta.get('ground_pose')
        if pose is None:
            raise KeyError(
                f"MoGDE GDE: {name} has no 'ground_pose' in its metainfo; the pose loss and "
                "pose_source/height_source='gt' need it: add custom_hooks = "
                "[dict(type='MoGDEGroundPoseHook')] to the config (it loads the labels of the "
                "info files into any pipeline), or use pose_source='nominal' without a pose "
                'head, which needs no labels.'
            )
        vals = []
        for key in ('pitch', 'roll', 'height'):
            if key not in pose:
                raise KeyError(f"MoGDE GDE: {name}: 'ground_pose' has no {key!r}: {pose}")
            v = float(np.asarray(pose[key], dtype=np.float64))
            if not math.isfinite(v):
                raise ValueError(f"MoGDE GDE: {name}: 'ground_pose' {key} is not finite: {pose}")
            vals.append(v)
        if vals[2] <= 0:
            raise ValueError(f"MoGDE GDE: {name}: 'ground_pose' height must be > 0: {pose}")
        pitch.append(math.radians(vals[0]))
        roll.append(math.radians(vals[1]))
        height.append(vals[2])
        source.append(str(pose.get('source', '')))
    kw = dict(dtype=dtype, device=device)
    return dict(
        pitch=torch.tensor(pitch, **kw),
        roll=torch.tensor(roll, **kw),
        height=torch.tensor(height, **kw),
        source=source,
    )


@MODELS.register_module()
class MoGDEGroundDepthEstimator(BaseModule):
    """The GDE "neck": pose head + virtual scene -> per-cell ground depth (disparity) map.

    With no arguments but ``in_channels`` and ``stride`` (which :class:`MoGDEMono3D` fills in
    from its feature level) this is the paper's GDE: predicted pitch and roll, the fixed camera
    height 1.65 m, KITTI's virtual-stereo baseline.

    Args:
        pose_head: config of the pose head (``MoGDECameraPoseHead``). Default: that head with
            its defaults (``in_channels`` from ``in_channels``) when ``pose_source`` or
            ``height_source`` is ``'predicted'``, no head otherwise. ``None``: no head (only
            with ``pose_source`` ``'gt'`` or ``'nominal'``). With a head given and
            ``pose_source`` ``'gt'`` / ``'nominal'``, the head still runs and is trained by
            :meth:`loss` (its prediction is reported as ``head_out``) but the map does not use
            it: the oracle / fixed-pose ablations then still measure pose accuracy.
        in_channels: channels of the features; sets the pose head's ``in_channels`` when its
            config has none (None: the head's own default).
        stride: input pixels per feature cell (4 for DLA-34 + DLAUp / DLANeck); also the
            ``down_ratio`` the camera reader assumes for a stock AffineResize's ``trans_mat``.
        pose_source: ``'predicted'`` (the paper), ``'gt'`` (oracle ablation: the metas'
            ``ground_pose``) or ``'nominal'`` (zero pitch and roll, i.e. the paper's eq. 3).
        height_source: camera height EL of the virtual scene: ``'fixed'`` (``cam_height``, the
            paper's fixed EL; default), ``'gt'`` (the metas' ``ground_pose`` height) or
            ``'predicted'`` (needs ``pose_head.predict_height=True``).
        baseline: virtual-stereo baseline B of eq. (4), metres (KITTI's 0.54).
        b: softening constant b of eq. (4). The paper gives no value; 0 (the geometry's
            ``DEFAULT_SOFTENING``) makes the disparity exactly the stereo disparity ``f_y B / z``
            of the ground, in input pixels (about 0-65 on 1280x384 KITTI input), and the
            fusion input ``ground_depth`` exactly ``B / z``.
        cam_height: the fixed camera height EL, metres (KITTI: 1.65).
        detach_pose: stop the gradient of the ground depth map into the pose head (the head is
            then trained by the pose loss only). Default False: end to end, as in the paper.
        ignore_pose_sources: ``ground_pose['source']`` values whose images get weight 0 in the
            pose loss (e.g. the label source of frames where only the nominal pose was
            available). Default: none.
        init_cfg: mmengine init config.
    """

    def __init__(
        self,
        pose_head: Optional[Mapping] = _DEFAULT_POSE_HEAD,
        in_channels: Optional[int] = None,
        stride: int = 4,
        pose_source: str = 'predicted',
        height_source: str = 'fixed',
        baseline: float = DEFAULT_BASELINE,
        b: float = DEFAULT_SOFTENING,
        cam_height: float = 1.65,
        detach_pose: bool = False,
        ignore_pose_sources: Sequence[str] = (),
        init_cfg: Optional[dict | list] = None,
    ) -> None:
        super().__init__(init_cfg=init_cfg)
        if pose_source not in POSE_SOURCES:
            raise ValueError(
                f'MoGDE GDE: pose_source must be one of {POSE_SOURCES}, got {pose_source!r}'
            )
        if height_source not in HEIGHT_SOURCES:
            raise ValueError(
                f'MoGDE GDE: height_source must be one of {HEIGHT_SOURCES}, got {height_source!r}'
            )
        predicted = 'predicted' in (pose_source, height_source)
        if pose_head is _DEFAULT_POSE_HEAD:
            pose_head = _DEFAULT_POSE_HEAD if predicted else None
        if pose_head is None and predicted:
            raise ValueError("MoGDE GDE: pose_source/height_source='predicted' needs a pose_head")
        if pose_head is not None and in_channels is not None:
            given = pose_head.get('in_channels')
            if given is not None and given != in_channels:
                raise ValueError(
                    f'MoGDE GDE: pose_head.in_channels {given} != in_channels {in_channels} '
                    '(the channels of the features)'
                )
            pose_head = dict(pose_head, in_channels=in_channels)
        if stride <= 0 or cam_height <= 0 or baseline <= 0:
            raise ValueError(
                f'MoGDE GDE: stride, cam_height and baseline must be > 0, got {stride}, '
                f'{cam_height}, {baseline}'
            )
        self.pose_head: Optional[nn.Module] = MODELS.build(dict(pose_head)) if pose_head else None
        if height_source == 'predicted' and not getattr(self.pose_head, 'predict_height', False):
            raise ValueError(
                "MoGDE GDE: height_source='predicted' needs pose_head.predict_height=True"
            )
        self.stride = int(stride)
        self.pose_source = pose_source
        self.height_source = height_source
        self.baseline = float(baseline)
        self.b = float(b)
        self.cam_height = float(cam_height)
        self.detach_pose = bool(detach_pose)
        self.ignore_pose_sources = tuple(ignore_pose_sources)

    def needs_ground_pose(self, training: bool) -> bool:
        """Whether the metas must carry ``ground_pose``: for the pose loss when training with
        a pose head, and for a ``'gt'`` pose or height source."""
        gt = self.pose_source == 'gt' or self.height_source == 'gt'
        return gt or (training and self.pose_head is not None)

    def _check_stride(self, batch_input_metas: Sequence[dict], h: int, w: int) -> None:
        shape = batch_input_metas[0].get('batch_input_shape')
        if shape is None:
            return
        H, W = int(shape[0]), int(shape[1])
        if math.ceil(H / self.stride) != h or math.ceil(W / self.stride) != w:
            raise ValueError(
                f'MoGDE GDE: features of size {h}x{w} do not match batch_input_shape {H}x{W} at '
                f'stride {self.stride} (expected {math.ceil(H / self.stride)}x'
                f'{math.ceil(W / self.stride)}); set the GDE stride to the feature stride'
            )

    def forward(self, feats: Tensor, batch_input_metas: Sequence[dict]) -> dict[str, Any]:
        """Pose and ground depth map of every image.

        Args:
            feats: ``(B, C, h, w)`` image features at ``stride``.
            batch_input_metas: one meta dict per image (see the module docstring).

        Returns:
            dict with
            ``ground_depth`` ``(B, 1, h, w)``: the fusion input, the paper's eq. (4) disparity
            ``ReLU(f_y^2 B (n . r) / (f_y EL + b))`` divided by f_y, i.e.
            ``ReLU(B (n . r) / (EL + b / f_y))`` (``B / z`` for ``b = 0``; independent of the
            input resolution), at the cell centres (float32, or float64 for float64 features;
            all pose outputs too; times ``cam2img[:, 1, 1]`` it is the disparity in pixels);
            ``pitch``, ``roll`` ``(B,)`` degrees, ``rotation`` ``(B, 3, 3)``, ``normal``
            ``(B, 3)``, ``cam_height`` ``(B,)`` metres: the pose the map was built with;
            ``cam2img`` ``(B, 3, 3)``; ``pose_source`` (str); ``head_out`` (the pose head's
            output dict, or ``None`` without a head).

        Raises:
            KeyError / ValueError: bad metas (named image), features that do not match
                ``batch_input_shape`` at ``stride``.
            FloatingPointError: the pose head predicted a non-finite pose (named images).
        """
        if feats.ndim != 4:
            raise ValueError(f'MoGDE GDE: expected features (B, C, h, w), got {tuple(feats.shape)}')
        bsz, _, h, w = feats.shape
        if len(batch_input_metas) != bsz:
            raise ValueError(
                f'MoGDE GDE: {len(batch_input_metas)} metas for a batch of {bsz} feature maps'
            )
        self._check_stride(batch_input_metas, h, w)
        # Geometry in float32 (float64 for float64 features), also under fp16 / AMP: f_y^2 of a
        # KITTI camera (5.2e5) overflows float16.
        dtype = torch.float64 if feats.dtype == torch.float64 else torch.float32
        device = feats.device
        K = network_input_intrinsics(batch_input_metas, dtype, device, down_ratio=self.stride)
        need_gt = self.pose_source == 'gt' or self.height_source == 'gt'
        gt = parse_ground_poses(batch_input_metas, dtype, device) if need_gt else None
        out = self.ground_from_features(feats, K, gt)
        if self.pose_source == 'predicted':
            bad = ~(torch.isfinite(out['pitch']) & torch.isfinite(out['roll']))
            if bool(bad.any()):
                names = [image_name(batch_input_metas[i], i) for i in bad.nonzero()[:, 0].tolist()]
                raise FloatingPointError(
                    f'MoGDE GDE: the pose head predicted a non-finite pose for {names} '
                    '(diverged training? check the learning rate and the input features)'
                )
        return dict(out, cam2img=K, pose_source=self.pose_source)

    def ground_from_features(
        self, feats: Tensor, K: Tensor, gt_pose: Optional[Mapping[str, Tensor]] = None
    ) -> dict[str, Any]:
        """Pose and ground depth map from the features and the intrinsics, tensors only.

        The part of :meth:`forward` after the metas are read; the ONNX export traces it.

        Args:
            feats: ``(B, C, h, w)`` image features at ``stride``.
            K: ``(B, 3, 3)`` intrinsics of the network's input image, in the dtype of the
                geometry (float32, or float64 for float64 features).
            gt_pose: ground-truth ``pitch``, ``roll`` ``(B,)`` (radians) and ``height``
                ``(B,)`` (metres), as :func:`parse_ground_poses` gives them; read only, and
                then required, when ``pose_source`` or ``height_source`` is ``'gt'``.

        Returns:
            dict with ``ground_depth`` ``(B, 1, h, w)`` (see :meth:`forward`), ``pitch``,
            ``roll`` ``(B,)`` degrees, ``rotation`` ``(B, 3, 3)``, ``normal`` ``(B, 3)``,
            ``cam_height`` ``(B,)`` metres (the pose the map was built with) and ``head_out``
            (the pose head's output dict, or ``None`` without a head).

        Raises:
            ValueError: a ``'gt'`` source without ``gt_pose``.
        """
        if gt_pose is None and (self.pose_source == 'gt' or self.height_source == 'gt'):
            raise ValueError(
                "MoGDE GDE: pose_source/height_source='gt' needs the ground-truth pose (gt_pose)"
            )
        bsz, _, h, w = feats.shape
        head_out = self.pose_head(feats, K, self.stride) if self.pose_head is not None else None
        if self.pose_source == 'predicted':
            pitch, roll = head_out['pitch'], head_out['roll']
        elif self.pose_source == 'gt':
            pitch, roll = gt_pose['pitch'], gt_pose['roll']
        else:
            pitch, roll = K.new_zeros(bsz), K.new_zeros(bsz)

        if self.height_source == 'fixed':
            height = K.new_full((bsz,), self.cam_height)
        elif self.height_source == 'gt':
            height = gt_pose['height']
        else:
            height = head_out['height']

        if self.detach_pose:
            pitch, roll, height = pitch.detach(), roll.detach(), height.detach()
        normal = ground_normal(pitch, roll)
        depth = ground_disparity_encoding(
            K, normal, height, (h, w), self.stride, baseline=self.baseline, b=self.b
        )
        return dict(
            ground_depth=depth,
            pitch=torch.rad2deg(pitch),
            roll=torch.rad2deg(roll),
            rotation=pose_to_rotation(pitch, roll),
            normal=normal,
            cam_height=height,
            head_out=head_out,
        )

    def loss(self, gde_out: dict[str, Any], batch_input_metas: Sequence[dict]) -> dict[str, Tensor]:
        """Pose-head losses against the metas' ``ground_pose``.

        Args:
            gde_out: output of :meth:`forward` on the same batch.
            batch_input_metas: one meta dict per image, each with ``ground_pose``.

        Returns:
            The pose head's loss dict (``loss_pose``, auxiliary terms, ``pitch_err`` /
            ``roll_err`` in degrees for logging), or ``{}`` without a pose head.

        Raises:
            KeyError / ValueError: an image has no (or a bad) ``ground_pose``; named.
        """
        head_out = gde_out.get('head_out')
        if self.pose_head is None or head_out is None:
            return {}
        ref = head_out['rotation_raw']
        gt = parse_ground_poses(batch_input_metas, ref.dtype, ref.device)
        weight = None
        if self.ignore_pose_sources:
            weight = torch.tensor(
                [0.0 if s in self.ignore_pose_sources else 1.0 for s in gt['source']],
                dtype=ref.dtype,
                device=ref.device,
            )
        return self.pose_head.loss(head_out, gt['pitch'], gt['roll'], gt['height'], weight)

    @staticmethod
    def pose_results(gde_out: dict[str, Any]) -> list[dict[str, Any]]:
        """The pose each image's ground depth map was built with, for the predictions.

        Args:
            gde_out: output of :meth:`forward`.

        Returns:
            one ``dict(pitch=deg, roll=deg, height=m, source=str)`` per image (Python floats).
        """
        pitch = gde_out['pitch'].detach().cpu().tolist()
        roll = gde_out['roll'].detach().cpu().tolist()
        height = gde_out['cam_height'].detach().cpu().tolist()
        return [
            dict(pitch=p, roll=r, height=e, source=gde_out['pose_source'])
            for p, r, e in zip(pitch, roll, height)
        ]
