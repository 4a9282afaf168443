"""KITTI figures per ground-truth distance bin, and the errors of matched depths and poses.

The pure parts of ``MoGDEDistanceKittiMetric`` (:mod:`.distance_metric`), on KITTI annotation
dicts (the ``format_results`` layout, camera frame):

- `check_distance_bins`, `bin_name`, `in_depth_bin`: the bins (``low <= z < high`` of the
  camera ``z``);
- `distance_binned_kitti_eval`: KITTI AP40 inside each bin (the protocol of
  `kitti_eval.kitti_eval`, objects outside the bin ignored), `counted_gt_masks`;
- `kitti_assignment`, `kitti_match_pairs`: the KITTI devkit's detection-to-ground-truth
  assignment, and its true-positive pairs;
- `depth_errors_by_bin`: mean absolute and relative depth error of those pairs per bin;
- `ground_pose_errors`: mean absolute pitch and roll error of predicted camera poses.

docs/experiments.md states the rules (what is ignored in a bin, which detection is matched to
which object, which images count for the pose).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
from mmdet3d.evaluation.functional.kitti_utils import eval as _mm_eval

from .kitti_eval import (
    calculate_iou_partly,
    kitti_eval,
    protocol_do_eval,
    protocol_eval_class,
    protocol_kitti_eval,
    rebind_globals,
)

__all__ = [
    'DEFAULT_DISTANCE_BINS',
    'DIFFICULTIES',
    'KITTI_CLASS_IDS',
    'KITTI_MIN_OVERLAP',
    'OVERLAP_KINDS',
    'UNMEASURED_POSE_SOURCES',
    'bin_name',
    'check_distance_bins',
    'counted_gt_masks',
    'depth_errors_by_bin',
    'distance_binned_kitti_eval',
    'ground_pose_errors',
    'in_depth_bin',
    'kitti_assignment',
    'kitti_match_pairs',
]

#: Ground-truth depth bins ``(low, high)`` in metres, ``low <= z < high``; None: no upper end.
DEFAULT_DISTANCE_BINS: Tuple[Tuple[float, Optional[float]], ...] = (
    (0.0, 20.0),
    (20.0, 40.0),
    (40.0, None),
)
DIFFICULTIES = ('easy', 'moderate', 'hard')
#: Class ids of the KITTI protocol (mmdet3d's ``kitti_eval``).
KITTI_CLASS_IDS = {'Car': 0, 'Pedestrian': 1, 'Cyclist': 2, 'Van': 3, 'Person_sitting': 4}
#: KITTI's strict minimum overlap per class (the same for 2D, BEV and 3D; ``> thr`` matches).
KITTI_MIN_OVERLAP = {
    'Car': 0.7,
    'Pedestrian': 0.5,
    'Cyclist': 0.5,
    'Van': 0.7,
    'Person_sitting': 0.5,
}
#: ``ground_pose['source']`` values that are an assumption, not a measured pose (the converter's
#: fallback when a frame has neither a usable LiDAR ground nor enough objects).
UNMEASURED_POSE_SOURCES = ('nominal',)
#: Overlap kinds of the KITTI protocol -> its ``metric`` number.
OVERLAP_KINDS = {'bbox': 0, 'bev': 1, '3d': 2}
#: Key of a (copied) annotation dict holding the ``(N,)`` in-bin mask read by the binned eval.
_IN_BIN_KEY = '_mogde_in_depth_bin'

DistanceBin = Tuple[float, Optional[float]]


# --------------------------------------------------------------------------- bins


def check_distance_bins(bins: Sequence[Sequence[Optional[float]]]) -> Tuple[DistanceBin, ...]:
    """Validate distance bins and return them as float tuples.

    Args:
        bins: ``[(low, high), ...]`` in metres; ``high`` None for a bin without an upper end.
            Bins may overlap; their names (`bin_name`) must differ.

    Returns:
        ``((low, high), ...)`` with floats (``high`` possibly None).

    Raises:
        ValueError: no bins, a bin that is not a pair, a non-finite or negative ``low``,
            ``high <= low``, or two bins with the same name.
    """
    if isinstance(bins, (str, bytes)) or not len(bins):
        raise ValueError(f'distance_bins must be a non-empty list of (low, high), got {bins!r}')
    out = []
    for b in bins:
        if isinstance(b, (str, bytes)) or len(b) != 2:
            raise ValueError(f'distance bin {b!r} is not a (low, high) pair')
        low = float(b[0])
        high = None if b[1] is None else float(b[1])
        if not math.isfinite(low) or low < 0:
            raise ValueError(f'distance bin {b!r}: low must be a finite depth >= 0 m')
        if high is not None and not (high > low):
            raise ValueError(f'distance bin {b!r}: high must be > low (or None for no upper end)')
        if high is not None and math.isinf(high):
            high = None
        out.append((low, high))
    names = [bin_name(*b) for b in out]
    if len(set(names)) != len(names):
        raise ValueError(f'distance bins {bins!r} have repeated names {names}')
    return tuple(out)


def bin_name(low: float, high: Optional[float]) -> str:
    """Name of a bin in result keys: ``'0-20m'``, ``'40m+'`` (numbers in ``%g`` form)."""
    return f'{low:g}m+' if high is None else f'{low:g}-{high:g}m'


def in_depth_bin(z: np.ndarray, low: float, high: Optional[float]) -> np.ndarray:
    """``(N,)`` bool: ``low <= z < high`` (``high`` None: ``low <= z``)."""
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    return (z >= low) if high is None else ((z >= low) & (z < high))


def _depth(anno: Mapping[str, Any]) -> np.ndarray:
    """``(N,)`` camera ``z`` of an annotation dict's objects."""
    return np.asarray(anno['location'], dtype=np.float64).reshape(-1, 3)[:, 2]


