"""The overfit figures (``mogde_plugin.analysis.overfit``), the overfit run
(``mogde_plugin.analysis.overfit_run``) and its command line
(``tools/analysis_tools/overfit_kitti_mini.py``).

References are independent of the code under test: boxes worked out by hand, brute force over
all ground-truth / prediction pairs with shapely polygons on real KITTI labels with a known
perturbation, the KITTI difficulty thresholds written out here, recall-point counts of the
40-point AP worked out by hand, and the official KITTI devkit's AP40 of the kitti_mini ground
truth (docs/evaluation.md).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from data_helpers import EMBEDDED, KITTI_MINI, KITTI_ROOT, requires_kitti_mini
from shapely.geometry import Polygon

from mogde_plugin.analysis.overfit import (
    car_ap_table,
    ceiling_ap,
    depth_error_summary,
    format_report_table,
    loss_trend,
    match_cars,
    pose_error_summary,
)
from mogde_plugin.analysis.overfit_run import (
    PREFERRED_FRAMES,
    OverfitSettings,
    build_config,
    default_frames,
    make_data_root,
    run_settings,
)
from mogde_plugin.analysis.records import MACHINE_KEYS
from mogde_plugin.evaluation import read_kitti_label_file
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
TOOL = REPO / 'tools' / 'analysis_tools' / 'overfit_kitti_mini.py'
MOGDE_MINI = (
    REPO / 'projects/SMOKE/configs/mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
)
#: Official KITTI devkit (cpp/evaluate_object.cpp, 41 points) on the 34 kitti_mini label files
#: fed back as predictions: Car AP40, identical in 2D, BEV and 3D (docs/evaluation.md).
DEVKIT_KITTI_MINI_CAR_AP40 = {'easy': 65.0, 'moderate': 100.0, 'hard': 100.0}
DIFFS = ('easy', 'moderate', 'hard')


# ------------------------------------------------------------------------------ references
def ref_difficulty(height: float, occluded: int, truncated: float) -> int:
    """KITTI devkit difficulty: min box height 40 / 25 / 25 px, max occlusion 0 / 1 / 2,
    max truncation 0.15 / 0.3 / 0.5; the first level met, -1 for none."""
    for level, (min_h, occ, trunc) in enumerate(((40, 0, 0.15), (25, 1, 0.3), (25, 2, 0.5))):
        if height > min_h and occluded <= occ and truncated <= trunc:
            return level
    return -1


def ref_polygon(x: float, z: float, length: float, width: float, ry: float) -> Polygon:
    """BEV footprint in (x, z) from the KITTI devkit's corner formula: corner
    ``R_y(ry) (dx, 0, dz)`` with ``dx = +-l/2``, ``dz = +-w/2``, i.e.
    ``(x + cos ry dx + sin ry dz, z - sin ry dx + cos ry dz)``."""
    c, s = math.cos(ry), math.sin(ry)
    pts = []
    for dx, dz in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        dx, dz = dx * length / 2, dz * width / 2
        pts.append((x + c * dx + s * dz, z - s * dx + c * dz))
    return Polygon(pts)


def ref_match(gt: dict, det: dict) -> list[dict]:
    """Brute force over all (gt Car, predicted Car) pairs with shapely polygons."""
    gt_idx = [i for i, n in enumerate(gt['name']) if n == 'Car']
    det_idx = [j for j, n in enumerate(det['name']) if n == 'Car']
    out = []
    for i in gt_idx:
        (x, y, z), (l, h, w), ry = gt['location'][i], gt['dimensions'][i], gt['rotation_y'][i]
        pg = ref_polygon(x, z, l, w, ry)
        best, best_iou, best_3d = None, 0.0, 0.0
        for j in det_idx:
            (xd, yd, zd), (ld, hd, wd) = det['location'][j], det['dimensions'][j]
            pd = ref_polygon(xd, zd, ld, wd, det['rotation_y'][j])
            inter = pg.intersection(pd).area
            iou = inter / (pg.area + pd.area - inter)
            # boxes span y - h .. y (y points down, location is the bottom centre)
            dy = max(0.0, min(y, yd) - max(y - h, yd - hd))
            vol = inter * dy
            iou3d = vol / (pg.area * h + pd.area * hd - vol)
            if iou > best_iou:
                best, best_iou, best_3d = j, iou, iou3d
        rule = 'bev_iou' if best is not None else 'none'
        if best is None and det_idx:
            dist = [math.hypot(*(det['location'][j][[0, 2]] - (x, z))) for j in det_idx]
            k = int(np.argmin(dist))
            if dist[k] <= max(2.0, 0.1 * z):
                best, rule = det_idx[k], 'nearest'
        x1, y1, x2, y2 = gt['bbox'][i]
        out.append(
            dict(
                difficulty=ref_difficulty(y2 - y1, int(gt['occluded'][i]), gt['truncated'][i]),
                pred_z=None if best is None else float(det['location'][best][2]),
                bev_iou=best_iou if rule == 'bev_iou' else 0.0,
                iou_3d=best_3d if rule == 'bev_iou' else None,
                rule=rule,
            )
        )
    return out


def anno(objects: list[dict]) -> dict:
    """KITTI annotation dict from objects given as name / bbox / loc / dims (l, h, w) / ry."""
    n = len(objects)
    return dict(
        name=np.array([o['name'] for o in objects]),
        truncated=np.array([o.get('truncated', 0.0) for o in objects], dtype=float),
        occluded=np.array([o.get('occluded', 0) for o in objects], dtype=np.int64),
        alpha=np.array([o.get('alpha', 0.0) for o in objects], dtype=float),
        bbox=np.array([o['bbox'] for o in objects], dtype=float).reshape(n, 4),
        dimensions=np.array([o['dims'] for o in objects], dtype=float).reshape(n, 3),
        location=np.array([o['loc'] for o in objects], dtype=float).reshape(n, 3),
        rotation_y=np.array([o.get('ry', 0.0) for o in objects], dtype=float),
        score=np.array([o.get('score', 0.0) for o in objects], dtype=float),
    )


def perturbed(gt: dict) -> dict:
    """Detections from the ground truth with a known perturbation: Car k moves by
    ``0.15 (k + 1) (-1)^k`` m in depth, every third Car also 2.5 m sideways, every fifth is
    dropped; a Pedestrian is put on the first Car (it must be ignored)."""
    det = {k: np.array(v, copy=True) for k, v in gt.items()}
    cars = np.flatnonzero(det['name'] == 'Car')
    for k, i in enumerate(cars):
        det['location'][i, 2] += 0.15 * (k + 1) * (-1) ** k
        if k % 3 == 2:
            det['location'][i, 0] += 2.5
    keep = np.ones(len(det['name']), bool)
    keep[cars[4::5]] = False
    det = {k: v[keep] for k, v in det.items()}
    det['score'] = np.linspace(0.9, 0.1, len(det['name']))
    if (det['name'] == 'Car').any():
        first = int(np.flatnonzero(det['name'] == 'Car')[0])
        extra = {k: v[first : first + 1] for k, v in det.items()}
        extra['name'] = np.array(['Pedestrian'])
        det = {k: np.concatenate([det[k], extra[k]]) for k in det}
    return det


def easy_car(i: int, occluded: int = 0, height_px: float = 50.0, frame_z: float = 20.0) -> dict:
    """A Car 5 m (and 100 px) to the side of the previous one: no two overlap."""
    return dict(
        name='Car',
        bbox=[100.0 * i, 150.0, 100.0 * i + 60.0, 150.0 + height_px],
        loc=[5.0 * i, 1.6, frame_z],
        dims=[4.0, 1.5, 1.8],
        occluded=occluded,
    )


# ------------------------------------------------------------------------------ matching
def test_match_cars_hand_worked():
    """A: shifted 0.5 m in depth (BEV and 3D IoU 6 / 10 = 0.6); B: no overlap, nearest centre
    2.6 m away (<= max(2, 0.1 * 30)); C: nothing within max(2, 5) m. A Van (ground truth)
    and a Pedestrian (prediction) take no part."""
    gt = anno(
        [
            dict(name='Car', bbox=[0, 100, 50, 150], loc=[0, 1.5, 20], dims=[4, 1.5, 2]),
            dict(name='Van', bbox=[0, 100, 50, 150], loc=[5, 1.5, 20], dims=[5, 2, 2]),
            dict(
                name='Car', bbox=[0, 100, 50, 130], loc=[10, 1.5, 30], dims=[4, 1.5, 2], occluded=1
            ),
            dict(
                name='Car', bbox=[0, 100, 50, 130], loc=[-10, 1.5, 50], dims=[4, 1.5, 2], occluded=2
            ),
        ]
    )
    det = anno(
        [
            dict(name='Car', bbox=[0] * 4, loc=[0, 1.5, 20.5], dims=[4, 1.5, 2], score=0.9),
            dict(name='Car', bbox=[0] * 4, loc=[10, 1.5, 32.6], dims=[4, 1.5, 2], score=0.8),
            dict(name='Pedestrian', bbox=[0] * 4, loc=[-10, 1.5, 50], dims=[1, 1.7, 1], score=1),
        ]
    )
    a, b, c = match_cars(gt, det)
    assert (a['rule'], a['difficulty'], a['pred_z'], a['score']) == ('bev_iou', 0, 20.5, 0.9)
    assert a['bev_iou'] == pytest.approx(0.6) and a['iou_3d'] == pytest.approx(0.6)
    assert (b['rule'], b['difficulty'], b['pred_z'], b['bev_iou']) == ('nearest', 1, 32.6, 0.0)
    assert (c['rule'], c['difficulty'], c['pred_z'], c['pred_box']) == ('none', 2, None, None)

    summary = depth_error_summary([a, b, c])
    assert summary['num_gt_cars'] == 3 and summary['num_matched'] == 2
    assert summary['num_matched_by_iou'] == 1
    assert summary['mean_abs_depth_error_m'] == pytest.approx((0.5 + 2.6) / 2)
    assert summary['median_abs_depth_error_m'] == pytest.approx((0.5 + 2.6) / 2)
    assert summary['num_gt_cars_moderate'] == 2 and summary['num_matched_moderate'] == 2
    assert summary['mean_abs_depth_error_m_moderate'] == pytest.approx(1.55)


def test_match_cars_no_predictions():
    gt = anno([dict(name='Car', bbox=[0, 100, 50, 150], loc=[0, 1.5, 20], dims=[4, 1.5, 2])])
    (rec,) = match_cars(gt, anno([]))
    assert rec['rule'] == 'none' and rec['pred_z'] is None
    summary = depth_error_summary([rec])
    assert summary['num_matched'] == 0 and summary['mean_abs_depth_error_m'] is None


LABEL_FILES = sorted((KITTI_ROOT / 'training' / 'label_2').glob('*.txt'))


@pytest.mark.parametrize('label_file', LABEL_FILES, ids=lambda p: p.stem)
def test_match_cars_real_labels_against_brute_force(label_file: Path):
    """Real labels (kitti_mini, else the embedded frames), perturbed as `perturbed` says."""
    gt = read_kitti_label_file(label_file)
    det = perturbed(gt)
    got, ref = match_cars(gt, det), ref_match(gt, det)
    assert len(got) == len(ref) == int((gt['name'] == 'Car').sum())
    for g, r in zip(got, ref):
        assert g['rule'] == r['rule']
        assert g['difficulty'] == r['difficulty']
        assert g['pred_z'] == (None if r['pred_z'] is None else pytest.approx(r['pred_z']))
        assert g['bev_iou'] == pytest.approx(r['bev_iou'], abs=1e-9)
        if r['iou_3d'] is not None:
            assert g['iou_3d'] == pytest.approx(r['iou_3d'], abs=1e-9)
    errs = [abs(r['pred_z'] - g['gt_z']) for r, g in zip(ref, got) if r['pred_z'] is not None]
    summary = depth_error_summary(got)
    assert summary['num_matched'] == len(errs)
    if errs:
        assert summary['mean_abs_depth_error_m'] == pytest.approx(np.mean(errs))
        assert summary['median_abs_depth_error_m'] == pytest.approx(np.median(errs))


def test_match_cars_real_labels_exact_copy():
    """Ground truth as its own prediction: every Car matched to itself, IoU 1, error 0."""
    gt = read_kitti_label_file(EMBEDDED / 'training' / 'label_2' / '000038.txt')
    det = dict(gt, score=np.linspace(1, 0.5, len(gt['name'])))
    recs = match_cars(gt, det)
    assert len(recs) == 11  # 12 objects, one of them a Van
    assert all(r['rule'] == 'bev_iou' and r['bev_iou'] == pytest.approx(1.0) for r in recs)
    assert depth_error_summary(recs)['mean_abs_depth_error_m'] == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------------------------ ceiling
@pytest.mark.parametrize('num_cars', [1, 2, 5, 27])
def test_ceiling_ap_n_cars(num_cars: int):
    """N easy cars, all found with distinct scores, fill recall points 0 .. N-1 of the 41;
    AP40 leaves out the point at recall 0: (N - 1) / 40. Easy cars count in all three."""
    gts = [anno([easy_car(i) for i in range(num_cars)])]
    ceiling = ceiling_ap(gts)
    want = 100.0 * (num_cars - 1) / 40
    for kind in ('3D', 'BEV', '2D'):
        for diff in DIFFS:
            for iou in ('strict', 'loose'):
                assert ceiling[f'{kind}_AP40_{diff}_{iou}'] == pytest.approx(want, abs=1e-3)


def test_ceiling_ap_mixed_difficulties_over_frames():
    """3 easy, 2 moderate-only (occluded 1, 30 px), 1 hard-only (occluded 2) cars over two
    frames: easy (3 - 1) / 40, moderate (5 - 1) / 40, hard (6 - 1) / 40."""
    frame1 = [easy_car(0), easy_car(1), easy_car(2, occluded=1, height_px=30)]
    frame2 = [easy_car(0), easy_car(1, occluded=1, height_px=30)]
    frame2.append(easy_car(2, occluded=2, height_px=30))
    ceiling = ceiling_ap([anno(frame1), anno(frame2)])
    for kind in ('3D', 'BEV', '2D'):
        got = [ceiling[f'{kind}_AP40_{d}_strict'] for d in DIFFS]
        assert got == pytest.approx([5.0, 10.0, 12.5], abs=1e-3)


@requires_kitti_mini("the 34 label files of its trainval split (the devkit's figures are theirs)")
def test_ceiling_ap_kitti_mini_equals_devkit():
    ids = (KITTI_MINI / 'ImageSets' / 'trainval.txt').read_text().split()
    gts = [read_kitti_label_file(KITTI_MINI / 'training' / 'label_2' / f'{i}.txt') for i in ids]
    assert len(gts) == 34
    ceiling = ceiling_ap(gts)
    for kind in ('3D', 'BEV', '2D'):
        for diff, want in DEVKIT_KITTI_MINI_CAR_AP40.items():
            assert ceiling[f'{kind}_AP40_{diff}_strict'] == pytest.approx(want, abs=1e-3)


def test_car_ap_table_picks_car_ap40():
    ap = {
        'pred_instances_3d/KITTI/Car_3D_AP40_moderate_strict': 12.5,
        'pred_instances_3d/KITTI/Car_BEV_AP40_easy_loose': 7.0,
        'pred_instances_3d/KITTI/Car_3D_AP11_moderate_strict': 99.0,
        'pred_instances_3d/KITTI/Pedestrian_3D_AP40_moderate_strict': 99.0,
    }
    assert car_ap_table(ap, 'pred_instances_3d/') == {
        '3D_AP40_moderate_strict': 12.5,
        'BEV_AP40_easy_loose': 7.0,
    }
    assert car_ap_table(ap) == {}


# ------------------------------------------------------------------------------ pose, loss
def test_pose_error_summary_counts_only_images_with_a_pose():
    lidar = dict(pitch=1.0, roll=-0.5, height=1.7, source='lidar')
    objects = dict(pitch=0.2, roll=0.1, height=1.6, source='objects')
    nominal = dict(pitch=0.0, roll=0.0, height=1.65, source='nominal')
    poses = [
        (lidar, dict(pitch=1.5, roll=0.5)),  # errors 0.5, 1.0
        (objects, dict(pitch=0.0, roll=0.4)),  # errors 0.2, 0.3
        (nominal, dict(pitch=2.0, roll=2.0)),  # no label: skipped
        (None, dict(pitch=2.0, roll=2.0)),  # no ground pose at all: skipped
        (lidar, None),  # the model predicts no pose: skipped
    ]
    s = pose_error_summary(poses)
    assert s['mean_abs_pitch_error_deg'] == pytest.approx(0.35)
    assert s['mean_abs_roll_error_deg'] == pytest.approx(0.65)
    assert (s['num_images'], s['num_with_gt_pose'], s['num_predicted'], s['num_scored']) == (
        5,
        3,
        4,
        2,
    )
    s = pose_error_summary(poses, no_pose_sources=('nominal', 'objects'))
    assert s['mean_abs_pitch_error_deg'] == pytest.approx(0.5)
    assert s['num_scored'] == 1
    s = pose_error_summary([(nominal, dict(pitch=1.0, roll=1.0)), (lidar, None)])
    assert s['mean_abs_pitch_error_deg'] is None and s['num_scored'] == 0


def test_loss_trend():
    assert loss_trend([]) is None
    assert loss_trend([float(i) for i in range(1, 11)]) == (1.5, 9.5)  # window 10 // 5 = 2
    assert loss_trend([4.0, 2.0]) == (4.0, 2.0)  # at least one iteration
    first, last = loss_trend(list(range(1000)))  # window capped at 20
    assert (first, last) == (9.5, 989.5)


# ------------------------------------------------------------------------------ table
def _block(ap_mod: float, depth: float | None, pitch: float | None) -> dict:
    return dict(
        car_ap40={'3D_AP40_moderate_strict': ap_mod, 'BEV_AP40_moderate_loose': ap_mod + 1},
        depth=dict(
            mean_abs_depth_error_m=depth,
            median_abs_depth_error_m=depth,
            num_matched=0 if depth is None else 3,
            num_gt_cars=4,
        ),
        pose=dict(mean_abs_pitch_error_deg=pitch, mean_abs_roll_error_deg=pitch),
    )


def _parse(table: str) -> list[dict]:
    head, _, *rows = table.splitlines()
    keys = [c.strip() for c in head.strip('|').split('|')]
    return [dict(zip(keys, (c.strip() for c in r.strip('|').split('|')))) for r in rows]


def test_format_report_table():
    ceiling = {'3D_AP40_moderate_strict': 65.0, 'BEV_AP40_moderate_loose': 65.0}
    runs = [
        dict(name='smoke', before=_block(0.0, None, None), after=_block(40.0, 0.25, None)),
        dict(name='mogde-smoke', before=_block(0.0, None, 1.0), after=_block(60.0, 0.06, 0.004)),
    ]
    rows = _parse(format_report_table(ceiling, runs))
    assert [r['run'] for r in rows] == [
        'ceiling',
        'smoke before',
        'smoke after',
        'mogde-smoke before',
        'mogde-smoke after',
    ]
    assert [r['3D mod'] for r in rows] == ['65.00', '0.00', '40.00', '0.00', '60.00']
    assert rows[1]['3D easy'] == 'n/a'
    assert rows[2]['depth err (m) mean / median'] == '0.250 / 0.250'
    assert rows[2]['matched cars'] == '3/4' and rows[1]['matched cars'] == '0/4'
    assert rows[2]['pitch / roll err (deg)'] == 'n/a / n/a'
    assert rows[4]['pitch / roll err (deg)'] == '0.004 / 0.004'
    loose = _parse(format_report_table(ceiling, runs, iou='loose'))
    assert [r['BEV mod'] for r in loose] == ['65.00', '1.00', '41.00', '1.00', '61.00']
    with pytest.raises(ValueError, match='iou'):
        format_report_table(ceiling, runs, iou='0.7')


# ------------------------------------------------------------------------------ the run
def test_default_frames():
    # the embedded root lacks 000010 and 000025: its own six frames
    embedded = ['000008', '000021', '000032', '000036', '000038', '000107']
    assert default_frames(EMBEDDED) == embedded
    if KITTI_MINI is not None:
        assert default_frames(KITTI_MINI) == list(PREFERRED_FRAMES)


@pytest.mark.parametrize('iters, milestone', [(None, 800), (300, 240)])
def test_build_config_is_the_overfit_run(tmp_path: Path, iters, milestone):
    """docs/overfit.md's run of the kitti-mini config: 1000 iterations (or ``iters``), Adam
    1e-3 after a 50-iteration linear warm-up, x0.1 for the last fifth, batch 2 at 320x96, no
    augmentation, every loader and evaluator on the frames' train infos, no checkpoint."""
    cfg = build_config(MOGDE_MINI, tmp_path / 'data', tmp_path / 'w' / '0_x', iters, None, None, 7)
    n = 1000 if iters is None else iters
    assert run_settings(cfg) == dict(
        iters=n,
        batch_size=2,
        img_scale=[320, 96],
        lr=1e-3,
        param_scheduler=[
            dict(type='LinearLR', start_factor=0.1, by_epoch=False, begin=0, end=50),
            dict(
                type='MultiStepLR',
                by_epoch=False,
                begin=0,
                end=n,
                milestones=[milestone],
                gamma=0.1,
            ),  # fmt: skip
        ],
        seed=7,
    )
    steps = [p['type'] for p in cfg.train_dataloader.dataset.pipeline]
    assert not {'RandomCameraPose', 'RandomShiftScale', 'MoGDERandomFlip3D'} & set(steps)
    for key in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        assert cfg[key].dataset.data_root == str(tmp_path / 'data') + '/'
        assert cfg[key].dataset.ann_file == 'kitti_infos_train.pkl' and cfg[key].num_workers == 0
    assert cfg.val_evaluator.ann_file == str(tmp_path / 'data' / 'kitti_infos_train.pkl')
    assert cfg.default_hooks.checkpoint is None and cfg.optim_wrapper.optimizer.type == 'Adam'
    small = build_config(MOGDE_MINI, tmp_path / 'd', tmp_path / 'w' / '1_x', 2, (128, 64), 5e-4, 0)
    assert run_settings(small)['img_scale'] == [128, 64] and run_settings(small)['lr'] == 5e-4


