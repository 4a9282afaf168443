"""MoGDEDistanceKittiMetric: per-bin depth errors, AP and pose errors against brute force.

The ground truth is real KITTI labels (``data_helpers.KITTI_ROOT``: kitti_mini when present,
else the six embedded frames); the predictions are that ground truth with known noise, so
every expected figure is computed here by hand from the noise (depth errors, pose errors) or
by the plain KITTI protocol on the objects of one bin alone (binned AP).
"""

from __future__ import annotations

import math
from pathlib import Path

import mmengine
import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT
from mmdet3d.evaluation.functional.kitti_utils import eval as mm_eval
from mmdet3d.registry import METRICS
from mmdet3d.structures import CameraInstance3DBoxes, Det3DDataSample, points_cam2img
from mmengine.evaluator import Evaluator
from mmengine.structures import InstanceData
from PIL import Image

import mogde_plugin  # noqa: F401  (registers the metrics)
from mogde_plugin.evaluation import kitti_eval, read_kitti_label_file
from mogde_plugin.evaluation.distance_eval import (
    check_distance_bins,
    depth_errors_by_bin,
    distance_binned_kitti_eval,
    ground_pose_errors,
    kitti_assignment,
    kitti_match_pairs,
)

CLASSES3 = ['Car', 'Pedestrian', 'Cyclist']
#: Bins of the tests: the default three and one that no KITTI object reaches.
BINS = [(0, 20), (20, 40), (40, None), (150, None)]
#: Known depth scale of the predictions per default bin.
SCALE = {'0-20m': 1.05, '20-40m': 0.9, '40m+': 1.2}
LABEL_DIR = KITTI_ROOT / 'training' / 'label_2'
#: KITTI "moderate": minimum box height (px, exclusive), maximum occlusion and truncation.
MODERATE = dict(min_height=25.0, max_occluded=1, max_truncated=0.3)


@pytest.fixture(scope='module')
def gt_annos() -> list:
    files = sorted(LABEL_DIR.glob('*.txt'))
    assert files, f'no label files in {LABEL_DIR}'
    return [read_kitti_label_file(f) for f in files]


def depth_bin(z: float) -> str:
    return '0-20m' if z < 20 else ('20-40m' if z < 40 else '40m+')


def as_predictions(gt_annos: list, scale=None, shift_x=None, start_score=0.9) -> list:
    """Every labelled object except DontCare as a detection, distinct scores (ties: none).

    ``scale(z)`` multiplies each depth, ``shift_x(z)`` is added to x (both of the true depth).
    """
    dets, k = [], 0
    for gt in gt_annos:
        keep = gt['name'] != 'DontCare'
        det = {key: np.asarray(v)[keep].copy() for key, v in gt.items()}
        det['location'] = det['location'].astype(np.float64)
        z = det['location'][:, 2].copy()
        if scale is not None:
            det['location'][:, 2] = z * np.array([scale(v) for v in z])
        if shift_x is not None:
            det['location'][:, 0] += np.array([shift_x(v) for v in z])
        det['score'] = start_score - 1e-4 * (k + np.arange(keep.sum()))
        k += int(keep.sum())
        dets.append(det)
    return dets


def is_moderate(gt: dict, i: int) -> bool:
    height = gt['bbox'][i, 3] - gt['bbox'][i, 1]
    return (
        height > MODERATE['min_height']
        and gt['occluded'][i] <= MODERATE['max_occluded']
        and gt['truncated'][i] <= MODERATE['max_truncated']
    )


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def max_iou_across_bins(gt_annos: list) -> float:
    """Largest 2D IoU between labelled objects (not DontCare) of one image in different bins."""
    best = 0.0
    for gt in gt_annos:
        idx = np.flatnonzero(gt['name'] != 'DontCare')
        for a in idx:
            for b in idx:
                if a < b and depth_bin(gt['location'][a, 2]) != depth_bin(gt['location'][b, 2]):
                    best = max(best, box_iou(gt['bbox'][a], gt['bbox'][b]))
    return best


def test_objects_of_different_bins_are_separable(gt_annos: list):
    """Precondition of the binned-AP reference below: objects of different bins never share a
    2D box closely enough (IoU > 0.5, the lowest KITTI threshold) to trade detections. (Within
    a bin they may: kitti_mini 000011 has two pedestrians at IoU 0.72.)"""
    assert max_iou_across_bins(gt_annos) < 0.5


