"""The figures of an overfit run: car matching, depth and pose errors, ceiling AP, the table.

The overfit run (:mod:`mogde_plugin.analysis.overfit_run`, the command line
``tools/analysis_tools/overfit_kitti_mini.py``) trains detectors on a few KITTI frames and
scores them on the same frames; every number it reports is computed here.

Annotation dicts are KITTI annotation dicts (``mogde_plugin.evaluation.kitti_eval``): per
object ``name``, ``truncated``, ``occluded``, ``alpha``, ``bbox`` ``(N, 4)``, ``dimensions``
``(N, 3)`` as (l, h, w), ``location`` ``(N, 3)`` (camera frame, bottom centre),
``rotation_y`` ``(N,)`` and, for detections, ``score`` ``(N,)``.

- `match_cars`: every ground-truth Car to one predicted Car of its frame (best BEV IoU, else
  the nearest BEV centre within a radius).
- `depth_error_summary`: ``|z_pred - z_gt|`` over the matched cars.
- `ceiling_ap`: the Car AP40 the metric gives the ground truth itself, i.e. the highest AP
  the frames allow (fewer than 40 objects in a difficulty cannot fill KITTI's 40 recall
  points: N objects give at most ``(N - 1) / 40``).
- `pose_error_summary`: mean absolute pitch / roll error over the images that have a
  ground-truth pose (not the nominal fallback) and a predicted one.
- `format_report_table`: markdown table, one row per config and stage, the ceiling on top.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Optional

import numpy as np

from mogde_plugin.datasets.kitti_converter import kitti_difficulty
from mogde_plugin.evaluation import bev_overlap, box3d_overlap, kitti_eval
from mogde_plugin.evaluation.distance_eval import UNMEASURED_POSE_SOURCES, ground_pose_errors

__all__ = [
    'car_errors',
    'car_errors_markdown',
    'AP_KINDS',
    'DIFFICULTIES',
    'IOU_LEVELS',
    'NO_POSE_SOURCES',
    'camera_boxes',
    'car_ap_table',
    'ceiling_ap',
    'depth_error_summary',
    'format_report_table',
    'format_value',
    'loss_trend',
    'match_cars',
    'pose_error_summary',
]

DIFFICULTIES = ('easy', 'moderate', 'hard')
AP_KINDS = ('3D', 'BEV', '2D')
#: KITTI's Car IoU thresholds by result-key suffix.
IOU_LEVELS = {'strict': 0.7, 'loose': 0.5}
#: ``ground_pose['source']`` values that are not a measured pose (the converter's fallback).
NO_POSE_SOURCES = UNMEASURED_POSE_SOURCES


def camera_boxes(anno: Mapping[str, Any], index: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame 3D boxes of a KITTI annotation dict.

    Args:
        anno: KITTI annotation dict (see the module docstring).
        index: ``(M,)`` indices of the objects to take (default: all).

    Returns:
        ``(M, 7)`` float64 boxes ``(x, y, z, l, h, w, ry)``, ``(x, y, z)`` the bottom centre.
    """
    loc = np.asarray(anno['location'], np.float64).reshape(-1, 3)
    dims = np.asarray(anno['dimensions'], np.float64).reshape(-1, 3)
    rot = np.asarray(anno['rotation_y'], np.float64).reshape(-1)
    boxes = np.concatenate([loc, dims, rot[:, None]], axis=1)
    return boxes if index is None else boxes[np.asarray(index, dtype=np.int64)]