# --------------------------------------------------------------------------- binned AP


def _clean_data_in_bin(gt_anno: dict, dt_anno: dict, current_class: int, difficulty: int):
    """mmdet3d's ``clean_data``, then objects outside the annotation's depth bin ignored.

    Counted ground truth (``ignored_gt == 0``) outside the bin becomes ignored (1, as a Van is
    for Car), and so does a counted detection (``ignored_dt == 0``) outside the bin (as a
    detection below the minimum box height is). The bin masks are read from the dicts
    (`_IN_BIN_KEY`); a dict without one is entirely inside.
    """
    num_valid_gt, ignored_gt, ignored_dt, dc_bboxes = _mm_eval.clean_data(
        gt_anno, dt_anno, current_class, difficulty
    )
    if _IN_BIN_KEY in gt_anno:
        for i in np.flatnonzero(~gt_anno[_IN_BIN_KEY]):
            if ignored_gt[i] == 0:
                ignored_gt[i] = 1
                num_valid_gt -= 1
    if _IN_BIN_KEY in dt_anno:
        for j in np.flatnonzero(~dt_anno[_IN_BIN_KEY]):
            if ignored_dt[j] == 0:
                ignored_dt[j] = 1
    return num_valid_gt, ignored_gt, ignored_dt, dc_bboxes


# The KITTI protocol of `kitti_eval.kitti_eval` with `_clean_data_in_bin` in place of
# ``clean_data`` (called by ``_prepare_data``, called by ``eval_class``, ...); the same
# rebinding as there, so mmdet3d's module and `kitti_eval` stay unchanged.
_prepare_data_in_bin = rebind_globals(_mm_eval._prepare_data, clean_data=_clean_data_in_bin)
_eval_class_in_bin = rebind_globals(protocol_eval_class, _prepare_data=_prepare_data_in_bin)
_do_eval_in_bin = rebind_globals(protocol_do_eval, eval_class=_eval_class_in_bin)
_mm_kitti_eval_in_bin = rebind_globals(protocol_kitti_eval, do_eval=_do_eval_in_bin)
_kitti_eval_in_bin = rebind_globals(kitti_eval, protocol_kitti_eval=_mm_kitti_eval_in_bin)