# --------------------------------------------------------------------------- depth errors
def brute_force_depth_errors(gt_annos: list, class_name: str) -> dict:
    """Per bin: the moderate objects of the class and |f - 1| z, |f - 1| of each."""
    out = {name: [] for name in SCALE}
    for gt in gt_annos:
        for i, name in enumerate(gt['name']):
            if name == class_name and is_moderate(gt, i):
                z = gt['location'][i, 2]
                f = SCALE[depth_bin(z)]
                out[depth_bin(z)].append((abs(f - 1) * z, abs(f - 1)))
    return out


def test_depth_errors_per_bin_equal_hand_computed(gt_annos: list):
    """Depth scaled by 1.05 / 0.9 / 1.2 in the three bins; the exact 2D boxes are kept, and
    a decoy per object (2D box 4 px wider, IoU ~ 0.9 > 0.7, depth x3) is scored HIGHER than
    the exact one. KITTI's assignment takes the largest overlap, so the decoys never match
    and the errors are |f - 1| z and |f - 1| of every moderate object of the class."""
    dets = as_predictions(gt_annos, scale=lambda z: SCALE[depth_bin(z)], start_score=0.5)
    decoys = as_predictions(gt_annos, scale=lambda z: 3.0, start_score=0.99)
    both = []
    for det, decoy in zip(dets, decoys):
        decoy['bbox'] = decoy['bbox'] + np.array([-2.0, 0.0, 2.0, 0.0])
        both.append({k: np.concatenate([det[k], decoy[k]]) for k in det})
    figures = depth_errors_by_bin(gt_annos, both, CLASSES3, BINS)
    assert list(figures) == ['0-20m', '20-40m', '40m+', '150m+', 'all']
    checked = 0
    for class_name in CLASSES3:
        expected = brute_force_depth_errors(gt_annos, class_name)
        for name, pairs in expected.items():
            f = figures[name]
            assert f[f'{class_name}_depth_num_gt'] == len(pairs)
            assert f[f'{class_name}_depth_num_matched'] == len(pairs)
            if pairs:
                checked += 1
                abs_err, rel_err = np.mean(pairs, axis=0)
                assert f[f'{class_name}_depth_abs_err_m'] == pytest.approx(abs_err, rel=1e-12)
                assert f[f'{class_name}_depth_rel_err'] == pytest.approx(rel_err, rel=1e-12)
            else:
                assert math.isnan(f[f'{class_name}_depth_abs_err_m'])
        every = [p for pairs in expected.values() for p in pairs]
        assert figures['all'][f'{class_name}_depth_num_matched'] == len(every)
        if every:
            assert figures['all'][f'{class_name}_depth_abs_err_m'] == pytest.approx(
                np.mean([p[0] for p in every]), rel=1e-12
            )
        else:  # e.g. no moderate cyclist in the six embedded frames
            assert math.isnan(figures['all'][f'{class_name}_depth_abs_err_m'])
        empty = figures['150m+']
        assert empty[f'{class_name}_depth_num_gt'] == 0
        assert empty[f'{class_name}_depth_num_matched'] == 0
        assert math.isnan(empty[f'{class_name}_depth_rel_err'])
    assert checked >= 3  # Car in all three bins at least


def test_kitti_assignment_by_hand():
    """Two objects, three detections (overlaps written out):

    - object 0: det 0 (counted, 0.8), det 1 (ignored, 0.9), det 2 (counted, 0.85): the
      counted detection with the largest overlap, det 2, although det 1 overlaps more;
    - object 1: det 0 (0.75) is left; taken.
    - with det 2 below the threshold for object 0 (0.6), object 0 takes det 0 (counted
      before ignored) and object 1 is left with det 1 (ignored): matched, not a hit.
    """
    overlaps = np.array([[0.8, 0.75], [0.9, 0.95], [0.85, 0.0]])
    det, tp = kitti_assignment(overlaps, [0, 0], [0, 1, 0], 0.7)
    assert det.tolist() == [2, 0] and tp.tolist() == [True, True]
    overlaps[2, 0] = 0.6
    det, tp = kitti_assignment(overlaps, [0, 0], [0, 1, 0], 0.7)
    assert det.tolist() == [0, 1] and tp.tolist() == [True, False]
    # An ignored object (a Van for Car) takes its detection without a hit; -1 is skipped.
    det, tp = kitti_assignment(overlaps, [1, -1], [0, 1, 0], 0.7)
    assert det.tolist() == [0, -1] and tp.tolist() == [False, False]
    with pytest.raises(ValueError, match='shape'):
        kitti_assignment(overlaps, [0], [0, 1, 0], 0.7)


