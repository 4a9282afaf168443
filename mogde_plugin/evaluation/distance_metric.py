"""``MoGDEDistanceKittiMetric``: the KITTI figures of ``MoGDEKittiMetric`` plus per-distance ones.

A drop-in for ``MoGDEKittiMetric`` (same arguments, same ``KITTI/...`` results, computed by
it) that adds, for every prediction set with 3D boxes and every distance bin (default
0-20, 20-40 and 40+ m of ground-truth depth, i.e. camera ``z``):

- KITTI AP40 (2D, BEV, 3D; easy / moderate / hard; strict and loose IoU) inside the bin,
  `distance_eval.distance_binned_kitti_eval`;
- the number of counted ground-truth objects per class and difficulty inside the bin;
- the mean absolute (m) and relative depth error of the matched objects,
  `distance_eval.depth_errors_by_bin`, over the KITTI assignment of
  `distance_eval.kitti_assignment`;

and, when the model predicts a camera pose (``pred_ground_pose``, see ``MoGDEMono3D``), the
mean absolute pitch and roll error in degrees, `distance_eval.ground_pose_errors`::

    val_evaluator = dict(type='MoGDEDistanceKittiMetric', ann_file=..., metric='bbox',
                         distance_bins=[(0, 20), (20, 40), (40, None)])

Result names (after the metric's prefix, ``'Kitti metric'`` as for ``KittiMetric``)::

    pred_instances_3d/KITTI/Car_3D_AP40_moderate_strict          (MoGDEKittiMetric's)
    pred_instances_3d/Distance/0-20m/Car_3D_AP40_moderate_strict (AP40 inside the bin)
    pred_instances_3d/Distance/0-20m/Car_num_gt_moderate         (counted objects)
    pred_instances_3d/Distance/0-20m/Car_depth_abs_err_m         (matched objects)
    pred_instances_3d/Distance/0-20m/Car_depth_rel_err
    pred_instances_3d/Distance/0-20m/Car_depth_num_matched
    pred_instances_3d/Distance/all/Car_depth_abs_err_m           (all depths)
    pose/pitch_abs_err_deg, pose/roll_abs_err_deg, pose/num_images

A bin without a counted object of a class at a difficulty has AP (and depth errors) NaN and
``num_gt`` 0: "no objects", which an AP of 0 would hide. docs/experiments.md states the rules
(what is ignored in a bin, which detection is matched to which object, which images count for
the pose) and shows the metric on kitti_mini.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Dict, List, Optional

from mmdet3d.registry import METRICS
from mmengine.logging import MMLogger, print_log

from .distance_eval import (
    DEFAULT_DISTANCE_BINS,
    DIFFICULTIES,
    KITTI_CLASS_IDS,
    OVERLAP_KINDS,
    UNMEASURED_POSE_SOURCES,
    check_distance_bins,
    depth_errors_by_bin,
    distance_binned_kitti_eval,
    ground_pose_errors,
)
from .kitti_metric import MoGDEKittiMetric

__all__ = ['MoGDEDistanceKittiMetric']

#: Keys of the processed results holding the predicted / ground-truth pose of a sample.
PRED_POSE_KEY = 'mogde_pred_ground_pose'
GT_POSE_KEY = 'mogde_gt_ground_pose'


@METRICS.register_module()
class MoGDEDistanceKittiMetric(MoGDEKittiMetric):
    """``MoGDEKittiMetric`` plus AP40, depth errors and pose errors per distance bin.

    Takes ``MoGDEKittiMetric``'s arguments and these (see the module docstring for the
    result names):

    Args:
        distance_bins: ``[(low, high), ...]`` ground-truth depth bins in metres, ``high``
            None for no upper end (`check_distance_bins`). Default 0-20, 20-40, 40+.
        depth_difficulty: 'easy', 'moderate' or 'hard': the ground truth whose depth errors
            are measured. Default 'moderate'.
        depth_match_overlap: overlap that matches detections to ground truth for the depth
            errors, at the class's strict KITTI threshold: 'bbox' (image boxes, the default,
            which does not depend on the depth being measured), 'bev' or '3d'.
        unmeasured_pose_sources: ground-truth pose sources that are not a measurement
            (`ground_pose_errors`). Default ('nominal',).
    """

    def __init__(
        self,
        *args: Any,
        distance_bins: Sequence[Sequence[Optional[float]]] = DEFAULT_DISTANCE_BINS,
        depth_difficulty: str = 'moderate',
        depth_match_overlap: str = 'bbox',
        unmeasured_pose_sources: Sequence[str] = UNMEASURED_POSE_SOURCES,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        who = 'MoGDEDistanceKittiMetric'
        try:
            self.distance_bins = check_distance_bins(distance_bins)
        except (TypeError, ValueError) as err:
            raise ValueError(f'{who}: {err}') from None
        if depth_difficulty not in DIFFICULTIES:
            raise ValueError(
                f'{who}: depth_difficulty must be one of {DIFFICULTIES}, got {depth_difficulty!r}'
            )
        if depth_match_overlap not in OVERLAP_KINDS:
            raise ValueError(
                f'{who}: depth_match_overlap must be one of {tuple(OVERLAP_KINDS)}, '
                f'got {depth_match_overlap!r}'
            )
        if isinstance(unmeasured_pose_sources, str):
            raise ValueError(f'{who}: unmeasured_pose_sources must be a list of source names')
        self.depth_difficulty = depth_difficulty
        self.depth_match_overlap = depth_match_overlap
        self.unmeasured_pose_sources = tuple(unmeasured_pose_sources)

    def process(self, data_batch: Any, data_samples: Sequence[dict]) -> None:
        """``MoGDEKittiMetric.process``; also keeps each sample's predicted and true pose.

        The ground-truth pose is the sample's packed ``ground_pose`` (the pose of the image
        the model saw, after any test-time camera rotation or flip); `compute_metrics` falls
        back to the info file's ``ground_pose`` when the metas have none.
        """
        poses = [(s.get('pred_ground_pose'), s.get('ground_pose')) for s in data_samples]
        super().process(data_batch, data_samples)
        for result, (pred, gt) in zip(self.results[len(self.results) - len(poses) :], poses):
            result[PRED_POSE_KEY] = None if pred is None else dict(pred)
            result[GT_POSE_KEY] = None if gt is None else dict(gt)

    def compute_metrics(self, results: List[dict]) -> Dict[str, float]:
        """``MoGDEKittiMetric.compute_metrics`` (with the distance figures) and pose errors.

        Args:
            results: the processed results of the whole dataset.

        Returns:
            The KITTI figures, the ``<name>/Distance/...`` figures of `kitti_evaluate` and,
            when any sample has a predicted pose, ``pose/pitch_abs_err_deg``,
            ``pose/roll_abs_err_deg`` and ``pose/num_images``.
        """
        metrics = super().compute_metrics(results)
        if self.format_only:
            return metrics
        preds = [r.get(PRED_POSE_KEY) for r in results]
        if all(p is None for p in preds):
            return metrics
        gts = []
        for r in results:
            gt = r.get(GT_POSE_KEY)
            if gt is None:
                gt = self.data_infos[r['sample_idx']].get('ground_pose')
            gts.append(gt)
        try:
            pose = ground_pose_errors(gts, preds, self.unmeasured_pose_sources)
        except ValueError as err:
            raise ValueError(f'MoGDEDistanceKittiMetric ({self.ann_file}): {err}') from None
        if not pose['num_images']:
            print_log(
                'MoGDEDistanceKittiMetric: the model predicts a pose, but no image has a '
                f'measured ground-truth pose (sources other than {self.unmeasured_pose_sources})'
                ': pose errors are NaN',
                logger='current',
            )
        # floats, as every other result (mmengine's JSON log keeps float metrics only)
        metrics.update({f'pose/{k}': _rounded(v) for k, v in pose.items()})
        return metrics

    def kitti_evaluate(
        self,
        results_dict: dict,
        gt_annos: List[dict],
        metric: Optional[str] = None,
        classes: Optional[List[str]] = None,
        logger: Optional[MMLogger] = None,
    ) -> Dict[str, float]:
        """``MoGDEKittiMetric.kitti_evaluate`` plus the distance figures of 3D predictions.

        Args:
            results_dict: ``{prediction name: list of KITTI annotation dicts}``.
            gt_annos: ground-truth KITTI annotation dicts, one per image.
            metric: 'img_bbox' restricts everything to 2D AP (no distance figures).
            classes: class names to evaluate.
            logger: where to print the result tables.

        Returns:
            ``MoGDEKittiMetric``'s ``{f'{name}/KITTI/...': AP}`` and, for each name with
            3D boxes, ``{f'{name}/Distance/{bin}/...': value}``.
        """
        ap_dict = super().kitti_evaluate(results_dict, gt_annos, metric, classes, logger)
        if metric == 'img_bbox':
            return ap_dict
        classes = [c for c in (classes or []) if c in KITTI_CLASS_IDS]
        for name, dt_annos in results_dict.items():
            if name == 'pred_instances' or not classes:
                continue
            figures = self.distance_figures(gt_annos, dt_annos, classes)
            for bin_key, values in figures.items():
                for key, value in values.items():
                    ap_dict[f'{name}/Distance/{bin_key}/{key}'] = _rounded(value)
            print_log(
                f'Distance figures of {name}:\n' + self.format_table(figures, classes),
                logger=logger,
            )
        return ap_dict

    def distance_figures(
        self,
        gt_annos: Sequence[Mapping[str, Any]],
        dt_annos: Sequence[Mapping[str, Any]],
        classes: Sequence[str],
    ) -> Dict[str, Dict[str, float]]:
        """AP40 (`distance_binned_kitti_eval`) and depth errors (`depth_errors_by_bin`) per bin.

        Returns:
            ``{bin_name: {figure: value}}``, bins in the configured order, then ``'all'``
            (depth errors only).
        """
        figures = distance_binned_kitti_eval(gt_annos, dt_annos, classes, self.distance_bins)
        depth = depth_errors_by_bin(
            gt_annos,
            dt_annos,
            classes,
            self.distance_bins,
            DIFFICULTIES.index(self.depth_difficulty),
            self.depth_match_overlap,
        )
        for bin_key, values in depth.items():
            figures.setdefault(bin_key, {}).update(values)
        return figures

    def format_table(
        self, figures: Mapping[str, Mapping[str, float]], classes: Sequence[str]
    ) -> str:
        """Text table: per bin and class, objects and AP40 at moderate, depth errors.

        Args:
            figures: `distance_figures`.
            classes: the evaluated classes.
        """
        diff = self.depth_difficulty
        head = (
            f'{"bin":>8} {"class":>11} {"gt(mod)":>7} {"3D AP40":>8} {"BEV AP40":>8} '
            f'{"2D AP40":>8} | {"gt(" + diff[:3] + ")":>7} {"matched":>7} '
            f'{"|dz| m":>8} {"|dz|/z":>8}'
        )
        lines = [head, '-' * len(head)]
        for bin_key, f in figures.items():
            for c in classes:
                ap = [
                    _cell(f.get(f'{c}_{kind}_AP40_moderate_strict'), 2)
                    for kind in ('3D', 'BEV', '2D')
                ]
                lines.append(
                    f'{bin_key:>8} {c:>11} {_cell(f.get(f"{c}_num_gt_moderate"), 0):>7} '
                    f'{ap[0]:>8} {ap[1]:>8} {ap[2]:>8} | '
                    f'{_cell(f.get(f"{c}_depth_num_gt"), 0):>7} '
                    f'{_cell(f.get(f"{c}_depth_num_matched"), 0):>7} '
                    f'{_cell(f.get(f"{c}_depth_abs_err_m"), 3):>8} '
                    f'{_cell(f.get(f"{c}_depth_rel_err"), 4):>8}'
                )
        return '\n'.join(lines)


def _rounded(value: float) -> float:
    """A result value as a float, 4 decimals (as ``MoGDEKittiMetric`` rounds AP); NaN kept."""
    value = float(value)
    return value if math.isnan(value) else float(f'{value:.4f}')


def _cell(value: Optional[float], digits: int) -> str:
    if value is None:
        return '-'
    if isinstance(value, float) and math.isnan(value):
        return 'n/a'
    return f'{value:.{digits}f}'