def _with_bin_mask(annos: Sequence[Mapping[str, Any]], low: float, high: Optional[float]):
    """Shallow copies of the annotation dicts, each with its objects' in-bin mask."""
    out = []
    for anno in annos:
        copy = dict(anno)
        copy[_IN_BIN_KEY] = in_depth_bin(_depth(anno), low, high)
        out.append(copy)
    return out


def counted_gt_masks(
    gt_annos: Sequence[Mapping[str, Any]], class_name: str, difficulty: int
) -> List[np.ndarray]:
    """Which ground-truth objects the KITTI protocol counts for a class and difficulty.

    Args:
        gt_annos: ground-truth KITTI annotation dicts, one per image.
        class_name: one of `KITTI_CLASS_IDS`.
        difficulty: 0 easy, 1 moderate, 2 hard.

    Returns:
        Per image an ``(N,)`` bool mask: the objects of exactly that class within the
        difficulty's limits on box height, occlusion and truncation (mmdet3d's ``clean_data``,
        ``ignored_gt == 0``).
    """
    cls = KITTI_CLASS_IDS[class_name]
    empty = {'name': np.array([]), 'bbox': np.zeros((0, 4))}
    return [
        np.asarray(_mm_eval.clean_data(gt, empty, cls, difficulty)[1], dtype=np.int64) == 0
        for gt in gt_annos
    ]


def _count_in_bin(
    gt_annos: Sequence[Mapping[str, Any]],
    masks: Sequence[np.ndarray],
    low: float,
    high: Optional[float],
) -> int:
    """Objects of ``masks`` (`counted_gt_masks`) with ``low <= z < high``."""
    return int(
        sum(int((m & in_depth_bin(_depth(gt), low, high)).sum()) for gt, m in zip(gt_annos, masks))
    )


def distance_binned_kitti_eval(
    gt_annos: Sequence[Mapping[str, Any]],
    dt_annos: Sequence[Mapping[str, Any]],
    classes: Sequence[str],
    bins: Sequence[Sequence[Optional[float]]] = DEFAULT_DISTANCE_BINS,
    eval_types: Sequence[str] = ('bbox', 'bev', '3d'),
) -> Dict[str, Dict[str, float]]:
    """KITTI AP40 inside each ground-truth depth bin.

    One KITTI evaluation (`kitti_eval.kitti_eval`'s protocol: difficulties, DontCare,
    neighbouring classes, 40 recall points) per bin, where every ground-truth object the
    protocol would count but whose depth lies outside the bin is ignored (neither a hit
    nor a miss; a detection matched to it is neither a true nor a false positive), and every
    detection whose own depth lies outside the bin is ignored the way KITTI ignores a
    detection below the minimum box height (not a false positive; a ground-truth object
    whose best detection it is counts neither as found nor as missed). DontCare regions are
    kept in every bin.

    Args:
        gt_annos: ground-truth KITTI annotation dicts (camera frame), one per image.
        dt_annos: detection KITTI annotation dicts with ``score``, same length.
        classes: class names of `KITTI_CLASS_IDS` to evaluate.
        bins: see `check_distance_bins`.
        eval_types: any of 'bbox', 'bev', '3d'.

    Returns:
        ``{bin_name: {f'{Class}_{2D|BEV|3D}_AP40_{difficulty}_{strict|loose}': AP,
        f'{Class}_num_gt_{difficulty}': count}}``; AP is NaN for a class and difficulty with
        no counted object in the bin.
    """
    bins = check_distance_bins(bins)
    classes = _check_classes(classes)
    masks = {
        (c, d): counted_gt_masks(gt_annos, c, d) for c in classes for d in range(len(DIFFICULTIES))
    }
    out: Dict[str, Dict[str, float]] = {}
    for low, high in bins:
        gt_b = _with_bin_mask(gt_annos, low, high)
        dt_b = _with_bin_mask(dt_annos, low, high)
        _, ap = _kitti_eval_in_bin(gt_b, dt_b, list(classes), eval_types=list(eval_types))
        figures: Dict[str, float] = {}
        for class_name in classes:
            for d, diff in enumerate(DIFFICULTIES):
                num = _count_in_bin(gt_annos, masks[class_name, d], low, high)
                figures[f'{class_name}_num_gt_{diff}'] = num
                for key, value in ap.items():
                    head = f'KITTI/{class_name}_'
                    if key.startswith(head) and '_AP40_' in key and f'_{diff}_' in key:
                        figures[key[len('KITTI/') :]] = float(value) if num else math.nan
        out[bin_name(low, high)] = figures
    return out