@pytest.mark.parametrize('overlap, metric', [('bbox', 0), ('bev', 1), ('3d', 2)])
def test_match_counts_equal_the_protocol(gt_annos: list, overlap: str, metric: int):
    """Noisy detections (random shifts, random extra boxes): per image, class and difficulty
    the hits and misses of `kitti_match_pairs` equal mmdet3d's ``compute_statistics_jit``
    (the protocol's own code, compute_fp=True at threshold 0)."""
    rng = np.random.default_rng(3)
    dets = as_predictions(gt_annos)
    for det in dets:
        n = len(det['name'])
        det['location'] += rng.normal(0, 0.4, (n, 3))
        det['bbox'] += rng.normal(0, 6, (n, 4))
        det['score'] = rng.uniform(0.1, 1.0, n)
        if n:
            extra = {k: v[: min(n, 3)].copy() for k, v in det.items()}
            extra['location'] += rng.normal(0, 2.0, extra['location'].shape)
            extra['bbox'] += rng.normal(0, 25, extra['bbox'].shape)
            for k in det:
                det[k] = np.concatenate([det[k], extra[k]])
    ov = [
        np.ascontiguousarray(o)
        for o in mogde_plugin.evaluation.calculate_iou_partly(
            dets, gt_annos, metric, num_parts=len(gt_annos)
        )[0]
    ]
    total_tp = 0
    for cls, class_name in enumerate(CLASSES3):
        thr = {'Car': 0.7}.get(class_name, 0.5)
        for diff in (0, 1, 2):
            pairs = kitti_match_pairs(gt_annos, dets, class_name, diff, overlap)
            for i, (gt, dt) in enumerate(zip(gt_annos, dets)):
                _, ig_gt, ig_dt, dc = mm_eval.clean_data(gt, dt, cls, diff)
                gt_data = np.c_[gt['bbox'], gt['alpha']]
                dt_data = np.c_[dt['bbox'], dt['alpha'], dt['score']]
                dc = np.zeros((0, 4)) if not dc else np.stack(dc).astype(np.float64)
                tp, _, fn, _, _ = mm_eval.compute_statistics_jit(
                    ov[i],
                    gt_data,
                    dt_data,
                    np.array(ig_gt, dtype=np.int64),
                    np.array(ig_dt, dtype=np.int64),
                    dc,
                    metric,
                    min_overlap=thr,
                    thresh=0.0,
                    compute_fp=True,
                )
                gi, di = pairs[i]
                assert len(gi) == tp, (class_name, diff, i)
                det_of_gt, _ = kitti_assignment(ov[i], ig_gt, ig_dt, thr)
                missed = [g for g in range(len(ig_gt)) if ig_gt[g] == 0 and det_of_gt[g] < 0]
                assert len(missed) == fn, (class_name, diff, i)
                # every pair really overlaps above the threshold, each detection once
                assert all(ov[i][d, g] > thr for g, d in zip(gi, di))
                assert len(set(di.tolist())) == len(di)
                total_tp += tp
    assert total_tp > 0


# --------------------------------------------------------------------------- binned AP
def keep_objects(anno: dict, keep: np.ndarray) -> dict:
    return {k: np.asarray(v)[keep] for k, v in anno.items()}