def match_cars(
    gt: Mapping[str, Any],
    det: Mapping[str, Any],
    min_radius_m: float = 2.0,
    rel_radius: float = 0.1,
) -> list[dict[str, Any]]:
    """Match every ground-truth Car of one frame to a predicted Car of the same frame.

    Rule: the predicted Car with the highest BEV IoU; when none overlaps the ground truth in
    BEV, the predicted Car whose BEV centre ``(x, z)`` is nearest, if it lies within
    ``max(min_radius_m, rel_radius * z_gt)``; else unmatched. A prediction may be matched to
    several cars (this measures localisation, not detection).

    Args:
        gt: KITTI annotation dict of the frame's ground truth (with ``bbox``, ``occluded``,
            ``truncated`` for the difficulty).
        det: KITTI annotation dict of its detections, with ``score``.
        min_radius_m: smallest radius of the nearest-centre fallback, metres.
        rel_radius: radius of the fallback as a fraction of the ground-truth depth.

    Returns:
        One dict per ground-truth Car, in label order: ``difficulty`` (0 easy, 1 moderate,
        2 hard, -1 none), ``gt_box`` / ``pred_box`` (x, y, z, l, h, w, ry; ``pred_box`` None
        when unmatched), ``gt_z``, ``pred_z``, ``score``, ``bev_iou`` and ``iou_3d`` of the
        match, ``rule`` (``'bev_iou'``, ``'nearest'`` or ``'none'``).
    """
    gt_cars = np.flatnonzero(np.asarray(gt['name']) == 'Car')
    det_cars = np.flatnonzero(np.asarray(det['name']) == 'Car')
    gt_box = camera_boxes(gt, gt_cars)
    det_box = camera_boxes(det, det_cars)
    if len(gt_cars) and len(det_cars):
        bev = np.asarray(bev_overlap(gt_box[:, [0, 2, 3, 5, 6]], det_box[:, [0, 2, 3, 5, 6]]))
        iou3d = np.asarray(box3d_overlap(gt_box, det_box))
    else:
        bev = iou3d = np.zeros((len(gt_cars), len(det_cars)))
    scores = np.asarray(det['score'], np.float64).reshape(-1)[det_cars]
    bboxes = np.asarray(gt['bbox'], np.float64).reshape(-1, 4)
    out: list[dict[str, Any]] = []
    for k, g in enumerate(gt_cars):
        height = bboxes[g, 3] - bboxes[g, 1]
        rec: dict[str, Any] = dict(
            difficulty=kitti_difficulty(height, int(gt['occluded'][g]), float(gt['truncated'][g])),
            gt_box=gt_box[k].tolist(),
            pred_box=None,
            gt_z=float(gt_box[k, 2]),
            pred_z=None,
            score=None,
            bev_iou=0.0,
            iou_3d=0.0,
            rule='none',
        )
        if len(det_cars):
            best = int(np.argmax(bev[k]))
            if bev[k, best] > 0:
                rec['rule'] = 'bev_iou'
            else:
                dist = np.hypot(*(det_box[:, [0, 2]] - gt_box[k, [0, 2]]).T)
                best = int(np.argmin(dist))
                radius = max(min_radius_m, rel_radius * rec['gt_z'])
                rec['rule'] = 'nearest' if dist[best] <= radius else 'none'
            if rec['rule'] != 'none':
                rec.update(
                    pred_box=det_box[best].tolist(),
                    pred_z=float(det_box[best, 2]),
                    score=float(scores[best]),
                    bev_iou=float(bev[k, best]),
                    iou_3d=float(iou3d[k, best]),
                )
        out.append(rec)
    return out