def _check_classes(classes: Sequence[str]) -> Tuple[str, ...]:
    if isinstance(classes, str):
        classes = [classes]
    unknown = [c for c in classes if c not in KITTI_CLASS_IDS]
    if unknown:
        raise ValueError(
            f'classes {unknown} are not KITTI evaluation classes {tuple(KITTI_CLASS_IDS)}'
        )
    return tuple(classes)


# --------------------------------------------------------------------------- matching


def kitti_assignment(
    overlaps: np.ndarray,
    ignored_gt: Sequence[int],
    ignored_dt: Sequence[int],
    min_overlap: float,
) -> Tuple[np.ndarray, np.ndarray]:
    """The KITTI assignment of detections to the ground truth of one image.

    The rule of the KITTI devkit's ``computeStatistics`` when it counts false positives
    (mmdet3d's ``compute_statistics_jit`` with ``compute_fp=True``) at score threshold 0:
    ground-truth objects are visited in order, skipping those of other classes
    (``ignored_gt == -1``); each takes, among the detections not yet taken and not of another
    class (``ignored_dt != -1``) whose overlap exceeds ``min_overlap``, the counted one
    (``ignored_dt == 0``) with the largest overlap (the first on ties), else the first
    ignored one (``ignored_dt == 1``). A pair is a true positive when both are counted.

    Args:
        overlaps: ``(D, G)`` overlap of detection ``j`` with ground truth ``i``.
        ignored_gt: ``(G,)`` 0 counted, 1 ignored, -1 other class (mmdet3d's ``clean_data``).
        ignored_dt: ``(D,)`` same codes for the detections.
        min_overlap: the class's IoU threshold (a match needs overlap ``> min_overlap``).

    Returns:
        ``(det_of_gt, is_tp)``: ``(G,)`` int index of the detection taken by each
        ground-truth object (-1 none) and ``(G,)`` bool true-positive flags.
    """
    overlaps = np.asarray(overlaps, dtype=np.float64)
    ignored_gt = np.asarray(ignored_gt, dtype=np.int64).reshape(-1)
    ignored_dt = np.asarray(ignored_dt, dtype=np.int64).reshape(-1)
    num_dt, num_gt = len(ignored_dt), len(ignored_gt)
    if overlaps.shape != (num_dt, num_gt):
        raise ValueError(f'overlaps have shape {overlaps.shape}, expected ({num_dt}, {num_gt})')
    taken = np.zeros(num_dt, dtype=bool)
    det_of_gt = np.full(num_gt, -1, dtype=np.int64)
    is_tp = np.zeros(num_gt, dtype=bool)
    for i in range(num_gt):
        if ignored_gt[i] == -1:
            continue
        best, best_overlap, best_is_ignored = -1, 0.0, False
        for j in range(num_dt):
            if ignored_dt[j] == -1 or taken[j] or not overlaps[j, i] > min_overlap:
                continue
            if ignored_dt[j] == 0 and (overlaps[j, i] > best_overlap or best_is_ignored):
                best, best_overlap, best_is_ignored = j, overlaps[j, i], False
            elif ignored_dt[j] == 1 and best == -1:
                best, best_is_ignored = j, True
        if best >= 0:
            taken[best] = True
            det_of_gt[i] = best
            is_tp[i] = ignored_gt[i] == 0 and ignored_dt[best] == 0
    return det_of_gt, is_tp


