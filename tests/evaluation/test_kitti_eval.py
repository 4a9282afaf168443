"""KITTI evaluation: hand-worked AP, the official devkit's figures, mmdet3d's own kitti_eval,
and MoGDEKittiMetric through mmengine (evaluation and KITTI result files)."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import tarfile
import textwrap
from pathlib import Path

import mmengine
import numpy as np
import pytest
import torch
from data_helpers import EMBEDDED, KITTI_MINI, KITTI_ROOT, requires_kitti_mini
from mmdet3d.evaluation.functional.kitti_utils import eval as mm_eval
from mmdet3d.registry import METRICS
from mmdet3d.structures import CameraInstance3DBoxes, Det3DDataSample
from mmengine.evaluator import Evaluator
from mmengine.structures import InstanceData

import mogde_plugin  # noqa: F401  (registers MoGDEKittiMetric)
from mogde_plugin.analysis.check_eval import evaluate, labels_as_predictions, load_labels
from mogde_plugin.evaluation import kitti_eval, read_kitti_label_file

DIFFS = ('easy', 'moderate', 'hard')


def labels_scored(
    root: str | None = None, split: str = 'trainval', label_dir: str | None = None
) -> dict:
    """The labels of a KITTI root or label folder fed back as predictions and scored."""
    _, gt = load_labels(root, split, label_dir, None)
    return evaluate(gt, labels_as_predictions(gt))


# --------------------------------------------------------------------------- hand-worked AP
def car(x: float, y: float, z: float, column: int) -> dict:
    """An easy car (not truncated / occluded, 100 px tall), length 4 m along x (ry = 0)."""
    return dict(
        name='Car',
        truncated=0.0,
        occluded=0,
        alpha=0.0,
        bbox=[100.0 * column, 100.0, 100.0 * column + 80.0, 200.0],
        dimensions=[4.0, 1.5, 1.8],  # l, h, w
        location=[x, y, z],
        rotation_y=0.0,
        score=0.0,
    )


def stack(objs: list) -> dict:
    return {k: np.array([o[k] for o in objs]) for k in objs[0]}


def synthetic_gt() -> list:
    """15 images x 3 cars = 45 easy cars (>= 40, so all 40 recall points can be reached)."""
    columns = list(enumerate((-6.0, 0.0, 6.0)))
    return [stack([car(x, 1.6, 10.0 + 3 * i, c) for c, x in columns]) for i in range(15)]


def moved_predictions(gt: list, moved: range, dx=0.0, dy=0.0, moved_first=False) -> list:
    """Ground truth as predictions; cars ``moved`` shifted by (dx, dy) and scored lowest
    (or highest with ``moved_first``); every score distinct."""
    dets, k = [], 0
    for anno in gt:
        det = {key: v.copy() for key, v in anno.items()}
        det['location'] = det['location'].astype(float)
        scores = []
        for j in range(len(det['name'])):
            if k in moved:
                det['location'][j, 0] += dx
                det['location'][j, 1] += dy
                scores.append(0.99 - 0.001 * k if moved_first else 0.01 + 0.001 * k)
            else:
                scores.append(0.5 + 0.001 * k)
            k += 1
        det['score'] = np.array(scores)
        dets.append(det)
    return dets


def car_ap(result: dict, kind: str, points: str = 'AP40') -> list:
    return [result[f'KITTI/Car_{kind}_{points}_{d}_strict'] for d in DIFFS]


def test_hand_worked_ap_for_shifted_cars():
    """45 cars, 9 of them moved; expected AP from the protocol's definition by hand.

    A shift of dx along the length (4 m, ry = 0) leaves BEV and 3D IoU (4 - dx) / (4 + dx):
    dx = 1.0 -> 0.6 < 0.7, so those 9 are false positives and their cars are missed;
    dx = 0.2 -> 0.905, still matched. Lifting by dy = 0.4 m (h = 1.5) leaves BEV IoU 1 and
    3D IoU 1.1 / 1.9 = 0.58. The 2D boxes are never moved.

    With the 36 true positives scored above the 9 false positives, precision is 1 up to
    recall 36/45 = 0.8 and recall never exceeds 0.8: AP40 = 32 of the 40 points
    (1/40 .. 40/40) -> 80.00, AP11 = 9 of the 11 points (0, 0.1, .., 1) -> 81.82.
    With the 9 false positives scored highest, precision at m true positives is m / (m + 9),
    so the interpolated precision (max over recall >= r) is 36/45 = 0.8 at every r <= 0.8:
    AP40 = 32 * 0.8 / 40 -> 64.00, AP11 = 9 * 0.8 / 11 -> 65.45. All cars are easy, so
    moderate and hard (supersets) give the same.
    """
    gt = synthetic_gt()
    _, exact = kitti_eval(gt, moved_predictions(gt, range(0)), ['Car'])
    for kind in ('2D', 'BEV', '3D'):
        assert car_ap(exact, kind) == pytest.approx([100.0] * 3, abs=1e-9)

    _, shifted = kitti_eval(gt, moved_predictions(gt, range(9), dx=1.0), ['Car'])
    assert car_ap(shifted, '2D') == pytest.approx([100.0] * 3, abs=1e-9)
    for kind in ('BEV', '3D'):
        assert car_ap(shifted, kind) == pytest.approx([80.0] * 3, abs=1e-9)
        assert car_ap(shifted, kind, 'AP11') == pytest.approx([100 * 9 / 11] * 3, abs=1e-9)

    _, first = kitti_eval(gt, moved_predictions(gt, range(9), dx=1.0, moved_first=True), ['Car'])
    for kind in ('BEV', '3D'):
        assert car_ap(first, kind) == pytest.approx([64.0] * 3, abs=1e-9)
        assert car_ap(first, kind, 'AP11') == pytest.approx([100 * 9 * 0.8 / 11] * 3, abs=1e-9)

    _, small = kitti_eval(gt, moved_predictions(gt, range(9), dx=0.2), ['Car'])
    assert car_ap(small, '3D') == pytest.approx([100.0] * 3, abs=1e-9)

    _, lifted = kitti_eval(gt, moved_predictions(gt, range(9), dy=0.4), ['Car'])
    assert car_ap(lifted, 'BEV') == pytest.approx([100.0] * 3, abs=1e-9)
    assert car_ap(lifted, '3D') == pytest.approx([80.0] * 3, abs=1e-9)


def test_empty_first_image_and_input_checks():
    gt = synthetic_gt()
    dets = moved_predictions(gt, range(9), dx=1.0)
    empty = read_kitti_label_file(os.devnull)  # no objects
    _, result = kitti_eval([empty] + gt, [empty] + dets, ['Car'])
    assert car_ap(result, '3D') == pytest.approx([80.0] * 3, abs=1e-9)
    with pytest.raises(ValueError, match='detection sets'):
        kitti_eval(gt, dets[:-1], ['Car'])
    bad = [{k: v.copy() for k, v in d.items()} for d in dets]
    bad[3]['location'] = bad[3]['location'][:2]
    with pytest.raises(ValueError, match=r"detections of image 3: 'location'"):
        kitti_eval(gt, bad, ['Car'])


def test_dontcare_first_then_empty_image():
    """An image whose first label is DontCare (alpha -10) followed by an empty image: mmdet3d's
    AOS check reads alpha[0] image after image and would hit the empty one. The hand-worked
    80.00 of the shifted cars must come out whatever the order of the images."""
    gt = synthetic_gt()
    dets = moved_predictions(gt, range(9), dx=1.0)
    dontcare = {k: np.asarray(v).copy() for k, v in gt[0].items()}
    dontcare['name'] = np.array(['DontCare'] + list(gt[0]['name'][1:]))
    dontcare['alpha'] = np.array([-10.0] + list(gt[0]['alpha'][1:]))
    empty = read_kitti_label_file(os.devnull)
    det0 = {k: np.asarray(v).copy() for k, v in dets[0].items()}
    det0['name'] = np.array(['DontCare'] + list(det0['name'][1:]))
    # image 0's first car becomes DontCare: its prediction is ignored, 44 cars remain, 9 moved
    # (36 / 44 recall with precision 1 -> AP40 = floor(40 * 36 / 44) = 32 points -> 80.00)
    gts = [empty, dontcare, empty] + gt[1:]
    dts = [empty, det0, empty] + dets[1:]
    _, result = kitti_eval(gts, dts, ['Car'])
    _, reordered = kitti_eval(
        gt[1:] + [dontcare, empty, empty], dets[1:] + [det0, empty, empty], ['Car']
    )
    for kind in ('BEV', '3D'):
        assert car_ap(result, kind) == pytest.approx(car_ap(reordered, kind), abs=1e-9)
    assert car_ap(result, '2D') == pytest.approx([100.0] * 3, abs=1e-9)


def test_mmdet3d_module_is_left_unchanged():
    assert mm_eval.eval_class.__globals__['calculate_iou_partly'] is mm_eval.calculate_iou_partly
    assert mm_eval.kitti_eval.__globals__['do_eval'] is mm_eval.do_eval


# --------------------------------------------------------------------- label reader, CLI
def test_label_reader(tmp_path: Path):
    anno = read_kitti_label_file(KITTI_ROOT / 'training' / 'label_2' / '000021.txt')
    # 000021.txt, line 1: Cyclist 0.89 0 -2.22 1056.16 190.50 1241.00 374.00 (bbox)
    #                     1.59 0.53 1.89 (h, w, l) 2.75 1.68 3.14 (x, y, z) -1.55 (ry)
    assert list(anno['name']) == ['Cyclist', 'Car', 'Car', 'Van'] + ['Car'] * 4 + ['DontCare'] * 2
    np.testing.assert_allclose(anno['dimensions'][0], [1.89, 1.59, 0.53])  # l, h, w
    np.testing.assert_allclose(anno['location'][0], [2.75, 1.68, 3.14])
    np.testing.assert_allclose(anno['bbox'][0], [1056.16, 190.50, 1241.00, 374.00])
    assert anno['truncated'][0] == pytest.approx(0.89) and anno['occluded'][0] == 0
    assert anno['rotation_y'][0] == pytest.approx(-1.55)
    bad = tmp_path / '000007.txt'
    bad.write_text('Car 0 0 0 1 2 3 4 1.5 1.6 3.9 1 1.6 20 0.1\nCar 0 0 0 1 2 3 4 1.5 1.6\n')
    with pytest.raises(ValueError, match=r'000007\.txt:2: expected 15 fields'):
        read_kitti_label_file(bad)
    bad.write_text('Car 0 0 0 1 2 3 four 1.5 1.6 3.9 1 1.6 20 0.1\n')
    with pytest.raises(ValueError, match=r'000007\.txt:1: could not convert'):
        read_kitti_label_file(bad)
    with pytest.raises(ValueError, match=r'000007\.txt:1: could not convert'):
        labels_scored(label_dir=str(tmp_path))


#: Official KITTI devkit (cpp/evaluate_object.cpp, 41 points) on the 34 kitti_mini label files
#: fed back as detections: the same figures in 2D, BEV and 3D (fewer than 40 objects in a
#: difficulty cannot fill the 40 recall points).
DEVKIT_KITTI_MINI = {
    'Car': (65.00, 100.00, 100.00),
    'Pedestrian': (15.00, 22.50, 27.50),
    'Cyclist': (0.00, 2.50, 5.00),
}

#: The devkit's Car AP40 of the six embedded label files fed back as detections, worked by hand
#: from its code (cpp/evaluate_object.cpp): every detection is its own ground-truth box, so
#: precision is 1 at each of its thresholds; with n < 40 counted cars ``getThresholds`` keeps
#: one threshold per car, and the AP sums the (interpolated) precision of sample points 1..40
#: (point 0 left out), so AP40 = 100 (n - 1) / 40, and 100 once n > 40. The counted cars of a
#: difficulty are the 'Car' lines (Vans are a neighbouring class, neither counted nor false
#: positives) with occlusion <= 0 / 1 / 2, truncation <= 0.15 / 0.30 / 0.50 and 2D box height
#: y2 - y1 > 40 / 25 / 25 px (easy / moderate / hard); no embedded car sits on a limit. Read
#: from the files (000008, 000021, 000032, 000036, 000038, 000107):
#: easy 1 + 2 + 2 + 1 + 3 + 1 = 10, moderate 4 + 4 + 4 + 2 + 6 + 2 = 22,
#: hard 4 + 6 + 6 + 2 + 7 + 6 = 31 -> 22.50 / 52.50 / 75.00, the same in 2D, BEV and 3D.
#: The same rule gives DEVKIT_KITTI_MINI from kitti_mini's counts (Car 27 / 56 / 70,
#: Pedestrian 7 / 10 / 12, Cyclist 1 / 2 / 3).
DEVKIT_EMBEDDED_CAR = (22.50, 52.50, 75.00)


def test_embedded_ground_truth_equals_devkit():
    result = labels_scored(str(EMBEDDED), 'trainval')
    for kind in ('2D', 'BEV', '3D'):
        got = [result[f'Car_{kind}_AP40_{d}'] for d in DIFFS]
        assert got == pytest.approx(list(DEVKIT_EMBEDDED_CAR), abs=0.01), kind


@requires_kitti_mini(
    "the 34 kitti_mini label files (the official devkit's figures were measured on them)"
)
def test_kitti_mini_ground_truth_equals_devkit():
    result = labels_scored(str(KITTI_MINI), 'trainval')
    for cls, figures in DEVKIT_KITTI_MINI.items():
        for kind in ('2D', 'BEV', '3D'):
            got = [result[f'{cls}_{kind}_AP40_{d}'] for d in DIFFS]
            assert got == pytest.approx(list(figures), abs=0.01), (cls, kind)


def test_label_sources_agree(tmp_path: Path, monkeypatch):
    """The same labels from a KITTI root, from a .tar.gz of label files only (the layout of
    shared/kitti_labels) and, with no --root / --label-dir, from the resolver's root."""
    ids = (KITTI_ROOT / 'ImageSets' / 'val.txt').read_text().split()
    with tarfile.open(tmp_path / 'labels.tar.gz', 'w:gz') as tar:
        for i in ids:
            tar.add(KITTI_ROOT / 'training' / 'label_2' / f'{i}.txt', f'training/label_2/{i}.txt')
    from_tar = labels_scored(label_dir=str(tmp_path))
    from_root = labels_scored(str(KITTI_ROOT), 'val')
    assert from_tar == from_root
    # the embedded frames when MOGDE_DATA holds no kitti_mini
    (tmp_path / 'empty').mkdir()
    monkeypatch.setenv('MOGDE_DATA', str(tmp_path / 'empty'))
    default = labels_scored(split='val')
    assert default == labels_scored(str(EMBEDDED), 'val')
    with pytest.raises(ValueError, match='at most one'):
        labels_scored(str(EMBEDDED), label_dir=str(tmp_path))