def test_binned_ap_equals_kitti_eval_on_the_bin_alone(gt_annos: list):
    """Ground truth as predictions, shifted 1.0 m in x in the 20-40 m bin only. The AP40 of a
    bin must equal the plain KITTI protocol run on the objects of that bin alone (all other
    labelled objects and their detections removed, DontCare kept): ignoring an object and
    its own detection is the same as removing both when no objects of different bins trade
    detections (`test_objects_of_different_bins_are_separable`)."""
    dets = as_predictions(gt_annos, shift_x=lambda z: 1.0 if 20 <= z < 40 else 0.0)
    figures = distance_binned_kitti_eval(gt_annos, dets, CLASSES3, BINS)
    assert list(figures) == ['0-20m', '20-40m', '40m+', '150m+']
    compared = 0
    for name, (low, high) in zip(figures, check_distance_bins(BINS)):
        hi = np.inf if high is None else high
        gt_bin, dt_bin = [], []
        for gt, dt in zip(gt_annos, dets):
            z = gt['location'][:, 2]
            gt_bin.append(keep_objects(gt, (gt['name'] == 'DontCare') | ((z >= low) & (z < hi))))
            zd = dt['location'][:, 2]
            dt_bin.append(keep_objects(dt, (zd >= low) & (zd < hi)))
        if not any((a['name'] != 'DontCare').any() for a in gt_bin):
            assert name == '150m+'
            assert all(math.isnan(v) for k, v in figures[name].items() if '_AP40_' in k), (
                'an empty bin must not report an AP'
            )
            assert all(v == 0 for k, v in figures[name].items() if '_num_gt_' in k)
            continue
        # mmdet3d reads alpha[0] of each image until one is not -10 (DontCare): put such an
        # image first (the result does not depend on the order of the images)
        order = sorted(range(len(gt_bin)), key=lambda i: not _valid_first_alpha(gt_bin[i]))
        _, ref = kitti_eval([gt_bin[i] for i in order], [dt_bin[i] for i in order], CLASSES3)
        for key, value in figures[name].items():
            if '_AP40_' not in key:
                continue
            class_name, diff = key.split('_')[0], key.split('_')[3]
            num = figures[name][f'{class_name}_num_gt_{diff}']
            brute = sum(
                1
                for gt in gt_bin
                for i, n in enumerate(gt['name'])
                if n == class_name and diff_ok(gt, i, diff)
            )
            assert num == brute, (name, key)
            if num == 0:
                assert math.isnan(value), (name, key)
            else:
                assert value == pytest.approx(ref[f'KITTI/{key}'], abs=1e-9), (name, key)
                compared += 1
    assert compared > 30
    # the shift does what it should: the 20-40 m cars are found in 2D but not in 3D
    mid = figures['20-40m']
    assert mid['Car_2D_AP40_moderate_strict'] > 0
    assert mid['Car_3D_AP40_moderate_strict'] < mid['Car_2D_AP40_moderate_strict']


def _valid_first_alpha(anno: dict) -> bool:
    return len(anno['alpha']) > 0 and anno['alpha'][0] != -10


def diff_ok(gt: dict, i: int, diff: str) -> bool:
    """KITTI's difficulty limits (height px exclusive, occlusion, truncation)."""
    limits = {'easy': (40, 0, 0.15), 'moderate': (25, 1, 0.3), 'hard': (25, 2, 0.5)}[diff]
    height = gt['bbox'][i, 3] - gt['bbox'][i, 1]
    return height > limits[0] and gt['occluded'][i] <= limits[1] and gt['truncated'][i] <= limits[2]


def test_bad_bins_and_options_are_refused():
    with pytest.raises(ValueError, match='high must be > low'):
        check_distance_bins([(20, 10)])
    with pytest.raises(ValueError, match='repeated names'):
        check_distance_bins([(0, 20), (0.0, 20.0)])
    with pytest.raises(ValueError, match='non-empty'):
        check_distance_bins([])
    with pytest.raises(ValueError, match='not a \\(low, high\\) pair'):
        check_distance_bins([(0, 10, 20)])
    assert check_distance_bins([(0, 20), (40, float('inf'))]) == ((0.0, 20.0), (40.0, None))
    for bad in (
        dict(distance_bins=[(5, 5)]),
        dict(depth_difficulty='medium'),
        dict(depth_match_overlap='iou'),
    ):
        with pytest.raises(ValueError, match='MoGDEDistanceKittiMetric'):
            METRICS.build(dict(type='MoGDEDistanceKittiMetric', ann_file='unused.pkl', **bad))


# --------------------------------------------------------------------------- pose errors
def test_ground_pose_errors_by_hand():
    gts = [
        dict(pitch=1.0, roll=-0.5, source='lidar'),
        dict(pitch=0.0, roll=0.0, source='nominal'),  # an assumption: not scored
        dict(pitch=-2.0, roll=0.25, source='objects'),
        None,
        dict(pitch=0.3, roll=0.1, source='lidar'),
    ]
    preds = [
        dict(pitch=1.5, roll=-0.5),
        dict(pitch=3.0, roll=3.0),
        dict(pitch=-1.0, roll=-0.75),
        dict(pitch=0.0, roll=0.0),
        None,
    ]
    got = ground_pose_errors(gts, preds)
    assert got['num_images'] == 2
    assert got['pitch_abs_err_deg'] == pytest.approx((0.5 + 1.0) / 2)
    assert got['roll_abs_err_deg'] == pytest.approx((0.0 + 1.0) / 2)
    nothing = ground_pose_errors(gts[1:2], preds[1:2])
    assert nothing['num_images'] == 0 and math.isnan(nothing['pitch_abs_err_deg'])
    with pytest.raises(ValueError, match='no source'):
        ground_pose_errors([dict(pitch=0.0, roll=0.0)], [dict(pitch=0.0, roll=0.0)])