def depth_error_summary(matches: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean / median ``|z_pred - z_gt|`` (metres) over the matched cars, with the counts.

    Args:
        matches: records of `match_cars` (any number of frames).

    Returns:
        ``num_gt_cars``, ``num_matched``, ``num_matched_by_iou``,
        ``mean_abs_depth_error_m``, ``median_abs_depth_error_m`` (None without a match) over
        all ground-truth cars, and the same keys with ``_moderate`` over the cars of KITTI
        difficulty moderate (which includes easy).
    """

    def summary(recs: Sequence[Mapping[str, Any]], suffix: str) -> dict[str, Any]:
        errs = np.array([abs(m['pred_z'] - m['gt_z']) for m in recs if m['pred_z'] is not None])
        return {
            f'num_gt_cars{suffix}': len(recs),
            f'num_matched{suffix}': int(errs.size),
            f'num_matched_by_iou{suffix}': sum(m['rule'] == 'bev_iou' for m in recs),
            f'mean_abs_depth_error_m{suffix}': float(errs.mean()) if errs.size else None,
            f'median_abs_depth_error_m{suffix}': float(np.median(errs)) if errs.size else None,
        }

    moderate = [m for m in matches if m['difficulty'] in (0, 1)]
    return {**summary(matches, ''), **summary(moderate, '_moderate')}


def car_errors(
    matches: Sequence[Mapping[str, Any]], far_m: float = 1.0, worst: int = 5
) -> dict[str, Any]:
    """Depth and location errors of the matched cars, and the cars that are far off.

    Args:
        matches: records of `match_cars` (with ``frame`` where the run added it).
        far_m: a car whose location error exceeds this many metres is "far off".
        worst: how many of the largest location errors are listed.

    Returns:
        ``num_matched``, ``depth_abs_m`` and ``location_m`` (each ``{'mean', 'median',
        'max'}``, None without a match; location: Euclidean distance of the box centres),
        ``num_far_off`` and ``worst`` (up to ``worst`` records ``{'frame', 'gt_z',
        'depth_err_m', 'location_err_m', 'difficulty', 'rule'}``, largest location error first).
    """
    recs = [m for m in matches if m.get('pred_box') is not None]
    gt = np.array([m['gt_box'][:3] for m in recs], np.float64).reshape(-1, 3)
    pred = np.array([m['pred_box'][:3] for m in recs], np.float64).reshape(-1, 3)
    depth = np.abs(pred[:, 2] - gt[:, 2])
    loc = np.linalg.norm(pred - gt, axis=1)

    def stats(v: np.ndarray) -> Optional[dict[str, float]]:
        if not v.size:
            return None
        return dict(mean=float(v.mean()), median=float(np.median(v)), max=float(v.max()))

    order = np.argsort(-loc, kind='stable')[:worst]
    return dict(
        num_matched=len(recs),
        depth_abs_m=stats(depth),
        location_m=stats(loc),
        num_far_off=int((loc > far_m).sum()),
        worst=[
            dict(
                frame=recs[i].get('frame'),
                gt_z=float(gt[i, 2]),
                depth_err_m=float(pred[i, 2] - gt[i, 2]),
                location_err_m=float(loc[i]),
                difficulty=int(recs[i]['difficulty']),
                rule=recs[i]['rule'],
            )
            for i in order
        ],
    )


def car_errors_markdown(report: Mapping[str, Any], far_m: float = 1.0) -> str:
    """`car_errors` of every run and scored stage of an overfit report, as markdown tables.

    Args:
        report: an overfit report (``runs``, each with ``after`` and optionally
            ``also_scored`` scores holding ``cars``, the `match_cars` records).
        far_m: of `car_errors`.

    Returns:
        One summary table (a row per run and stage) and one table of the worst cars.
    """
    rows, worst = [], []
    for run in report['runs']:
        stages = [('after', run['after'])] + list(run.get('also_scored', {}).items())
        for stage, scores in stages:
            e = car_errors(scores['cars'], far_m)
            d, loc = e['depth_abs_m'], e['location_m']

            def cell(v: Optional[Mapping[str, float]]) -> str:
                return '-' if v is None else f'{v["mean"]:.3f} / {v["median"]:.3f} / {v["max"]:.2f}'

            name = f'{run["name"]} {stage}'
            rows.append(
                f'| {name} | {e["num_matched"]}/{len(scores["cars"])} | {cell(d)} | {cell(loc)} '
                f'| {e["num_far_off"]} |'
            )
            for w in e['worst']:
                worst.append(
                    f'| {name} | {w["frame"]} | {w["gt_z"]:.1f} | {w["depth_err_m"]:+.2f} | '
                    f'{w["location_err_m"]:.2f} | {w["difficulty"]} | {w["rule"]} |'
                )
    return (
        '\n'.join(
            [
                '| run | matched / cars | depth err (m) mean / median / max | location err (m) '
                f'mean / median / max | location err > {far_m:g} m |',
                '|---|---|---|---|---|',
                *rows,
                '',
                '| run | frame | gt depth (m) | depth err (m) | location err (m) | difficulty | '
                'match rule |',
                '|---|---|---|---|---|---|---|',
                *worst,
            ]
        )
        + '\n'
    )


def car_ap_table(ap_dict: Mapping[str, float], prefix: str = '') -> dict[str, float]:
    """The Car AP40 entries of a KITTI AP dict, under short names.

    Args:
        ap_dict: ``{f'{prefix}KITTI/Car_3D_AP40_moderate_strict': AP, ...}`` as returned by
            `kitti_eval` (``prefix=''``) or ``MoGDEKittiMetric`` (``'pred_instances_3d/'``).
        prefix: the key prefix before ``KITTI/``.

    Returns:
        ``{'3D_AP40_moderate_strict': AP, ...}`` for the kinds in `AP_KINDS`, the
        difficulties in `DIFFICULTIES` and both IoU levels (keys absent from ``ap_dict``
        are left out).
    """
    out = {}
    for kind in AP_KINDS:
        for diff in DIFFICULTIES:
            for iou in IOU_LEVELS:
                key = f'{prefix}KITTI/Car_{kind}_AP40_{diff}_{iou}'
                if key in ap_dict:
                    out[f'{kind}_AP40_{diff}_{iou}'] = float(ap_dict[key])
    return out


def ceiling_ap(gt_annos: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Car AP40 of the ground truth scored as its own predictions: the best the frames allow.

    Every object (all classes) becomes a detection with a distinct score, so no two
    detections tie; the KITTI protocol (`kitti_eval`) then scores them against the same
    annotations.

    Args:
        gt_annos: ground-truth KITTI annotation dicts, one per image.

    Returns:
        `car_ap_table` of the result (3D, BEV, 2D; easy / moderate / hard; strict, loose).
    """
    dets = []
    for gt in gt_annos:
        det = {k: np.asarray(v) for k, v in gt.items() if k != 'score'}
        num = len(det['name'])
        det['score'] = np.linspace(1.0, 0.5, num) if num else np.zeros(0)
        dets.append(det)
    _, ap = kitti_eval(list(gt_annos), dets, ['Car'])
    return car_ap_table(ap)


def pose_error_summary(
    poses: Iterable[tuple[Mapping[str, Any] | None, Mapping[str, Any] | None]],
    no_pose_sources: Sequence[str] = NO_POSE_SOURCES,
) -> dict[str, Any]:
    """Mean absolute pitch / roll error of predicted camera poses.

    An image counts only when it has a ground-truth pose (a ``ground_pose`` whose
    ``source`` is not in ``no_pose_sources``: the converter's nominal fallback is an
    assumption, not a label) and a predicted one. The errors are those of
    :func:`mogde_plugin.evaluation.distance_metric.ground_pose_errors`; this adds the counts.

    Args:
        poses: per image ``(gt_pose, pred_pose)``; each a dict with ``pitch`` and ``roll``
            in degrees (``gt_pose`` with ``source``) or None.
        no_pose_sources: ``source`` values that mean "no ground-truth pose".

    Returns:
        ``mean_abs_pitch_error_deg``, ``mean_abs_roll_error_deg`` (None when no image
        counts), ``num_images``, ``num_with_gt_pose``, ``num_predicted`` and ``num_scored``
        (images with both).
    """
    poses = list(poses)
    gt_poses = [gt for gt, _ in poses]
    pred_poses = [pred for _, pred in poses]
    errors = ground_pose_errors(gt_poses, pred_poses, no_pose_sources)
    num_scored = errors['num_images']
    return dict(
        mean_abs_pitch_error_deg=errors['pitch_abs_err_deg'] if num_scored else None,
        mean_abs_roll_error_deg=errors['roll_abs_err_deg'] if num_scored else None,
        num_images=len(poses),
        num_with_gt_pose=sum(
            gt is not None and gt.get('source') not in no_pose_sources for gt in gt_poses
        ),
        num_predicted=sum(pred is not None for pred in pred_poses),
        num_scored=num_scored,
    )


def loss_trend(losses: Sequence[float], max_window: int = 20) -> tuple[float, float] | None:
    """Mean loss of the first and of the last iterations of a run.

    Args:
        losses: ``(T,)`` total loss per iteration.
        max_window: iterations averaged at each end; fewer for short runs (a fifth of the
            run, at least 1).

    Returns:
        ``(first_mean, last_mean)``, or None without losses.
    """
    if not len(losses):
        return None
    k = max(1, min(max_window, len(losses) // 5))
    arr = np.asarray(losses, dtype=np.float64)
    return float(arr[:k].mean()), float(arr[-k:].mean())


def format_value(value: float | None, digits: int = 2) -> str:
    """``value`` with ``digits`` decimals, ``'n/a'`` for None."""
    return 'n/a' if value is None else f'{value:.{digits}f}'


def format_report_table(
    ceiling: Mapping[str, float],
    runs: Sequence[Mapping[str, Any]],
    iou: str = 'strict',
) -> str:
    """Markdown table of an overfit comparison at one IoU level.

    Columns: Car AP40 3D and BEV at easy / moderate / hard, mean / median depth error (m),
    matched / ground-truth cars, mean pitch / roll error (degrees). Rows: the ceiling (the
    same frames for every run), then ``<name> before`` and ``<name> after`` for each run, and
    ``<name> after:<key>=<value>`` for each of its ``also_scored`` entries.

    Args:
        ceiling: `ceiling_ap` of the frames.
        runs: per config a dict with ``name``, ``before`` / ``after`` scores and optionally
            ``also_scored`` (tag -> scores), each with
            ``car_ap40`` (`car_ap_table`), ``depth`` (`depth_error_summary`) and ``pose``
            (`pose_error_summary`).
        iou: ``'strict'`` (Car IoU 0.7) or ``'loose'`` (0.5).

    Returns:
        The table (header, separator, rows), lines joined by newlines.
    """
    if iou not in IOU_LEVELS:
        raise ValueError(f'iou must be one of {tuple(IOU_LEVELS)}, got {iou!r}')
    kinds = ('3D', 'BEV')
    short = {'easy': 'easy', 'moderate': 'mod', 'hard': 'hard'}
    head = ['run'] + [f'{k} {short[d]}' for k in kinds for d in DIFFICULTIES]
    head += ['depth err (m) mean / median', 'matched cars', 'pitch / roll err (deg)']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]

    def ap_cells(ap: Mapping[str, float]) -> list[str]:
        return [format_value(ap.get(f'{k}_AP40_{d}_{iou}')) for k in kinds for d in DIFFICULTIES]

    lines.append('| ceiling | ' + ' | '.join(ap_cells(ceiling) + ['-', '-', '-']) + ' |')
    for run in runs:
        stages = [('before', run['before']), ('after', run['after'])]
        stages += list(run.get('also_scored', {}).items())
        for stage, block in stages:
            dep, pose = block['depth'], block['pose']
            extra = [
                f'{format_value(dep["mean_abs_depth_error_m"], 3)} / '
                f'{format_value(dep["median_abs_depth_error_m"], 3)}',
                f'{dep["num_matched"]}/{dep["num_gt_cars"]}',
                f'{format_value(pose["mean_abs_pitch_error_deg"], 3)} / '
                f'{format_value(pose["mean_abs_roll_error_deg"], 3)}',
            ]
            cells = [f'{run["name"]} {stage}'] + ap_cells(block['car_ap40']) + extra
            lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)