# ------------------------------------------------------------- mmdet3d's own kitti_eval
MMDET3D_SCRIPT = textwrap.dedent(
    """
    import json, pickle, sys
    from mmdet3d.evaluation import kitti_eval  # numba.cuda is imported here, after the env var
    gt, dt = pickle.load(open(sys.argv[1], 'rb'))
    _, ap = kitti_eval(gt, dt, ['Car', 'Pedestrian', 'Cyclist'], eval_types=['bbox', 'bev', '3d'])
    json.dump({k: float(v) for k, v in ap.items()}, open(sys.argv[2], 'w'))
    """
)


def test_noisy_predictions_agree_with_mmdet3d_cudasim(tmp_path: Path):
    """Away from the identical-box corner case mmdet3d's CUDA kernel (simulated) is right."""
    _, gt = load_labels(str(KITTI_ROOT), 'trainval', None, None)
    gt = gt[:10]  # the CUDA simulator runs the kernel in Python: keep it small
    dt = labels_as_predictions(gt, 0, 0.1, 0.05, 0.05, 2.0)
    with open(tmp_path / 'annos.pkl', 'wb') as f:
        pickle.dump((gt, dt), f)
    (tmp_path / 'run.py').write_text(MMDET3D_SCRIPT)
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM='1')
    proc = subprocess.Popen(
        [sys.executable, *(str(tmp_path / f) for f in ('run.py', 'annos.pkl', 'ap.json'))],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    _, ours = kitti_eval(gt, dt, ['Car', 'Pedestrian', 'Cyclist'])  # meanwhile, in this process
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out.decode()[-3000:]
    theirs = json.loads((tmp_path / 'ap.json').read_text())
    assert set(theirs) == set(ours)
    for key, value in theirs.items():
        assert ours[key] == pytest.approx(value, abs=1e-6), key
    # The comparison is not vacuous: the noise leaves some Car AP strictly between 0 and 100.
    car3d = ours['KITTI/Car_3D_AP40_moderate_strict']
    assert 5.0 < car3d < 95.0


# --------------------------------------------------------- MoGDEKittiMetric via mmengine
FRAME_IDS = [1, 2, 4, 5, 6, 8, 15, 19, 20, 21, 23, 24, 25, 27, 28]  # not the dataset indices
IMG_W, IMG_H = 1242, 375
CLASSES = ['Pedestrian', 'Cyclist', 'Car']


def read_p2() -> np.ndarray:
    for line in (KITTI_ROOT / 'training' / 'calib' / '000008.txt').read_text().splitlines():
        if line.startswith('P2:'):
            return np.array(line.split()[1:], dtype=float).reshape(3, 4)
    raise AssertionError('no P2')


def project_box(p2: np.ndarray, box: np.ndarray) -> np.ndarray:
    """2D box of the 8 corners of (x, y, z, l, h, w, ry), KITTI devkit computeBox3D."""
    x, y, z, length, height, width, ry = box
    rot = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    xc = length / 2 * np.array([1, 1, -1, -1, 1, 1, -1, -1])
    yc = -height * np.array([0, 0, 0, 0, 1, 1, 1, 1])
    zc = width / 2 * np.array([1, -1, -1, 1, 1, -1, -1, 1])
    pts = rot @ np.stack([xc, yc, zc]) + np.array([[x], [y], [z]])
    uvw = p2 @ np.vstack([pts, np.ones(8)])
    u, v = uvw[0] / uvw[2], uvw[1] / uvw[2]
    return np.array([u.min(), v.min(), u.max(), v.max()])


def synthetic_scene():
    """15 frames x 3 easy cars with 2D boxes projected through a real KITTI P2."""
    p2 = read_p2()
    boxes = []
    for i in range(15):
        frame = []
        for j, x in enumerate((-3.5, 0.0, 3.5)):
            frame.append([x, 1.65, 10.0 + i, 3.9, 1.55, 1.7, -2.5 + 0.3 * i + 0.4 * j])
        boxes.append(np.array(frame))
    return p2, boxes


def write_infos(path: Path, p2: np.ndarray, boxes: list) -> None:
    cam2img = np.eye(4)
    cam2img[:3] = p2
    data_list = []
    for frame_id, frame in zip(FRAME_IDS, boxes):
        instances = []
        for box in frame:
            bbox = project_box(p2, box)
            assert bbox[3] - bbox[1] > 40 and bbox[0] > 0 and bbox[2] < IMG_W and bbox[3] < IMG_H
            instances.append(
                dict(
                    bbox=bbox.tolist(),
                    bbox_label=2,
                    bbox_3d=box.tolist(),
                    bbox_label_3d=2,
                    truncated=0.0,
                    occluded=0,
                    alpha=float(box[6] - np.arctan2(box[0], box[2])),
                    score=0.0,
                )
            )
        data_list.append(
            dict(
                sample_idx=frame_id,
                images=dict(
                    CAM2=dict(
                        img_path=f'{frame_id:06d}.png',
                        cam2img=cam2img.tolist(),
                        lidar2cam=np.eye(4).tolist(),
                        height=IMG_H,
                        width=IMG_W,
                    )
                ),
                instances=instances,
            )
        )
    categories = {name: i for i, name in enumerate(CLASSES)}
    mmengine.dump(dict(metainfo=dict(categories=categories), data_list=data_list), str(path))


def data_samples(boxes: list, empty_frames: int) -> list:
    """Ground-truth boxes as predictions; the first ``empty_frames`` frames predict nothing."""
    samples = []
    for idx, frame in enumerate(boxes):
        keep = frame[:0] if idx < empty_frames else frame
        pred = InstanceData()
        pred.bboxes_3d = CameraInstance3DBoxes(torch.tensor(keep, dtype=torch.float32))
        pred.scores_3d = torch.linspace(0.9, 0.5, len(keep)) - 0.01 * idx
        pred.labels_3d = torch.full((len(keep),), 2, dtype=torch.long)
        sample = Det3DDataSample(metainfo=dict(sample_idx=idx))
        sample.pred_instances_3d = pred
        sample.pred_instances = InstanceData()
        samples.append(sample)
    return samples


def run_evaluator(metric_cfg: dict, boxes: list, empty_frames: int) -> dict:
    """Build the metric with METRICS.build and run it through an mmengine Evaluator."""
    metric = METRICS.build(metric_cfg)
    evaluator = Evaluator(metric)
    evaluator.dataset_meta = dict(classes=CLASSES)
    samples = data_samples(boxes, empty_frames)
    for start in range(0, len(samples), 4):  # batches of 4, as a test loop would
        evaluator.process(samples[start : start + 4], data_batch={})
    return evaluator.evaluate(len(samples))


def test_metric_through_mmengine_and_submission_files(tmp_path: Path):
    """9 of 45 cars never predicted (3 empty frames): recall 0.8, precision 1 -> AP40 80.

    The result files written with format_only are named by KITTI frame, one per frame
    (empty for the empty frames), and score the same when read back.
    """
    p2, boxes = synthetic_scene()
    write_infos(tmp_path / 'infos.pkl', p2, boxes)
    infos = str(tmp_path / 'infos.pkl')
    result = run_evaluator(dict(type='MoGDEKittiMetric', ann_file=infos), boxes, 3)
    for kind in ('2D', 'BEV', '3D'):
        for d in DIFFS:
            key = f'Kitti metric/pred_instances_3d/KITTI/Car_{kind}_AP40_{d}_strict'
            assert result[key] == pytest.approx(80.0, abs=1e-4), key

    sub = tmp_path / 'submission'
    cfg = dict(
        type='MoGDEKittiMetric', ann_file=infos, format_only=True, submission_prefix=str(sub)
    )
    assert run_evaluator(cfg, boxes, 3) == {}
    files = sorted((sub / 'pred_instances_3d').iterdir())
    assert [f.name for f in files] == [f'{i:06d}.txt' for i in FRAME_IDS]
    read_back = [read_kitti_label_file(f) for f in files]
    assert [len(a['name']) for a in read_back] == [0] * 3 + [3] * 12
    assert all(f.read_text() == '' for f in files[:3])
    for anno, frame in zip(read_back[3:], boxes[3:]):
        assert list(anno['name']) == ['Car'] * 3
        got = np.c_[anno['location'], anno['dimensions'], anno['rotation_y']]
        np.testing.assert_allclose(got, frame, atol=1e-4)
        np.testing.assert_allclose(anno['bbox'], [project_box(p2, b) for b in frame], atol=1e-2)
    gt = [stack([dict(name='Car', **i) for i in _gt_instances(p2, frame)]) for frame in boxes]
    _, from_files = kitti_eval(gt, read_back, ['Car'])
    assert car_ap(from_files, '3D') == pytest.approx([80.0] * 3, abs=1e-9)


def _gt_instances(p2: np.ndarray, frame: np.ndarray) -> list:
    return [
        dict(
            truncated=0.0,
            occluded=0,
            alpha=0.0,
            bbox=project_box(p2, b),
            dimensions=b[3:6],
            location=b[:3],
            rotation_y=b[6],
            score=0.0,
        )
        for b in frame
    ]