# --------------------------------------------------------------------------- through mmengine
INFO_CLASSES = ['Pedestrian', 'Cyclist', 'Car']
ALL_NAMES = INFO_CLASSES + ['Van', 'Truck', 'Person_sitting', 'Tram', 'Misc', 'DontCare']


def read_p2(path: Path) -> np.ndarray:
    for line in path.read_text().splitlines():
        if line.startswith('P2:'):
            return np.array([float(v) for v in line.split()[1:13]]).reshape(3, 4)
    raise ValueError(f'{path}: no P2')


def projected_boxes(boxes: np.ndarray, p2: np.ndarray, width: int, height: int) -> np.ndarray:
    """Image boxes of camera boxes as mmdet3d's KittiMetric makes them (corners, clipped)."""
    cam2img = torch.tensor(np.r_[p2, [[0, 0, 0, 1]]], dtype=torch.float32)
    corners = CameraInstance3DBoxes(torch.tensor(boxes, dtype=torch.float32)).corners
    uv = points_cam2img(corners, cam2img)
    bb = torch.cat([uv.min(1)[0], uv.max(1)[0]], 1).numpy().astype(np.float64)
    bb[:, 2:] = np.minimum(bb[:, 2:], [width, height])
    bb[:, :2] = np.maximum(bb[:, :2], 0)
    return bb


@pytest.fixture(scope='module')
def frames(tmp_path_factory) -> dict:
    """An info file of the real frames whose 2D boxes are the projected 3D label boxes, and
    predictions: each labelled box scaled about the camera centre by a known factor (its
    projection, hence its 2D box, unchanged), with the frames' poses."""
    tmp = tmp_path_factory.mktemp('distance_metric')
    rng = np.random.default_rng(7)
    label_files = sorted(LABEL_DIR.glob('*.txt'))
    data_list, samples, expected_rel = [], [], {name: [] for name in SCALE}
    sources = ['lidar', 'objects', 'nominal']
    gt_poses, pose_offsets = [], []
    for idx, label_file in enumerate(label_files):
        frame = label_file.stem
        anno = read_kitti_label_file(label_file)
        p2 = read_p2(KITTI_ROOT / 'training' / 'calib' / f'{frame}.txt')
        width, height = Image.open(KITTI_ROOT / 'training' / 'image_2' / f'{frame}.png').size
        boxes = np.c_[anno['location'], anno['dimensions'], anno['rotation_y']]
        real = anno['name'] != 'DontCare'
        bbox = np.array(anno['bbox'], dtype=np.float64)
        if real.any():
            bbox[real] = projected_boxes(boxes[real], p2, width, height)
        instances = [
            dict(
                bbox=bbox[i].tolist(),
                bbox_label=ALL_NAMES.index(anno['name'][i]),
                bbox_3d=boxes[i].tolist(),
                bbox_label_3d=ALL_NAMES.index(anno['name'][i]),
                truncated=float(anno['truncated'][i]),
                occluded=int(anno['occluded'][i]),
                alpha=float(anno['alpha'][i]),
                score=0.0,
            )
            for i in range(len(anno['name']))
        ]
        cam2img = np.eye(4)
        cam2img[:3] = p2
        data_list.append(
            dict(
                sample_idx=idx,
                images=dict(
                    CAM2=dict(
                        img_path=f'{frame}.png',
                        cam2img=cam2img.tolist(),
                        lidar2cam=np.eye(4).tolist(),
                        height=height,
                        width=width,
                    )
                ),
                instances=instances,
            )
        )
        # predictions: the labelled objects of the three classes, scaled about -t
        pred_idx = np.flatnonzero(np.isin(anno['name'], INFO_CLASSES))
        t = np.linalg.solve(p2[:, :3], p2[:, 3])
        pred = boxes[pred_idx].copy()
        f = np.array([SCALE[depth_bin(z)] for z in pred[:, 2]])
        pred[:, :3] = f[:, None] * (pred[:, :3] + t) - t
        pred[:, 3:6] *= f[:, None]
        for k, i in enumerate(pred_idx):
            if anno['name'][i] == 'Car' and diff_ok({**anno, 'bbox': bbox}, i, 'moderate'):
                z = boxes[i, 2]
                expected_rel[depth_bin(z)].append(abs(pred[k, 2] - z) / z)
        inst = InstanceData()
        inst.bboxes_3d = CameraInstance3DBoxes(torch.tensor(pred, dtype=torch.float32))
        inst.scores_3d = torch.linspace(0.9, 0.5, len(pred)) - 0.001 * idx
        labels = [INFO_CLASSES.index(anno['name'][i]) for i in pred_idx]
        inst.labels_3d = torch.tensor(labels, dtype=torch.long)
        gt_pose = dict(
            pitch=float(rng.normal(0, 1)),
            roll=float(rng.normal(0, 1)),
            height=1.65,
            source=sources[idx % 3],
        )
        offset = rng.normal(0, 0.5, 2)
        gt_poses.append(gt_pose)
        pose_offsets.append(offset)
        sample = Det3DDataSample(metainfo=dict(sample_idx=idx, ground_pose=gt_pose))
        sample.pred_instances_3d = inst
        sample.pred_instances = InstanceData()
        sample.pred_ground_pose = dict(
            pitch=gt_pose['pitch'] + offset[0], roll=gt_pose['roll'] + offset[1], height=1.65
        )
        samples.append(sample)
    categories = {name: i for i, name in enumerate(ALL_NAMES)}
    path = tmp / 'infos.pkl'
    mmengine.dump(dict(metainfo=dict(categories=categories), data_list=data_list), str(path))
    scored = [o for p, o in zip(gt_poses, pose_offsets) if p['source'] != 'nominal']
    return dict(
        ann_file=str(path),
        samples=samples,
        expected_rel=expected_rel,
        pitch=float(np.mean([abs(o[0]) for o in scored])),
        roll=float(np.mean([abs(o[1]) for o in scored])),
        num_scored=len(scored),
    )


