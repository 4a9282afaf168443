"""``MoGDEKittiMetric``: mmdet3d's ``KittiMetric`` with CPU-correct BEV / 3D evaluation.

Same config keys, same result names (``<pred_name>/KITTI/<Class>_<2D|BEV|3D>_AP<11|40>_...``)
as ``KittiMetric``, so a config switches by changing ``type`` alone::

    val_evaluator = dict(type='MoGDEKittiMetric', ann_file=..., metric='bbox')

Differences from ``KittiMetric``:

- `kitti_evaluate` runs `mogde_plugin.evaluation.kitti_eval.kitti_eval` (mmdet3d's KITTI
  protocol with exact float64 rotated-box overlaps) instead of mmdet3d's numba-CUDA one,
  which fails without CUDA and scores identical boxes IoU 0 in its simulator.
- KITTI submission files (``submission_prefix``, e.g. with ``format_only=True``) are named
  after the KITTI frame (the stem of the image file in the info file, e.g. ``000001.txt``)
  rather than after the dataset index, which differs from the frame id for any split but
  the full training set (val frame 000001 is dataset index 0), so the official devkit
  scores each file against its own label file. One file is written per evaluated image,
  empty when it has no detections, as the devkit needs. For 2D-only results the
  dimensions are written per box (``KittiMetric`` reverses the rows of the array instead).
- Test-time camera perturbation (``RandomCameraPose`` in the test pipeline, the robustness
  evaluation of docs/robustness.md): the ground truth is read from ``ann_file``, i.e. in the
  ORIGINAL camera frame, while a model that saw a rotated image predicts in the rotated
  frame. With ``undo_camera_perturbation=True`` (the default) ``process`` maps each
  sample's predictions back with the inverse of the packed ``cam_rotation`` (see
  :func:`undo_camera_rotation`) before anything else reads them; samples whose
  ``cam_rotation`` is the identity (or absent, for pipelines without the MoGDE transforms)
  are left untouched, so unperturbed evaluation is unchanged.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

import mmengine
import numpy as np
import torch
from mmdet3d.evaluation.metrics import KittiMetric
from mmdet3d.registry import METRICS
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.logging import MMLogger, print_log

from mogde_plugin.datasets.transforms.camera_pose import rotate_camera_boxes
from mogde_plugin.datasets.transforms.camera_state import split_projection
from mogde_plugin.geometry.camera import rotation_homography

from .kitti_eval import kitti_eval

__all__ = ['MoGDEKittiMetric', 'format_kitti_result_line', 'undo_camera_rotation']

#: Largest deviation from orthonormality accepted for a packed ``cam_rotation``.
ROTATION_ATOL = 1e-5

#: Key of each processed result holding the angle (degrees) of the rotation undone on it
#: (0 when none); ignored by ``format_results``, which only reads ``pred_instances*``.
UNDONE_ANGLE_KEY = 'undone_camera_rotation_deg'


def format_kitti_result_line(
    name: str,
    alpha: float,
    bbox: np.ndarray,
    dimensions_lhw: np.ndarray,
    location: np.ndarray,
    rotation_y: float,
    score: float,
) -> str:
    """One line of a KITTI result file (16 fields; truncation and occlusion written as -1).

    Args:
        name: class name.
        alpha: observation angle.
        bbox: ``(4,)`` image box x1, y1, x2, y2.
        dimensions_lhw: ``(3,)`` as (l, h, w); written in KITTI's h, w, l order.
        location: ``(3,)`` bottom centre in the camera frame.
        rotation_y: rotation about the camera y axis.
        score: detection score.
    """
    length, height, width = (float(v) for v in dimensions_lhw)
    x1, y1, x2, y2 = (float(v) for v in bbox)
    x, y, z = (float(v) for v in location)
    return (
        f'{name} -1 -1 {float(alpha):.4f} {x1:.4f} {y1:.4f} {x2:.4f} {y2:.4f} '
        f'{height:.4f} {width:.4f} {length:.4f} {x:.4f} {y:.4f} {z:.4f} '
        f'{float(rotation_y):.4f} {float(score):.6f}'
    )


def _describe(data_sample: Mapping[str, Any]) -> str:
    """``sample_idx`` and image path of a data sample, for error messages."""
    parts = [f'{k}={data_sample[k]}' for k in ('sample_idx', 'img_path') if k in data_sample]
    return ', '.join(parts) if parts else 'a data sample without sample_idx / img_path'


def _rotation_angle_deg(R: Any) -> float:
    """Angle of a rotation matrix ``(3, 3)`` in degrees, ``acos((trace R - 1) / 2)``."""
    cos = (np.trace(np.asarray(R, dtype=np.float64)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _rotation_was_applied(data_sample: Mapping[str, Any]) -> bool:
    """Whether metas other than ``cam_rotation`` say a camera rotation was applied."""
    delta = data_sample.get('cam_pose_delta')
    if delta is not None and np.any(np.asarray(delta, dtype=np.float64) != 0):
        return True
    warp = data_sample.get('img_warp')
    if warp is not None:
        warp = np.asarray(warp, dtype=np.float64)
        if warp.shape == (3, 3) and not np.allclose(warp[2], (0.0, 0.0, warp[2, 2]), atol=1e-12):
            return True  # a projective (not affine) pixel map: only a rotation makes one
    return False


def undo_camera_rotation(data_sample: Dict[str, Any]) -> bool:
    """Map the predictions of one sample from the rotated camera frame back to the original.

    ``RandomCameraPose`` moved the scene by ``X -> R (X + t) - t`` (``R`` = the packed
    ``cam_rotation``, ``t`` = the colour camera's offset in ``cam2img = [K | K t]``) and warped
    the image by ``H = K R K^-1``. The inverse is applied here, symmetric with the transform:

    - ``pred_instances_3d.bboxes_3d`` (``CameraInstance3DBoxes``) ->
      ``rotate_camera_boxes(boxes, R^T, t)``: gravity centres exact, dimensions kept, yaw =
      the back-rotated heading projected on the camera x-z plane (the tilt a rotated upright
      box would have is dropped, as in the transform). The metric recomputes the 2D boxes of
      3D predictions from these boxes with the info's ``P2``, so those follow.
    - ``pred_instances.bboxes`` (2D-only predictions, pixels of the loaded image size) ->
      enclosing box of the four corners mapped by ``H^-1 = K R^T K^-1``, clipped to
      ``ori_shape`` when present. Exact for the corners; the enclosing box of a rolled box is
      larger than the box itself (a ``w x h`` box about ``h |roll|`` wider and ``w |roll|``
      taller, roll in radians).

    Samples without ``cam_rotation``, or with the identity, are left unchanged.

    Args:
        data_sample: one sample as ``BaseMetric.process`` receives it (a dict holding the
            metainfo keys and ``pred_instances_3d`` / ``pred_instances`` dicts); modified in
            place (new box objects are stored, the caller's box objects are not changed).

    Returns:
        True if predictions were mapped back (``cam_rotation`` present and not the identity).

    Raises:
        KeyError: the metas say a rotation was applied (``cam_pose_delta`` non-zero or a
            projective ``img_warp``) but ``cam_rotation`` is missing, or ``cam_rotation`` is
            there but ``cam2img`` is not.
        ValueError: ``cam_rotation`` is not a 3x3 rotation, the sample was flipped after the
            rotation, or the 3D predictions are not camera boxes.
    """
    who = 'MoGDEKittiMetric(undo_camera_perturbation=True)'
    if 'cam_rotation' not in data_sample or data_sample['cam_rotation'] is None:
        if _rotation_was_applied(data_sample):
            raise KeyError(
                f'{who}: {_describe(data_sample)} was perturbed by a camera rotation '
                '(cam_pose_delta / img_warp) but its metas have no cam_rotation, so its '
                'predictions cannot be mapped back to the frame of the ground truth. Pack '
                "with MoGDEPack3DDetInputs (or add 'cam_rotation' and 'cam2img' to "
                'Pack3DDetInputs.meta_keys).'
            )
        return False
    R = np.asarray(data_sample['cam_rotation'], dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f'{who}: cam_rotation of {_describe(data_sample)} is not a finite 3x3')
    if not np.allclose(R @ R.T, np.eye(3), rtol=0.0, atol=ROTATION_ATOL) or np.linalg.det(R) <= 0:
        raise ValueError(
            f'{who}: cam_rotation of {_describe(data_sample)} is not a rotation: {R.tolist()}'
        )
    if np.array_equal(R, np.eye(3)):
        return False
    if data_sample.get('flip', False):
        raise ValueError(
            f'{who}: {_describe(data_sample)} was flipped after its camera rotation; '
            'test-time flips are not supported with a camera perturbation'
        )
    if data_sample.get('cam2img') is None:
        raise KeyError(
            f'{who}: {_describe(data_sample)} has a cam_rotation but no cam2img in its metas: '
            'the rotation centre (the camera offset t of cam2img = [K | K t]) is unknown'
        )
    K, t = split_projection(data_sample['cam2img'])

    pred_3d = data_sample.get('pred_instances_3d')
    if pred_3d is not None and 'bboxes_3d' in pred_3d:
        boxes = pred_3d['bboxes_3d']
        if not isinstance(boxes, CameraInstance3DBoxes):
            raise ValueError(
                f'{who}: the 3D predictions of {_describe(data_sample)} are '
                f'{type(boxes).__name__}, not CameraInstance3DBoxes: cannot undo a camera '
                'rotation on them'
            )
        tensor = boxes.tensor
        back = rotate_camera_boxes(tensor.detach().cpu().numpy(), R.T, t)
        moved = copy.copy(boxes)  # same box type and settings; keeps the tensor's dtype
        moved.tensor = torch.as_tensor(back, dtype=tensor.dtype, device=tensor.device)
        pred_3d['bboxes_3d'] = moved

    pred_2d = data_sample.get('pred_instances')
    if pred_2d is not None and 'bboxes' in pred_2d and len(pred_2d['bboxes']):
        bboxes = pred_2d['bboxes']
        bb = np.asarray(torch.as_tensor(bboxes).detach().cpu().numpy(), dtype=np.float64)
        x1, y1, x2, y2 = bb[:, 0], bb[:, 1], bb[:, 2], bb[:, 3]
        corners = np.stack(
            [
                np.stack([x1, y1], 1),
                np.stack([x2, y1], 1),
                np.stack([x2, y2], 1),
                np.stack([x1, y2], 1),
            ],
            axis=1,
        )
        H_inv = rotation_homography(K, R.T)
        p = np.concatenate([corners, np.ones_like(corners[..., :1])], axis=-1) @ H_inv.T
        uv = p[..., :2] / p[..., 2:3]
        new = bb.copy()
        new[:, :2] = uv.min(axis=1)
        new[:, 2:4] = uv.max(axis=1)
        if data_sample.get('ori_shape') is not None:
            height, width = data_sample['ori_shape'][:2]
            new[:, [0, 2]] = new[:, [0, 2]].clip(0, width - 1)
            new[:, [1, 3]] = new[:, [1, 3]].clip(0, height - 1)
        like = torch.as_tensor(bboxes)
        pred_2d['bboxes'] = torch.as_tensor(new, dtype=like.dtype, device=like.device)
    return True


@METRICS.register_module()
class MoGDEKittiMetric(KittiMetric):
    """KITTI metric whose BEV / 3D (and 2D) AP are right on CPU; see the module docstring.

    Takes ``KittiMetric``'s arguments (``ann_file``, ``metric``, ``pcd_limit_range``,
    ``prefix``, ``pklfile_prefix``, ``default_cam_key``, ``format_only``,
    ``submission_prefix``, ``collect_device``, ``backend_args``) and one more:

    Args:
        undo_camera_perturbation: map the predictions of every sample whose metas hold a
            non-identity ``cam_rotation`` (a test-time ``RandomCameraPose``) back to the
            original camera frame, where the ground truth of ``ann_file`` lives
            (:func:`undo_camera_rotation`). Default True; False evaluates the predictions as
            they are (in the rotated frame), which only shows what the undo is for.
    """

    def __init__(self, *args: Any, undo_camera_perturbation: bool = True, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not isinstance(undo_camera_perturbation, bool):
            raise TypeError(
                'MoGDEKittiMetric: undo_camera_perturbation must be True or False, got '
                f'{undo_camera_perturbation!r}'
            )
        self.undo_camera_perturbation = undo_camera_perturbation

    def process(self, data_batch: Any, data_samples: Sequence[dict]) -> None:
        """``KittiMetric.process``, after undoing any test-time camera rotation.

        Args:
            data_batch: the batch from the dataloader (unused, as in ``KittiMetric``).
            data_samples: the model's outputs as dicts (metainfo keys at the top level).
        """
        angles = []
        for data_sample in data_samples:
            undone = self.undo_camera_perturbation and undo_camera_rotation(data_sample)
            angles.append(_rotation_angle_deg(data_sample['cam_rotation']) if undone else 0.0)
        super().process(data_batch, data_samples)
        for result, angle in zip(self.results[len(self.results) - len(angles) :], angles):
            result[UNDONE_ANGLE_KEY] = angle

    def compute_metrics(self, results: List[dict]) -> Dict[str, float]:
        """``KittiMetric.compute_metrics``; first logs how many samples were mapped back.

        Args:
            results: the processed results of the whole dataset.

        Returns:
            The same metrics (names and values) as ``KittiMetric.compute_metrics``.
        """
        angles = np.array([r.get(UNDONE_ANGLE_KEY, 0.0) for r in results], dtype=np.float64)
        moved = angles[angles > 0]
        if len(moved):
            print_log(
                f'MoGDEKittiMetric: predictions of {len(moved)} of {len(angles)} samples mapped '
                'back from a rotated camera to the ground truth frame (rotation angle median '
                f'{np.median(moved):.2f}, max {moved.max():.2f} degrees)',
                logger='current',
            )
        return super().compute_metrics(results)

    def kitti_evaluate(
        self,
        results_dict: dict,
        gt_annos: List[dict],
        metric: Optional[str] = None,
        classes: Optional[List[str]] = None,
        logger: Optional[MMLogger] = None,
    ) -> Dict[str, float]:
        """Evaluate in the KITTI protocol (same keys as ``KittiMetric.kitti_evaluate``).

        Args:
            results_dict: ``{prediction name: list of KITTI annotation dicts}`` as made by
                ``format_results`` ('pred_instances_3d' gets 2D, BEV and 3D AP,
                'pred_instances' 2D only).
            gt_annos: ground-truth KITTI annotation dicts, one per image.
            metric: 'img_bbox' restricts every result to 2D AP.
            classes: class names to evaluate.
            logger: where to print the result tables ('silent' for none).

        Returns:
            ``{f'{name}/KITTI/...': AP}`` rounded to 4 decimals.
        """
        ap_dict: Dict[str, float] = {}
        for name in results_dict:
            if name == 'pred_instances' or metric == 'img_bbox':
                eval_types = ['bbox']
            else:
                eval_types = ['bbox', 'bev', '3d']
            ap_result_str, ap_dict_ = kitti_eval(
                gt_annos, results_dict[name], classes, eval_types=eval_types
            )
            for ap_type, ap in ap_dict_.items():
                ap_dict[f'{name}/{ap_type}'] = float(f'{ap:.4f}')
            print_log(f'Results of {name}:\n' + ap_result_str, logger=logger)
        return ap_dict

    def bbox2result_kitti(
        self,
        net_outputs: List[dict],
        sample_idx_list: List[int],
        class_names: List[str],
        pklfile_prefix: Optional[str] = None,
        submission_prefix: Optional[str] = None,
    ) -> List[dict]:
        """``KittiMetric.bbox2result_kitti``, with submission files named by KITTI frame."""
        det_annos = super().bbox2result_kitti(
            net_outputs, sample_idx_list, class_names, pklfile_prefix, None
        )
        if submission_prefix is not None:
            self.write_submission(det_annos, sample_idx_list, submission_prefix)
        return det_annos

    def bbox2result_kitti2d(
        self,
        net_outputs: List[dict],
        sample_idx_list: List[int],
        class_names: List[str],
        pklfile_prefix: Optional[str] = None,
        submission_prefix: Optional[str] = None,
    ) -> List[dict]:
        """``KittiMetric.bbox2result_kitti2d``, with submission files named by KITTI frame."""
        det_annos = super().bbox2result_kitti2d(
            net_outputs, sample_idx_list, class_names, pklfile_prefix, None
        )
        if submission_prefix is not None:
            self.write_submission(det_annos, sample_idx_list, submission_prefix)
        return det_annos

    def frame_name(self, sample_idx: int) -> str:
        """KITTI frame name (e.g. ``'000001'``) of dataset index ``sample_idx``.

        The stem of the camera image path in the info file, else the info's own
        ``sample_idx`` (the frame id in mmdet3d's KITTI infos) as six digits.
        """
        info = self.data_infos[sample_idx]
        img_path = info.get('images', {}).get(self.default_cam_key, {}).get('img_path')
        if img_path:
            return Path(img_path).stem
        if 'sample_idx' in info:
            return f'{int(info["sample_idx"]):06d}'
        raise KeyError(
            f'info {sample_idx} of {self.ann_file} has neither images.{self.default_cam_key}'
            '.img_path nor sample_idx: cannot name its KITTI result file'
        )

    def write_submission(
        self, det_annos: List[dict], sample_idx_list: List[int], submission_prefix: str
    ) -> List[str]:
        """Write one KITTI result file per image (empty when it has no detections).

        Args:
            det_annos: KITTI annotation dicts of the detections, one per image.
            sample_idx_list: dataset index of each image.
            submission_prefix: output directory.

        Returns:
            The written file paths.
        """
        if len(det_annos) != len(sample_idx_list):
            raise ValueError(f'{len(det_annos)} results for {len(sample_idx_list)} images')
        mmengine.mkdir_or_exist(submission_prefix)
        names = [self.frame_name(idx) for idx in sample_idx_list]
        seen: Dict[str, int] = {}
        for idx, name in zip(sample_idx_list, names):
            if name in seen:
                raise ValueError(
                    f'dataset indices {seen[name]} and {idx} both map to KITTI frame {name}: '
                    'their result files would overwrite each other'
                )
            seen[name] = idx
        paths = []
        for anno, name in zip(det_annos, names):
            lines = [
                format_kitti_result_line(
                    anno['name'][k],
                    anno['alpha'][k],
                    anno['bbox'][k],
                    anno['dimensions'][k],
                    anno['location'][k],
                    anno['rotation_y'][k],
                    anno['score'][k],
                )
                for k in range(len(anno['name']))
            ]
            path = os.path.join(submission_prefix, f'{name}.txt')
            with open(path, 'w') as f:
                f.write(''.join(line + '\n' for line in lines))
            paths.append(path)
        print_log(
            f'Wrote {len(paths)} KITTI result files to {submission_prefix}',
            logger='current',
        )
        return paths