def test_run_rejects_bad_settings(tmp_path: Path):
    with pytest.raises(ValueError, match='report.txt'):
        OverfitSettings(out=(tmp_path / 'report.txt',))
    with pytest.raises(ValueError, match='missing.py does not exist'):
        OverfitSettings(configs=(tmp_path / 'missing.py',))
    with pytest.raises(FileNotFoundError, match='000010'):
        make_data_root(['000010'], EMBEDDED, tmp_path / 'data')
    with pytest.raises(ValueError, match='six digits'):
        make_data_root(['38'], EMBEDDED, tmp_path / 'data')


def test_tool_end_to_end(tmp_path: Path):
    """2 iterations of SMOKE + MoGDE on embedded frame 000038 at 128x64 (about 20 s).

    Frame 000038 by hand: 11 Cars; easy (> 40 px, occlusion 0, truncation <= 0.15) 3,
    moderate (> 25 px, occlusion <= 1) 3 more, hard (occlusion 2) 1 more, 4 below 25 px. The
    ceiling is (N - 1) / 40: 5.00 / 12.50 / 15.00.
    """
    out_json, out_md = tmp_path / 'report.json', tmp_path / 'report.md'
    done = subprocess.run(
        [
            sys.executable,
            str(TOOL),
            '--configs',
            str(MOGDE_MINI),
            '--root',
            str(EMBEDDED),
            '--frames',
            '000038',
            '--iters',
            '2',
            '--img-scale',
            '128',
            '64',
            '--work-dir',
            str(tmp_path / 'work'),
            '--out',
            str(out_json),
            '--out',
            str(out_md),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    report = json.loads(out_json.read_text())
    assert report['frames'] == ['000038']
    ceiling = [report['ceiling'][f'3D_AP40_{d}_strict'] for d in DIFFS]
    assert ceiling == pytest.approx([5.0, 12.5, 15.0], abs=1e-3)
    (run,) = report['runs']
    assert (run['name'], run['model'], run['iters'], run['img_scale']) == (
        'mogde-smoke',
        'MoGDEMono3D',
        2,
        [128, 64],
    )
    assert run['config'] == str(MOGDE_MINI.relative_to(REPO))
    assert tuple(report['machine']) == MACHINE_KEYS
    for stage in ('before', 'after'):
        assert run[stage]['depth']['num_gt_cars'] == 11
        assert run[stage]['pose']['num_images'] == 1 and run[stage]['pose']['num_predicted'] == 1
    assert math.isfinite(run['loss_last_mean'])
    rows = [r['run'] for r in _parse(out_md.read_text().split('IoU 0.7:\n\n')[1].split('\n\n')[0])]
    assert rows == ['ceiling', 'mogde-smoke before', 'mogde-smoke after']
