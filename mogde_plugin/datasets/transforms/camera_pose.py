"""Synthetic camera pose perturbation: rotate the camera, warp the image, move the labels.

A camera rotation R (pitch and roll deltas) about the optical centre of the camera that took
the image is exact in image space: the image warps by the homography ``H = K R K^-1``
(``geometry.camera.rotation_homography``) and every 3D point moves as ``X -> R (X + t) - t``
(``t = K^-1 p4``, the 4th column of a KITTI ``P2``; ``t = 0`` for a 3x3 camera). The
intrinsics do not change, the ground rotates with the scene (``A' = R A``).

The labels move with :func:`mogde_plugin.structures.boxes.move_instances_with_camera` (its
module docstring states the yaw-only box approximation).
"""

from __future__ import annotations

import math
import os
import zlib
from typing import Optional, Sequence, Tuple, Union

import cv2
import numpy as np
from mmdet3d.registry import TRANSFORMS

from mogde_plugin.geometry.camera import rotation_from_pose_delta, rotation_homography
from mogde_plugin.structures.boxes import BBOX_MODES, move_instances_with_camera
from mogde_plugin.structures.camera import split_projection
from mogde_plugin.structures.ground_pose import rotate_ground_pose_dict

from .camera_state import CameraTrackingTransform

__all__ = ['RandomCameraPose']