def evaluate(metric_cfg: dict, samples: list) -> dict:
    evaluator = Evaluator(METRICS.build(metric_cfg))
    evaluator.dataset_meta = dict(classes=INFO_CLASSES)
    for start in range(0, len(samples), 4):
        batch = [s.clone() for s in samples[start : start + 4]]
        evaluator.process(batch, data_batch={})
    return evaluator.evaluate(len(samples))


def test_metric_through_mmengine(frames: dict):
    """Built from the registry, run by an mmengine Evaluator: the KITTI figures are exactly
    MoGDEKittiMetric's, the relative depth error of each bin is that of the known scaling,
    and the pose errors are those of the known offsets over the lidar / objects frames."""
    base = evaluate(dict(type='MoGDEKittiMetric', ann_file=frames['ann_file']), frames['samples'])
    got = evaluate(
        dict(type='MoGDEDistanceKittiMetric', ann_file=frames['ann_file']), frames['samples']
    )
    assert base and all(got[k] == v for k, v in base.items())
    prefix = 'Kitti metric/pred_instances_3d/Distance'
    for name, rel in frames['expected_rel'].items():
        assert got[f'{prefix}/{name}/Car_depth_num_matched'] == len(rel)
        if rel:
            assert got[f'{prefix}/{name}/Car_depth_rel_err'] == pytest.approx(
                np.mean(rel), abs=1e-4
            )
        for diff in ('easy', 'moderate', 'hard'):
            assert f'{prefix}/{name}/Car_3D_AP40_{diff}_strict' in got
    assert got['Kitti metric/pose/num_images'] == frames['num_scored']
    assert got['Kitti metric/pose/pitch_abs_err_deg'] == pytest.approx(frames['pitch'], abs=1e-4)
    assert got['Kitti metric/pose/roll_abs_err_deg'] == pytest.approx(frames['roll'], abs=1e-4)
    assert not any('pose/' in k for k in base)

    # a model without a pose head: no pose figures
    no_pose = []
    for s in frames['samples']:
        s = s.clone()
        del s.pred_ground_pose
        no_pose.append(s)
    without = evaluate(
        dict(type='MoGDEDistanceKittiMetric', ann_file=frames['ann_file'], distance_bins=[(0, 30)]),
        no_pose,
    )
    assert not any('pose/' in k for k in without)
    assert f'{prefix}/0-30m/Car_depth_rel_err' in without
    assert f'{prefix}/20-40m/Car_depth_rel_err' not in without
