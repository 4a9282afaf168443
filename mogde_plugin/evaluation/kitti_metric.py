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
  sample's predictions back with the inverse of the packed ``cam_rotation``
  (`mogde_plugin.structures.boxes.undo_camera_rotation`) before anything else reads them;
  samples whose ``cam_rotation`` is the identity (or absent, for pipelines without the MoGDE
  transforms) are left untouched, so unperturbed evaluation is unchanged.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import mmengine
import numpy as np
from mmdet3d.evaluation.metrics import KittiMetric
from mmdet3d.registry import METRICS
from mmengine.logging import MMLogger, print_log

from mogde_plugin.structures.boxes import undo_camera_rotation

from .kitti_eval import kitti_eval

__all__ = ['MoGDEKittiMetric', 'format_kitti_result_line']

#: Name of the metric in the errors of :func:`undo_camera_rotation`.
_UNDO_WHO = 'MoGDEKittiMetric(undo_camera_perturbation=True)'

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


def _rotation_angle_deg(R: Any) -> float:
    """Angle of a rotation matrix ``(3, 3)`` in degrees, ``acos((trace R - 1) / 2)``."""
    cos = (np.trace(np.asarray(R, dtype=np.float64)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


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
            undone = self.undo_camera_perturbation and undo_camera_rotation(
                data_sample, who=_UNDO_WHO
            )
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