@TRANSFORMS.register_module()
class RandomCameraPose(CameraTrackingTransform):
    """Perturb the camera pitch and roll: warp the image and move the labels consistently.

    Draws ``(dpitch, droll)`` in degrees (``dist='normal'``: N(0, pitch^2), N(0, roll^2);
    ``dist='uniform'``: U(-pitch, pitch), U(-roll, roll)) with probability ``prob``; then
    ``R = rotation_from_pose_delta(dpitch, droll, pitch, roll)`` with the frame's ground pose
    (so its pitch and roll change by exactly the deltas; without a ground pose, about the zero
    pose). The image is warped by ``H = K R K^-1`` with the K of the CURRENT image
    (``input_cam2img``), bilinear, constant border; so the transform may sit anywhere after
    :class:`LoadGroundPose` (put it before AffineResize to warp the full-resolution image).

    Labels: :func:`~mogde_plugin.structures.boxes.move_instances_with_camera` with
    ``input_cam2img`` and ``bbox_mode``: ``gt_bboxes_3d`` rotated (yaw-only), ``centers_2d`` and
    ``depths`` re-projected, ``gt_bboxes`` moved as the projected 3D boxes (``'box3d'``,
    default; keeps hand-labelled boxes tight, also under roll) or as the enclosing box of the
    4 warped corners (``'homography'``; grows under roll), clipped to the image; instances that
    leave the image or go behind the camera are dropped from every per-instance array together.
    Centres outside the image are kept (as in the infos; AffineResize drops those later).

    Also updated: ``ground_pose`` (``rotate_ground_pose_dict``), ``cam_rotation = R @ old``,
    ``img_warp = H @ old``; added ``cam_pose_delta`` = ``(dpitch, droll)`` degrees of this
    call (``(0, 0)`` when not applied). ``input_cam2img`` and ``cam2img`` do not change.

    Evaluation note: ``eval_ann_info`` is NOT changed and mmdet3d's ``KittiMetric`` reads its
    ground truth from the annotation file; map predictions back to the original camera with
    :func:`~mogde_plugin.structures.boxes.undo_camera_rotation` (``MoGDEKittiMetric`` does).

    Args:
        pitch: std (normal) or half range (uniform) of the pitch delta, degrees.
        roll: std (normal) or half range (uniform) of the roll delta, degrees.
        dist: ``'normal'`` or ``'uniform'``.
        prob: probability of applying the perturbation.
        seed: ``None``: draw from numpy's global RNG (seeded by mmengine per worker). An int:
            draw from ``np.random.default_rng([seed, key])`` with ``key`` the CRC-32 of the
            image's file name (``basename(img_path)``, e.g. ``000123.png``), so each image gets
            the same perturbation whatever the split, order, worker or epoch (for evaluation
            with perturbation; in training it repeats the same perturbation every epoch).
            ``sample_idx`` is not used: mmengine overwrites it with the dataset index.
        border_value: fill value of pixels warped in from outside the image.
        bbox_mode: ``'box3d'`` or ``'homography'`` (see above).
        use_ground_pose: compose the deltas with the frame's ground pose (see above).
    """

    def __init__(
        self,
        pitch: float = 1.0,
        roll: float = 1.0,
        dist: str = 'normal',
        prob: float = 1.0,
        seed: Optional[int] = None,
        border_value: Union[float, Sequence[float]] = 0,
        bbox_mode: str = 'box3d',
        use_ground_pose: bool = True,
    ) -> None:
        if dist not in ('normal', 'uniform'):
            raise ValueError(f"RandomCameraPose: dist must be 'normal' or 'uniform', got {dist!r}")
        if bbox_mode not in BBOX_MODES:
            raise ValueError(
                f"RandomCameraPose: bbox_mode must be 'box3d' or 'homography', got {bbox_mode!r}"
            )
        for name, value in (('pitch', pitch), ('roll', roll)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'RandomCameraPose: {name} must be a finite number >= 0')
        if not 0.0 <= prob <= 1.0:
            raise ValueError(f'RandomCameraPose: prob must be in [0, 1], got {prob}')
        if seed is not None and not isinstance(seed, int):
            raise TypeError(f'RandomCameraPose: seed must be an int or None, got {seed!r}')
        self.pitch = float(pitch)
        self.roll = float(roll)
        self.dist = dist
        self.prob = float(prob)
        self.seed = seed
        self.border_value = border_value
        self.bbox_mode = bbox_mode
        self.use_ground_pose = use_ground_pose

    def draw(self, image_name: Optional[str] = None) -> Tuple[bool, float, float]:
        """Draw whether to apply and the deltas for one image.

        Args:
            image_name: the image's file name (required when ``seed`` is set; a path is
                reduced to its basename).

        Returns:
            (apply, dpitch, droll), degrees; deltas are 0 when not applied.
        """
        if self.seed is None:
            rng = np.random
        else:
            if not image_name:
                raise KeyError(
                    'RandomCameraPose(seed=...) needs results["img_path"] to draw a '
                    'reproducible per-image perturbation'
                )
            key = zlib.crc32(os.path.basename(str(image_name)).encode('utf-8'))
            rng = np.random.default_rng([self.seed, key])
        if rng.random() >= self.prob:
            return False, 0.0, 0.0
        if self.dist == 'normal':
            dp, dr = rng.normal(0.0, 1.0, size=2) * (self.pitch, self.roll)
        else:
            dp, dr = rng.uniform(-1.0, 1.0, size=2) * (self.pitch, self.roll)
        return True, float(dp), float(dr)

    def apply_camera_change(self, results: dict) -> dict:
        """Perturb the camera of one sample.

        Args:
            results: Result dict after :class:`LoadGroundPose` (and the annotation loading).

        Returns:
            The perturbed results (instances may have been dropped).
        """
        apply, dp, dr = self.draw(results.get('img_path'))
        results['cam_pose_delta'] = (dp, dr)
        if not apply:
            return results
        gp = results.get('ground_pose')
        dp_rad = np.asarray(math.radians(dp))
        dr_rad = np.asarray(math.radians(dr))
        if self.use_ground_pose and gp is not None:
            R = rotation_from_pose_delta(
                dp_rad,
                dr_rad,
                np.asarray(math.radians(gp['pitch'])),
                np.asarray(math.radians(gp['roll'])),
            )
        else:
            R = rotation_from_pose_delta(dp_rad, dr_rad)
        K, t = split_projection(results['input_cam2img'])
        H = rotation_homography(K, R)

        img = results['img']
        height, width = img.shape[:2]
        border = self.border_value
        if not isinstance(border, (int, float)):
            border = tuple(float(v) for v in border)
        results['img'] = cv2.warpPerspective(
            img,
            H,
            (width, height),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=border,
        )
        move_instances_with_camera(
            results, K, t, R, width, height, self.bbox_mode, who=type(self).__name__
        )
        if gp is not None:
            results['ground_pose'] = rotate_ground_pose_dict(gp, R, t)
        results['cam_rotation'] = R @ results['cam_rotation']
        results['img_warp'] = H @ results['img_warp']
        return results

    def __repr__(self) -> str:
        return (
            f'{self.__class__.__name__}(pitch={self.pitch}, roll={self.roll}, '
            f'dist={self.dist!r}, prob={self.prob}, seed={self.seed}, '
            f'bbox_mode={self.bbox_mode!r})'
        )
