"""Loading the per-frame ground pose into ``results['ground_pose']``.

Two loaders, one validation (:class:`_GroundPoseLoading`):

- :class:`LoadGroundPose`, first after the loading transforms of a MoGDE pipeline: the MoGDE
  transforms that follow keep the pose right (flip, camera rotation);
- :class:`LoadStockGroundPose`, last before packing in a pipeline of stock mmdet3d
  transforms (``MoGDEGroundPoseHook`` puts it there): it applies the flip that
  ``RandomFlip3D`` recorded, the only stock mono3D transform that changes the 3D scene.

The dict's layout and its updates under flips and camera rotations are in
:mod:`mogde_plugin.structures.ground_pose`; every MoGDE transform keeps pitch, roll, height and
the plane of the dict consistent.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Dict

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from mogde_plugin.geometry.pose import plane_to_pose
from mogde_plugin.structures.camera import image_name
from mogde_plugin.structures.ground_pose import (
    NOMINAL_GROUND_POSE,
    flip_ground_pose,
    make_ground_pose,
)

from .camera_state import CAMERA_KEYS, CameraTrackingTransform

__all__ = ['LoadGroundPose', 'LoadStockGroundPose', 'ShuffledGroundPose']


def _finite_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value)


class _GroundPoseLoading:
    """The frame's ground pose from the info's ``ground_pose``, validated, or the fallback.

    The info's ``ground_pose`` must have finite pitch, roll, height (> 0) and, when present, a
    ``plane`` consistent with them; ``plane`` is filled in when missing. A frame without one
    gets the nominal pose (pitch 0, roll 0, height ``nominal_height``, ``source='nominal'``)
    and a warning (the first one per transform instance; the count is in
    ``num_fallbacks``), or a ``KeyError`` with ``strict=True``.

    Args:
        strict: Raise instead of falling back to the nominal pose.
        nominal_height: Camera height of the fallback pose, metres.
        plane_atol_deg: Largest allowed disagreement between the stored angles and the plane.
        plane_atol_m: Largest allowed disagreement between the stored height and the plane.
    """

    def __init__(
        self,
        strict: bool = False,
        nominal_height: float = NOMINAL_GROUND_POSE['height'],
        plane_atol_deg: float = 0.01,
        plane_atol_m: float = 0.001,
    ) -> None:
        if not (_finite_number(nominal_height) and nominal_height > 0):
            raise ValueError(
                f'{type(self).__name__}: nominal_height must be > 0, got {nominal_height}'
            )
        self.strict = strict
        self.nominal_height = float(nominal_height)
        self.plane_atol_deg = float(plane_atol_deg)
        self.plane_atol_m = float(plane_atol_m)
        self.num_fallbacks = 0

    def _validated(self, gp: Any, where: str) -> Dict[str, Any]:
        who = type(self).__name__
        if not isinstance(gp, dict):
            raise TypeError(f'{who}: ground_pose of {where} is a {type(gp).__name__}')
        for key in ('pitch', 'roll', 'height'):
            if key not in gp:
                raise KeyError(f'{who}: ground_pose of {where} has no {key!r}')
            if not _finite_number(gp[key]):
                raise ValueError(
                    f'{who}: ground_pose[{key!r}] of {where} is {gp[key]!r}, not a finite number'
                )
        if gp['height'] <= 0:
            raise ValueError(
                f'{who}: ground_pose height of {where} is {gp["height"]} (must be > 0)'
            )
        out = make_ground_pose(gp['pitch'], gp['roll'], gp['height'], gp.get('source', 'unknown'))
        if gp.get('plane') is not None:
            plane = np.asarray(gp['plane'], dtype=np.float64)
            if plane.shape != (4,) or not np.all(np.isfinite(plane)):
                raise ValueError(
                    f'{who}: ground_pose plane of {where} must be 4 finite numbers, '
                    f'got {gp["plane"]!r}'
                )
            p, r, h = plane_to_pose(plane)
            dp = abs(math.degrees(float(p)) - gp['pitch'])
            dr = abs(math.degrees(float(r)) - gp['roll'])
            dh = abs(float(h) - gp['height'])
            if dp > self.plane_atol_deg or dr > self.plane_atol_deg or dh > self.plane_atol_m:
                raise ValueError(
                    f'{who}: ground_pose of {where} is inconsistent: the plane '
                    f'{plane.tolist()} gives pitch {math.degrees(float(p)):.4f} deg, roll '
                    f'{math.degrees(float(r)):.4f} deg, height {float(h):.4f} m, but the info '
                    f'says {gp["pitch"]}, {gp["roll"]}, {gp["height"]}'
                )
            # the stored plane, normalised, in KITTI's sign (normal up, b < 0)
            sign = -1.0 if plane[1] > 0 else 1.0
            out['plane'] = [float(v) for v in plane * (sign / np.linalg.norm(plane[:3]))]
        return out

    def _load_pose(self, results: dict) -> Dict[str, Any]:
        """The validated ``ground_pose`` of ``results``, or the nominal fallback."""
        where = image_name(results)
        gp = results.get('ground_pose')
        if gp is not None:
            return self._validated(gp, where)
        who = type(self).__name__
        if self.strict:
            raise KeyError(
                f'{who}(strict=True): no ground_pose in the info of {where}; create the infos '
                'with the MoGDE converter (tools/dataset_converters/create_kitti_infos.py)'
            )
        self.num_fallbacks += 1
        if self.num_fallbacks == 1:
            warnings.warn(
                f'{who}: no ground_pose in the info of {where}; using the nominal pose (pitch '
                f"0, roll 0, height {self.nominal_height} m, source='nominal'). Further "
                'fallbacks of this transform are counted in num_fallbacks without a warning.',
                stacklevel=3,
            )
        return make_ground_pose(0.0, 0.0, self.nominal_height, 'nominal')

    def __repr__(self) -> str:
        return (
            f'{self.__class__.__name__}(strict={self.strict}, nominal_height={self.nominal_height})'
        )


@TRANSFORMS.register_module()
class LoadGroundPose(_GroundPoseLoading, CameraTrackingTransform):
    """Put the frame's ground pose into ``results['ground_pose']`` and start the camera state.

    mmdet3d's ``Det3DDataset.parse_data_info`` / ``KittiDataset.parse_data_info`` (also with
    ``load_type='fov_image_based'``) return the info dict itself with paths made absolute, so a
    top-level ``ground_pose`` key written by the converter reaches the pipeline unchanged; no
    dataset subclass is needed. This transform validates it (:class:`_GroundPoseLoading`) and
    starts the per-sample camera bookkeeping (``input_cam2img``, ``img_warp``,
    ``cam_rotation``; see :mod:`.camera_state`), so it must come right after the loading
    transforms and before any geometric transform.

    Required keys: ``img``, ``cam2img`` (``LoadImageFromFileMono3D``). Added keys:
    ``ground_pose``, ``input_cam2img``, ``img_warp``, ``cam_rotation``.

    Args: those of :class:`_GroundPoseLoading` (``strict``, ``nominal_height``,
    ``plane_atol_deg``, ``plane_atol_m``).
    """

    def apply_camera_change(self, results: dict) -> dict:
        """Load and validate ``results['ground_pose']`` (the camera is not changed).

        Args:
            results: Result dict from the loading transforms, with the camera entries.

        Returns:
            The same dict with ``ground_pose`` (validated).
        """
        results['ground_pose'] = self._load_pose(results)
        return results


#: records of stock transforms that move the 3D scene other than by the horizontal flip
_SCENE_MOVES = ('pcd_rotation', 'pcd_trans', 'pcd_scale_factor')


@TRANSFORMS.register_module()
class LoadStockGroundPose(_GroundPoseLoading, BaseTransform):
    """The frame's ground pose in a pipeline of stock mmdet3d transforms, put last.

    Stock transforms leave the info's ``ground_pose`` untouched, and of those that mono3D
    pipelines use only ``RandomFlip3D`` changes the 3D scene: it mirrors the 3D labels
    (``pcd_horizontal_flip``) with the image (``flip``). This transform, placed after them
    (right before packing), validates the info's pose like :class:`LoadGroundPose` and applies
    that mirror (``flip_ground_pose``: roll -> -roll). Resizes, crops and affine warps move
    pixels only.

    Required keys: the info's ``ground_pose`` (or the fallback of
    :class:`_GroundPoseLoading`). Modified key: ``ground_pose``.

    Args: those of :class:`_GroundPoseLoading`.

    Raises (per sample): ``ValueError`` when the image and the 3D labels were not flipped
    together; ``NotImplementedError`` for a BEV vertical flip or a recorded 3D rotation /
    translation / scaling (``GlobalRotScaleTrans``); ``RuntimeError`` when a MoGDE transform
    ran (use :class:`LoadGroundPose` there).
    """

    def transform(self, results: dict) -> dict:
        """Load the pose and mirror it if the stock flip mirrored the scene.

        Args:
            results: The results after the stock geometric transforms.

        Returns:
            The same dict with ``ground_pose`` of the image the network sees.
        """
        where = image_name(results)
        who = type(self).__name__
        tracked = [key for key in CAMERA_KEYS if key in results]
        if tracked:
            raise RuntimeError(
                f'{who}: {where} went through MoGDE transforms ({", ".join(tracked)} in the '
                'results), which keep ground_pose themselves: use LoadGroundPose first instead'
            )
        if results.get('pcd_vertical_flip', False):
            raise NotImplementedError(f'{who}: a BEV vertical flip of {where} has no image flip')
        for key in _SCENE_MOVES:
            value = results.get(key)
            if value is not None and not _is_identity(key, value):
                raise NotImplementedError(
                    f'{who}: {where} has {key} (GlobalRotScaleTrans), a 3D change the ground '
                    'pose is not moved by here'
                )
        mirrored = bool(results.get('pcd_horizontal_flip', False))
        if bool(results.get('flip', False)) != mirrored:
            raise ValueError(
                f'{who}: {where} has flip={results.get("flip")} but pcd_horizontal_flip='
                f'{mirrored}: the image and the 3D labels must be flipped together '
                '(RandomFlip3D with sync_2d=True)'
            )
        pose = self._load_pose(results)
        results['ground_pose'] = flip_ground_pose(pose) if mirrored else pose
        return results


def _is_identity(key: str, value: Any) -> bool:
    """Whether a recorded 3D rotation / translation / scale factor changes nothing."""
    v = np.asarray(value, dtype=np.float64)
    if key == 'pcd_rotation':
        return v.shape[-2:] == v.shape[-1:] * 2 and np.allclose(v, np.eye(v.shape[-1]))
    if key == 'pcd_scale_factor':
        return bool(np.allclose(v, 1.0))
    return bool(np.allclose(v, 0.0))


@TRANSFORMS.register_module()
class ShuffledGroundPose(BaseTransform):
    """Give every sample the ground pose of another sample of the same info file.

    The test-time ablation "is the ground depth used?": a +MoGDE detector tested with the GDE's
    ``pose_source='gt'`` after this transform builds its ground depth from another scene's
    pose, so any AP it loses is AP the ground depth carried. Sample ``i`` (in the info file's
    order) gets the pose of sample ``(i + offset) mod N``: a fixed derangement, the same in
    every run. Put it right after :class:`LoadGroundPose`, in a pipeline without flips or
    camera-pose changes (the poses are those of the unmoved cameras).

    Required keys: ``sample_idx``. Modified keys: ``ground_pose`` (and
    ``ground_pose_shuffled_from``: the sample whose pose it is).

    Args:
        ann_file: the mmdet3d info file (``data_list`` with ``sample_idx`` and ``ground_pose``).
        offset: how many samples on the pose is taken from; not a multiple of the sample count.

    Raises:
        FileNotFoundError / ValueError: a missing file, fewer than 2 samples, a sample without
            ``ground_pose``, or an offset that gives a sample its own pose (named).
        KeyError (per sample): a ``sample_idx`` the info file does not hold.
    """

    def __init__(self, ann_file: str, offset: int = 1) -> None:
        import os

        import mmengine

        if not os.path.isfile(ann_file):
            raise FileNotFoundError(f'ShuffledGroundPose: info file not found: {ann_file}')
        infos = mmengine.load(ann_file)
        data = infos.get('data_list') if isinstance(infos, dict) else None
        if not isinstance(data, list) or len(data) < 2:
            raise ValueError(f'ShuffledGroundPose: {ann_file} needs a data_list of >= 2 samples')
        missing = [str(d.get('sample_idx')) for d in data if not d.get('ground_pose')]
        if missing:
            raise ValueError(
                f'ShuffledGroundPose: samples {missing[:5]} of {ann_file} have no ground_pose'
            )
        n = len(data)
        if int(offset) % n == 0:
            raise ValueError(
                f'ShuffledGroundPose: offset {offset} gives every sample of {ann_file} ({n}) '
                'its own pose'
            )
        ids = [int(d['sample_idx']) for d in data]
        self.poses = {i: dict(d['ground_pose']) for i, d in zip(ids, data)}
        self.source_of = {ids[k]: ids[(k + int(offset)) % n] for k in range(n)}
        self.ann_file, self.offset = ann_file, int(offset)

    def transform(self, results: dict) -> dict:
        """Replace ``results['ground_pose']`` with the pose of the sample ``offset`` on."""
        idx = int(results['sample_idx'])
        if idx not in self.source_of:
            raise KeyError(f'ShuffledGroundPose: sample {idx} is not in {self.ann_file}')
        source = self.source_of[idx]
        results['ground_pose'] = dict(self.poses[source])
        results['ground_pose_shuffled_from'] = source
        return results