def kitti_match_pairs(
    gt_annos: Sequence[Mapping[str, Any]],
    dt_annos: Sequence[Mapping[str, Any]],
    class_name: str,
    difficulty: int = 1,
    overlap: str = 'bbox',
) -> List[Tuple[np.ndarray, np.ndarray]]:
    """True-positive (ground truth, detection) pairs of one class, per image.

    The difficulty filters are the protocol's (mmdet3d's ``clean_data``), the overlap the
    protocol's (`calculate_iou_partly`), the threshold the class's strict one
    (`KITTI_MIN_OVERLAP`) and the assignment `kitti_assignment`.

    Args:
        gt_annos: ground-truth KITTI annotation dicts, one per image.
        dt_annos: detection KITTI annotation dicts with ``score``, same length.
        class_name: one of `KITTI_CLASS_IDS`.
        difficulty: 0 easy, 1 moderate, 2 hard.
        overlap: 'bbox' (image boxes), 'bev' or '3d'.

    Returns:
        Per image ``(gt_index (M,), dt_index (M,))`` of its true-positive pairs.
    """
    if overlap not in OVERLAP_KINDS:
        raise ValueError(f'overlap must be one of {tuple(OVERLAP_KINDS)}, got {overlap!r}')
    if difficulty not in (0, 1, 2):
        raise ValueError(f'difficulty must be 0, 1 or 2, got {difficulty!r}')
    _check_classes([class_name])
    if len(gt_annos) != len(dt_annos):
        raise ValueError(f'{len(dt_annos)} detection sets for {len(gt_annos)} images')
    if not len(gt_annos):
        return []
    # One part per image: only the per-image blocks are needed.
    overlaps = calculate_iou_partly(
        list(dt_annos), list(gt_annos), OVERLAP_KINDS[overlap], num_parts=len(gt_annos)
    )[0]
    cls = KITTI_CLASS_IDS[class_name]
    pairs = []
    for gt, dt, ov in zip(gt_annos, dt_annos, overlaps):
        _, ignored_gt, ignored_dt, _ = _mm_eval.clean_data(gt, dt, cls, difficulty)
        det_of_gt, is_tp = kitti_assignment(
            ov, ignored_gt, ignored_dt, KITTI_MIN_OVERLAP[class_name]
        )
        gt_idx = np.flatnonzero(is_tp)
        pairs.append((gt_idx, det_of_gt[gt_idx]))
    return pairs


def depth_errors_by_bin(
    gt_annos: Sequence[Mapping[str, Any]],
    dt_annos: Sequence[Mapping[str, Any]],
    classes: Sequence[str],
    bins: Sequence[Sequence[Optional[float]]] = DEFAULT_DISTANCE_BINS,
    difficulty: int = 1,
    overlap: str = 'bbox',
) -> Dict[str, Dict[str, float]]:
    """Mean absolute and relative depth error of the matched objects, per depth bin.

    The pairs are those of `kitti_match_pairs` (over all depths); each pair falls in the
    bin of its ground-truth depth ``z_gt``. Absolute error ``|z_pred - z_gt|`` (m), relative
    error ``|z_pred - z_gt| / z_gt``, ``z`` the camera-frame depth of the box.

    Args:
        gt_annos, dt_annos: KITTI annotation dicts, one per image.
        classes: class names of `KITTI_CLASS_IDS`.
        bins: see `check_distance_bins`; the result also has an ``'all'`` entry.
        difficulty: 0 easy, 1 moderate, 2 hard: which ground truth counts.
        overlap: overlap used for the matching (see `kitti_match_pairs`).

    Returns:
        ``{bin_name or 'all': {f'{Class}_depth_abs_err_m', f'{Class}_depth_rel_err'
        (NaN without a match), f'{Class}_depth_num_matched', f'{Class}_depth_num_gt'}}``,
        ``num_gt`` the objects counted at ``difficulty`` in the bin.
    """
    bins = check_distance_bins(bins)
    classes = _check_classes(classes)
    named = [(bin_name(lo, hi), lo, hi) for lo, hi in bins] + [('all', 0.0, None)]
    out: Dict[str, Dict[str, float]] = {name: {} for name, _, _ in named}
    for class_name in classes:
        masks = counted_gt_masks(gt_annos, class_name, difficulty)
        z_gt, z_dt = [], []
        for (gi, di), gt, dt in zip(
            kitti_match_pairs(gt_annos, dt_annos, class_name, difficulty, overlap),
            gt_annos,
            dt_annos,
        ):
            z_gt.append(_depth(gt)[gi])
            z_dt.append(_depth(dt)[di])
        z_gt_all = np.concatenate(z_gt) if z_gt else np.zeros(0)
        z_dt_all = np.concatenate(z_dt) if z_dt else np.zeros(0)
        abs_err = np.abs(z_dt_all - z_gt_all)
        for name, lo, hi in named:
            sel = in_depth_bin(z_gt_all, lo, hi) if name != 'all' else np.ones(len(z_gt_all), bool)
            n = int(sel.sum())
            fig = out[name]
            fig[f'{class_name}_depth_abs_err_m'] = float(abs_err[sel].mean()) if n else math.nan
            fig[f'{class_name}_depth_rel_err'] = (
                float((abs_err[sel] / z_gt_all[sel]).mean()) if n else math.nan
            )
            fig[f'{class_name}_depth_num_matched'] = n
            fig[f'{class_name}_depth_num_gt'] = _count_in_bin(
                gt_annos, masks, lo if name != 'all' else -math.inf, hi
            )
    return out


# --------------------------------------------------------------------------- pose


def ground_pose_errors(
    gt_poses: Sequence[Optional[Mapping[str, Any]]],
    pred_poses: Sequence[Optional[Mapping[str, Any]]],
    unmeasured_sources: Sequence[str] = UNMEASURED_POSE_SOURCES,
) -> Dict[str, float]:
    """Mean absolute pitch and roll error (degrees) of predicted camera poses.

    An image counts when it has a predicted pose and a ground-truth pose whose ``source``
    is a measurement (not in ``unmeasured_sources``: the nominal fallback is an assumption,
    scoring against it would reward predicting the nominal pose).

    Args:
        gt_poses: per image a ``ground_pose`` dict (``pitch``, ``roll`` in degrees,
            ``source``) or None.
        pred_poses: per image a dict with ``pitch`` and ``roll`` in degrees, or None.
        unmeasured_sources: ``source`` values that are not a measured pose.

    Returns:
        ``pitch_abs_err_deg``, ``roll_abs_err_deg`` (NaN when no image counts) and
        ``num_images`` (the images that count).

    Raises:
        ValueError: the lists differ in length, or a ground-truth pose has no ``source``.
    """
    if len(gt_poses) != len(pred_poses):
        raise ValueError(f'{len(pred_poses)} predicted poses for {len(gt_poses)} images')
    pitch, roll = [], []
    for k, (gt, pred) in enumerate(zip(gt_poses, pred_poses)):
        if gt is None or pred is None:
            continue
        if 'source' not in gt:
            raise ValueError(f'ground-truth pose of image {k} has no source: {dict(gt)!r}')
        if gt['source'] in unmeasured_sources:
            continue
        pitch.append(abs(float(pred['pitch']) - float(gt['pitch'])))
        roll.append(abs(float(pred['roll']) - float(gt['roll'])))
    return dict(
        pitch_abs_err_deg=float(np.mean(pitch)) if pitch else math.nan,
        roll_abs_err_deg=float(np.mean(roll)) if roll else math.nan,
        num_images=len(pitch),
    )
