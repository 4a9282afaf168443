"""Pose-robustness benchmark (paper Table 3): MoGDEKittiMetric undoing a test-time camera
rotation, the robustness and pose-aug configs, the same perturbation for every model, and
the benchmark's plan of runs (mogde_plugin.analysis.robustness_run, the body of
tools/analysis_tools/robustness_eval.py).

References are independent of the code under test: the official KITTI devkit's AP40 of the
ground truth fed back as predictions (kitti_mini's as the devkit printed it, docs/reports/stack.md;
the embedded frames' worked by hand from the devkit's rule), a camera rotation and
its pixel motion written out here from docs/conventions.md, a closed-form bound on what the
dropped box tilt can change, the seeded draw as docs/robustness.md documents it, and the
parent configs the robustness and pose-aug configs inherit.
"""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
import zlib
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import pytest
import torch
from data_helpers import KITTI_MINI, KITTI_ROOT
from mmcv.transforms import Compose
from mmdet3d.datasets import KittiDataset
from mmdet3d.structures import CameraInstance3DBoxes, Det3DDataSample
from mmdet3d.utils import register_all_modules
from mmengine.config import Config
from mmengine.evaluator import Evaluator
from mmengine.structures import InstanceData

import mogde_plugin  # noqa: F401  (registers the transforms and MoGDEKittiMetric)
from mogde_plugin.analysis import robustness_run
from mogde_plugin.analysis.config_pairs import PAIR_SHARED_KEYS
from mogde_plugin.analysis.config_variants import perturbed_config, perturbed_pose_variant
from mogde_plugin.analysis.robustness import perturbed_test_pipeline
from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.evaluation.kitti_metric import MoGDEKittiMetric
from mogde_plugin.structures.boxes import undo_camera_rotation

register_all_modules(init_default_scope=True)

REPO = Path(__file__).resolve().parents[2]
SMOKE_CONFIGS = REPO / 'projects' / 'SMOKE' / 'configs'
CLASSES = ['Pedestrian', 'Cyclist', 'Car']
DIFFS = ('easy', 'moderate', 'hard')
SIGMA = 3.0
SEED = 0

#: Official KITTI devkit (cpp/evaluate_object.cpp, 41 points) on the label files of the KITTI
#: root fed back as predictions: Car AP40 in 2D, BEV and 3D. kitti_mini's 34: as the devkit
#: printed it (docs/reports/stack.md). The six embedded ones: worked by hand from the devkit's
#: code, 100 (n - 1) / 40 for n < 41 counted cars, n = 10 / 22 / 31 read from the files (the
#: count is written out at DEVKIT_EMBEDDED_CAR in tests/evaluation/test_kitti_eval.py).
DEVKIT_CAR_AP40 = (
    {'easy': 65.0, 'moderate': 100.0, 'hard': 100.0}
    if KITTI_MINI
    else {'easy': 22.5, 'moderate': 52.5, 'hard': 75.0}
)
#: frames and 'Car' label lines of the KITTI root (kitti_mini: 34 and 104; embedded: 6 and
#: 6 + 6 + 6 + 7 + 11 + 7 = 43, counted in 000008, 000021, 000032, 000036, 000038, 000107)
NUM_FRAMES, NUM_CARS = (34, 104) if KITTI_MINI else (6, 43)

LOAD_GT = [
    dict(type='LoadImageFromFileMono3D'),
    dict(
        type='LoadAnnotations3D',
        with_bbox=True,
        with_label=True,
        with_bbox_3d=True,
        with_label_3d=True,
        with_bbox_depth=True,
    ),
    dict(type='LoadGroundPose'),
]
PACK_GT = dict(type='MoGDEPack3DDetInputs', keys=['img', 'gt_bboxes_3d', 'gt_labels_3d'])


# ------------------------------------------------------------------------------ references
def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_rotation(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """A = R_x(pitch) R_z(roll) (docs/conventions.md)."""
    return rot_x(math.radians(pitch_deg)) @ rot_z(math.radians(roll_deg))


def rotation_angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(R) - 1.0) / 2.0))))


def gravity_centres(boxes: np.ndarray) -> np.ndarray:
    """Bottom centre (x, y, z) and height h -> gravity centre (x, y - h / 2, z) (y down)."""
    g = np.asarray(boxes[:, :3], dtype=np.float64).copy()
    g[:, 1] -= boxes[:, 4] / 2
    return g


def float64_boxes(boxes: np.ndarray) -> CameraInstance3DBoxes:
    """Camera boxes holding a float64 tensor (the constructor always casts to float32)."""
    out = CameraInstance3DBoxes(torch.from_numpy(boxes))
    out.tensor = torch.from_numpy(np.asarray(boxes, dtype=np.float64))
    return out


# -------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope='module')
def kitti_root(tmp_path_factory) -> Path:
    """kitti_mini (else the embedded frames) without LiDAR, so the conversion takes a second:
    a root holding the infos of trainval."""
    root = tmp_path_factory.mktemp('kitti') / 'kitti'
    (root / 'training').mkdir(parents=True)
    for sub in ('calib', 'image_2', 'label_2'):
        os.symlink(KITTI_ROOT / 'training' / sub, root / 'training' / sub)
    os.symlink(KITTI_ROOT / 'ImageSets', root / 'ImageSets')
    create_kitti_infos(root, root, splits=['trainval'], progress=False)
    return root


def pipeline_samples(root: Path, pipeline: List[dict]) -> List[Det3DDataSample]:
    """The packed data samples of every trainval frame (ground truth loaded)."""
    dataset = KittiDataset(
        data_root=str(root) + '/',
        ann_file='kitti_infos_trainval.pkl',
        data_prefix=dict(img='training/image_2'),
        pipeline=pipeline,
        modality=dict(use_lidar=False, use_camera=True),
        load_type='fov_image_based',
        box_type_3d='Camera',
        metainfo=dict(classes=CLASSES),
        test_mode=False,
        filter_empty_gt=False,
    )
    return [dataset[i]['data_samples'] for i in range(len(dataset))]


@pytest.fixture(scope='module')
def gt_samples(kitti_root: Path) -> Dict[str, List[Det3DDataSample]]:
    """The ground truth as loaded ('plain') and after RandomCameraPose, sigma 3, seeded."""
    perturb = dict(type='RandomCameraPose', pitch=SIGMA, roll=SIGMA, seed=SEED)
    return dict(
        plain=pipeline_samples(kitti_root, LOAD_GT + [PACK_GT]),
        rotated=pipeline_samples(kitti_root, LOAD_GT + [perturb, PACK_GT]),
    )


def as_predictions(samples: List[Det3DDataSample]) -> List[Det3DDataSample]:
    """Each sample's ground-truth 3D boxes as its predictions, every score distinct."""
    out, k = [], 0
    for sample in samples:
        gt = sample.gt_instances_3d
        n = len(gt.bboxes_3d)
        pred = Det3DDataSample(metainfo=dict(sample.metainfo))
        pred.pred_instances_3d = InstanceData(
            bboxes_3d=gt.bboxes_3d.clone(),
            labels_3d=gt.labels_3d.clone(),
            scores_3d=1.0 - 1e-3 * torch.arange(k, k + n, dtype=torch.float32),
        )
        pred.pred_instances = InstanceData()
        out.append(pred)
        k += n
    return out


def evaluate(root: Path, samples: List[Det3DDataSample], **metric_args) -> Dict[str, float]:
    """Car AP40 (strict) through mmengine's Evaluator: {'3D_easy': AP, ...}."""
    ann_file = str(root / 'kitti_infos_trainval.pkl')
    evaluator = Evaluator(dict(type='MoGDEKittiMetric', ann_file=ann_file, **metric_args))
    evaluator.dataset_meta = dict(classes=CLASSES)
    preds = as_predictions(samples)
    for start in range(0, len(preds), 4):
        evaluator.process(preds[start : start + 4], data_batch={})
    result = evaluator.evaluate(len(preds))
    return {
        f'{kind}_{d}': result[f'Kitti metric/pred_instances_3d/KITTI/Car_{kind}_AP40_{d}_strict']
        for kind in ('2D', 'BEV', '3D')
        for d in DIFFS
    }


# ---------------------------------------------------------- (a) GT perturbed, then undone
def test_perturbed_ground_truth_scores_like_the_original_after_the_undo(kitti_root, gt_samples):
    """RandomCameraPose (sigma 3, seed 0) moves the ground truth; fed back as
    predictions with the packed cam_rotation, the metric's undo must give the devkit's figures
    for the unperturbed ground truth, and evaluating without the undo must not.

    What the undo cannot restore is the tilt the transform dropped: after the round trip the
    centres and sizes are exact and only the yaw is off. With R's rotation angle theta, the
    heading h (horizontal) goes to R h = a + s e_y, is stored as a / |a|, and comes back as the
    x-z part of (h - s R^T e_y) / |a|, where |s| = |h . R^T e_y| <= sin(theta) and the x-z part
    of R^T e_y is <= sin(theta) long: the yaw error is at most asin(sin(theta)^2). A box turned
    by delta about its centre keeps the original shrunk by delta * (half diagonal) on every
    side, which bounds the BEV IoU (= 3D IoU: heights are exact) from below; for every car here
    that bound is above 0.7, so no match can change and AP must be equal, not just close.
    """
    plain, rotated = gt_samples['plain'], gt_samples['rotated']
    angles = [rotation_angle_deg(np.asarray(s.metainfo['cam_rotation'])) for s in rotated]
    assert len(angles) == NUM_FRAMES and max(angles) > 6.0  # sigma 3 per angle: a real one
    lows, shifts = [], []
    for before, after in zip(plain, rotated):
        b0 = before.gt_instances_3d.bboxes_3d.tensor.double().numpy()
        moved = after.gt_instances_3d.bboxes_3d
        assert len(moved) == len(b0)  # no instance left the image: predictions = all GT
        if not len(b0):
            continue
        R = np.asarray(after.metainfo['cam_rotation'])
        shifts.append(np.abs(moved.tensor.double().numpy()[:, :3] - b0[:, :3]).max())
        sample = dict(
            cam_rotation=R,
            cam2img=after.metainfo['cam2img'],
            pred_instances_3d=dict(bboxes_3d=moved),
        )
        assert undo_camera_rotation(sample)
        back = sample['pred_instances_3d']['bboxes_3d'].tensor.double().numpy()
        np.testing.assert_allclose(back[:, :6], b0[:, :6], rtol=0, atol=2e-5)
        yaw_err = np.abs(np.angle(np.exp(1j * (back[:, 6] - b0[:, 6]))))
        theta = math.radians(rotation_angle_deg(R))
        assert yaw_err.max() <= math.asin(math.sin(theta) ** 2) + 1e-6
        cars = before.gt_instances_3d.labels_3d.numpy() == CLASSES.index('Car')
        length, width = b0[cars, 3], b0[cars, 5]
        margin = yaw_err[cars] * np.hypot(length, width) / 2
        inner = (length - 2 * margin) * (width - 2 * margin)
        lows += list(inner / (2 * length * width - inner))
    assert max(shifts) > 1.0  # metres: the ground truth really moved
    assert len(lows) == NUM_CARS and min(lows) > 0.7

    with_undo = evaluate(kitti_root, rotated)
    for kind in ('2D', 'BEV', '3D'):
        for d in DIFFS:
            assert with_undo[f'{kind}_{d}'] == pytest.approx(DEVKIT_CAR_AP40[d], abs=1e-4), kind

    without = evaluate(kitti_root, rotated, undo_camera_perturbation=False)
    for d in DIFFS:  # the centres moved by about z sin(theta): 1 m at 20 m for 3 degrees
        assert without[f'3D_{d}'] < 0.5 * DEVKIT_CAR_AP40[d]


# --------------------------------------------------- (b) round trip against a hand rotation
def test_round_trip_on_centres_is_the_identity_against_a_hand_written_rotation(gt_samples):
    """The rotation RandomCameraPose records is A(p + dp, r + dr) A(p, r)^T written out by hand
    from its draw and the frame's ground pose; the transform moved the GT centres by
    X -> R (X + t) - t; the metric maps float64 boxes at those centres back to the original
    centres to 1e-9 (and, through ``MoGDEKittiMetric.process``, to float32 precision)."""
    plain, rotated = gt_samples['plain'], gt_samples['rotated']
    checked = 0
    for before, after in zip(plain, rotated):
        b0 = before.gt_instances_3d.bboxes_3d.tensor.double().numpy()
        if not len(b0):
            continue
        pose = before.metainfo['ground_pose']
        dp, dr = after.metainfo['cam_pose_delta']
        R = (
            pose_rotation(pose['pitch'] + dp, pose['roll'] + dr)
            @ pose_rotation(pose['pitch'], pose['roll']).T
        )
        np.testing.assert_allclose(after.metainfo['cam_rotation'], R, rtol=0, atol=1e-12)
        P2 = np.asarray(after.metainfo['cam2img'], dtype=np.float64)
        t = np.linalg.inv(P2[:3, :3]) @ P2[:3, 3]  # P2 = [K | K t]
        g0 = gravity_centres(b0)
        g1 = (g0 + t) @ R.T - t
        moved = after.gt_instances_3d.bboxes_3d.tensor.double().numpy()
        np.testing.assert_allclose(gravity_centres(moved), g1, rtol=0, atol=1e-4)  # float32

        boxes = b0.copy()
        boxes[:, :3] = g1
        boxes[:, 1] += b0[:, 4] / 2  # back to bottom centres, float64
        sample = dict(sample_idx=0, cam_rotation=R, cam2img=P2)
        sample['pred_instances_3d'] = dict(
            bboxes_3d=float64_boxes(boxes),
            scores_3d=torch.ones(len(boxes)),
            labels_3d=torch.zeros(len(boxes), dtype=torch.long),
        )
        sample['pred_instances'] = dict()
        assert undo_camera_rotation(sample)  # what MoGDEKittiMetric.process runs first
        back = sample['pred_instances_3d']['bboxes_3d']
        assert back.tensor.dtype == torch.float64
        assert np.abs(back.gravity_center.numpy() - g0).max() < 1e-9
        assert np.abs(back.tensor.numpy()[:, 3:6] - b0[:, 3:6]).max() < 1e-12

        # through the metric (KittiMetric.process stores the boxes as float32)
        sample['pred_instances_3d']['bboxes_3d'] = float64_boxes(boxes)
        metric = MoGDEKittiMetric(ann_file='unused.pkl')
        metric.process({}, [sample])
        stored = metric.results[0]['pred_instances_3d']['bboxes_3d']
        assert np.abs(stored.gravity_center.double().numpy() - g0).max() < 1e-4
        angle = metric.results[0]['undone_camera_rotation_deg']
        assert angle == pytest.approx(rotation_angle_deg(R), abs=1e-9)
        checked += 1
    # every frame has a Car, Pedestrian or Cyclist (kitti_mini's frame_info.tsv, the labels)
    assert checked == len(plain) == NUM_FRAMES


def test_undo_leaves_unperturbed_samples_alone_and_refuses_incomplete_metas():
    boxes = CameraInstance3DBoxes(torch.tensor([[1.0, 1.6, 20.0, 4.0, 1.5, 1.7, 0.3]]))
    K = np.array([[700.0, 0.0, 600.0], [0.0, 700.0, 180.0], [0.0, 0.0, 1.0]])
    plain = dict(cam_rotation=np.eye(3), cam2img=K, pred_instances_3d=dict(bboxes_3d=boxes))
    assert not undo_camera_rotation(plain)
    assert plain['pred_instances_3d']['bboxes_3d'] is boxes
    assert not undo_camera_rotation(dict(pred_instances_3d=dict(bboxes_3d=boxes)))  # no metas

    R = pose_rotation(2.0, -1.0)
    with pytest.raises(KeyError, match='no cam_rotation'):
        undo_camera_rotation(
            dict(sample_idx=3, cam_pose_delta=(2.0, -1.0), pred_instances_3d=dict(bboxes_3d=boxes))
        )
    with pytest.raises(KeyError, match='no cam2img'):
        undo_camera_rotation(dict(cam_rotation=R, pred_instances_3d=dict(bboxes_3d=boxes)))
    with pytest.raises(ValueError, match='not a rotation'):
        undo_camera_rotation(dict(cam_rotation=2 * R, cam2img=K))
    with pytest.raises(ValueError, match='flipped'):
        undo_camera_rotation(dict(cam_rotation=R, cam2img=K, flip=True))
    with pytest.raises(TypeError, match='undo_camera_perturbation'):
        MoGDEKittiMetric(ann_file='x.pkl', undo_camera_perturbation='yes')

    off = MoGDEKittiMetric(ann_file='x.pkl', undo_camera_perturbation=False)
    sample = dict(
        sample_idx=0,
        cam_rotation=R,
        cam2img=K,
        pred_instances_3d=dict(bboxes_3d=boxes, scores_3d=torch.ones(1), labels_3d=torch.ones(1)),
        pred_instances=dict(),
    )
    off.process({}, [sample])
    assert torch.equal(off.results[0]['pred_instances_3d']['bboxes_3d'].tensor, boxes.tensor)
    assert off.results[0]['undone_camera_rotation_deg'] == 0.0


# ----------------------------------------------------------------------- (c) the configs
MODELS = (
    'smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d',
    'mogde-smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d',
)
SIGMAS = (0, 1, 2, 3)
STOCK_SMOKE = 'mmdet3d::smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py'


def _types(pipeline: List[dict]) -> List[str]:
    return [p['type'] for p in pipeline]


@pytest.fixture(scope='module')
def parents() -> Dict[str, Config]:
    """The unperturbed baseline and +MoGDE configs the robustness configs derive from."""
    return {name: Config.fromfile(str(SMOKE_CONFIGS / f'{name}.py')) for name in MODELS}


@pytest.fixture(scope='module')
def stock(tmp_path_factory) -> Config:
    """mmdet3d's own SMOKE config (through a one-line config inheriting it)."""
    path = tmp_path_factory.mktemp('stock') / 'stock_smoke.py'
    path.write_text(f'_base_ = [{STOCK_SMOKE!r}]\n')
    return Config.fromfile(str(path))


@pytest.mark.parametrize('sigma', SIGMAS)
@pytest.mark.parametrize('model', MODELS)
def test_robustness_configs(model: str, sigma: int, parents: Dict[str, Config]):
    parent = parents[model]
    cfg = perturbed_pose_variant(parent, sigma)
    pipeline = cfg.test_dataloader.dataset.pipeline
    types = _types(pipeline)
    i = types.index('RandomCameraPose')
    assert types.count('RandomCameraPose') == 1 and types[i - 1] == 'LoadGroundPose'
    perturb = pipeline[i]
    assert perturb['pitch'] == perturb['roll'] == sigma
    assert perturb.get('dist', 'normal') == 'normal' and perturb.get('prob', 1.0) == 1.0
    assert isinstance(perturb['seed'], int)
    # inherited, not copied: the parent's pipeline with the perturbation inserted, same model
    rest = [p for p in pipeline if p['type'] != 'RandomCameraPose']
    assert rest == list(parent.test_dataloader.dataset.pipeline)
    assert cfg.model == parent.model
    assert types[-1] == 'MoGDEPack3DDetInputs'
    assert cfg.test_evaluator['type'] == 'MoGDEKittiMetric'
    assert cfg.test_evaluator['undo_camera_perturbation'] is True
    assert cfg.test_evaluator.get('ann_file') == parent.test_evaluator.get('ann_file')
    # the tool applies the same edit to the parent
    edited = perturbed_test_pipeline(
        parent.test_dataloader.dataset.pipeline, float(sigma), perturb['seed']
    )
    assert edited == list(pipeline)
    Compose(pipeline)  # every transform builds


def test_baseline_bookkeeping_leaves_smoke_inputs_unchanged(kitti_root, parents, stock):
    """The baseline config feeds SMOKE exactly what mmdet3d's stock test pipeline does (same
    image, cam2img, trans_mat) on a real frame, and adds the camera metas."""
    ours = parents[MODELS[0]]
    assert ours.model == stock.model and ours.test_evaluator['type'] == 'MoGDEKittiMetric'
    assert _types(ours.test_dataloader.dataset.pipeline) == [
        'LoadImageFromFileMono3D',
        'LoadGroundPose',
        'MoGDEAffineResize',
        'MoGDEPack3DDetInputs',
    ]
    out = {}
    for name, cfg in (('stock', stock), ('ours', ours)):
        dataset = KittiDataset(
            data_root=str(kitti_root) + '/',
            ann_file='kitti_infos_trainval.pkl',
            data_prefix=dict(img='training/image_2'),
            pipeline=cfg.test_dataloader.dataset.pipeline,
            modality=dict(use_lidar=False, use_camera=True),
            load_type='fov_image_based',
            box_type_3d='Camera',
            metainfo=dict(classes=CLASSES),
            test_mode=True,
        )
        out[name] = dataset[0]
    assert torch.equal(out['stock']['inputs']['img'], out['ours']['inputs']['img'])
    m0, m1 = out['stock']['data_samples'].metainfo, out['ours']['data_samples'].metainfo
    np.testing.assert_array_equal(m0['cam2img'], m1['cam2img'])
    np.testing.assert_array_equal(m0['trans_mat'], m1['trans_mat'])
    np.testing.assert_array_equal(m1['cam_rotation'], np.eye(3))


# --------------------------------------------------------------- the tool's config checks
def test_tool_refuses_pipelines_that_cannot_be_undone(parents: Dict[str, Config], stock):
    with pytest.raises(ValueError, match='LoadGroundPose'):
        perturbed_test_pipeline(stock.test_dataloader.dataset.pipeline, 1.0, 0)
    mogde = parents[MODELS[1]]
    stock_pack = [
        dict(p, type='Pack3DDetInputs') if p['type'] == 'MoGDEPack3DDetInputs' else p
        for p in mogde.test_dataloader.dataset.pipeline
    ]
    with pytest.raises(ValueError, match='does not pack cam_rotation'):
        perturbed_test_pipeline(stock_pack, 1.0, 0)
    with pytest.raises(ValueError, match='stock.py: test_evaluator is KittiMetric'):
        perturbed_config(stock, 1.0, 0, 'x.pth', 'w', 'e', 'stock.py')
    # sigma 0 turns a sigma-3 config into the sigma-0 one
    large = perturbed_pose_variant(parents[MODELS[0]], 3.0)
    none = perturbed_pose_variant(parents[MODELS[0]], 0.0)
    unperturbed = perturbed_test_pipeline(large.test_dataloader.dataset.pipeline, 0.0, 0)
    assert unperturbed == list(none.test_dataloader.dataset.pipeline)


def test_tool_config_for_one_sigma(parents: Dict[str, Config], tmp_path: Path):
    """The tool's per-sigma config: the sigma's test pipeline, the checkpoint, its own work dir
    and experiment name; the input config is left as it was."""
    parent = parents[MODELS[1]]
    before = copy.deepcopy(parent.test_dataloader.dataset.pipeline)
    cfg = perturbed_config(parent, 2.0, 5, 'ckpt.pth', str(tmp_path / 's2'), 'run_s2', 'p.py')
    expected = perturbed_test_pipeline(before, 2.0, 5)
    assert list(cfg.test_dataloader.dataset.pipeline) == expected
    assert list(cfg.test_pipeline) == expected
    assert cfg.load_from == 'ckpt.pth' and cfg.resume is False and cfg.launcher == 'none'
    assert cfg.work_dir == str(tmp_path / 's2') and cfg.experiment_name == 'run_s2'
    assert list(parent.test_dataloader.dataset.pipeline) == before


# ------------------------------------------------------- (d) the three-way comparison
PROJECTS = REPO / 'projects'
#: each project's baseline full config; ``<stem>_pose-aug`` and the mogde- twins derive
BASELINES = {
    'SMOKE': 'smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d',
    'GUPNet': 'gupnet_dla34_dlaneck-nodcn_bn_4xb8-140e_kitti-mono3d',
    'MonoPair': 'monopair_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d',
    'M3DRPN': 'm3drpn_dla34_dlaneck-s16_gn-all_1xb2-50ki_kitti-mono3d',
}
#: every config key besides the training data that the pose-aug configs must keep: the model
#: and what a +MoGDE twin keeps too (config_pairs.PAIR_SHARED_KEYS) but the training loader
KEPT_KEYS = ('model', *(k for k in PAIR_SHARED_KEYS if k != 'train_dataloader'))


def _config(project: str, name: str) -> Config:
    return Config.fromfile(str(PROJECTS / project / 'configs' / f'{name}.py'))


@pytest.mark.parametrize('mogde', ('', 'mogde-'), ids=('baseline', 'mogde'))
@pytest.mark.parametrize('project', sorted(BASELINES))
def test_pose_aug_config_adds_only_random_camera_pose(project: str, mogde: str) -> None:
    """``<stem>.py`` (and its mogde- twin) = its ``<stem>_pose-aug.py`` with RandomCameraPose
    removed from the training pipeline, exactly, and nothing else changed."""
    stem = mogde + BASELINES[project]
    full, free = _config(project, f'{stem}_pose-aug'), _config(project, stem)
    steps = list(full.train_dataloader.dataset.pipeline)
    assert [p['type'] for p in steps].count('RandomCameraPose') == 1  # there is one to drop
    expected = [p for p in steps if p['type'] != 'RandomCameraPose']
    assert list(free.train_dataloader.dataset.pipeline) == expected
    assert list(free.train_pipeline) == expected
    rest = {k: v for k, v in free.train_dataloader.items() if k != 'dataset'}
    assert rest == {k: v for k, v in full.train_dataloader.items() if k != 'dataset'}
    data = {k: v for k, v in free.train_dataloader.dataset.items() if k != 'pipeline'}
    assert data == {k: v for k, v in full.train_dataloader.dataset.items() if k != 'pipeline'}
    for key in KEPT_KEYS:
        assert free.get(key) == full.get(key), f'{stem}_pose-aug: {key} changed'


def _draw(seed: int, sigma: float, image: str) -> tuple:
    """The seeded per-image draw as docs/robustness.md documents it: an apply test against
    prob (1 here), then N(0, 1) pitch and roll deltas scaled by sigma."""
    rng = np.random.default_rng([seed, zlib.crc32(image.encode('utf-8'))])
    rng.random()
    dp, dr = rng.normal(0.0, 1.0, size=2) * sigma
    return float(dp), float(dr)


def _test_samples(root: Path, pipeline: List[dict]) -> list:
    dataset = KittiDataset(
        data_root=str(root) + '/',
        ann_file='kitti_infos_trainval.pkl',
        data_prefix=dict(img='training/image_2'),
        pipeline=pipeline,
        modality=dict(use_lidar=False, use_camera=True),
        load_type='fov_image_based',
        box_type_3d='Camera',
        metainfo=dict(classes=CLASSES),
        test_mode=True,
    )
    return [dataset[i] for i in range(len(dataset))]


def test_every_model_sees_the_same_perturbation(kitti_root: Path) -> None:
    """The perturbed test pipelines of configs of different detectors (SMOKE's affine resize to
    1280x384 and 320x96, M3D-RPN's resize to height 512; baselines and MoGDE) give every frame
    the same deltas and camera rotation, equal to the documented seeded draw, and the same
    warped full-resolution image."""
    names = (
        ('SMOKE', BASELINES['SMOKE']),
        ('M3DRPN', f'mogde-{BASELINES["M3DRPN"]}'),
        ('SMOKE', 'mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu'),
    )
    sigma, seed = 3.0, 11
    pipelines = [
        perturbed_test_pipeline(_config(p, n).test_dataloader.dataset.pipeline, sigma, seed)
        for p, n in names
    ]
    sizes, metas, warped = set(), [], []
    for pipeline in pipelines:
        samples = _test_samples(kitti_root, pipeline)
        sizes.add(tuple(samples[0]['inputs']['img'].shape))
        metas.append([s['data_samples'].metainfo for s in samples])
        i = [p['type'] for p in pipeline].index('RandomCameraPose')
        prefix = pipeline[: i + 1] + [dict(type='MoGDEPack3DDetInputs', keys=['img'])]
        warped.append([s['inputs']['img'] for s in _test_samples(kitti_root, prefix)])
    assert len(sizes) == len(names)  # the detectors' inputs differ after the perturbation
    angles = []
    for frames in zip(*metas):
        image = os.path.basename(frames[0]['img_path'])
        dp, dr = _draw(seed, sigma, image)
        for meta in frames:
            assert os.path.basename(meta['img_path']) == image
            assert meta['cam_pose_delta'] == pytest.approx((dp, dr), abs=1e-12)
            np.testing.assert_array_equal(meta['cam_rotation'], frames[0]['cam_rotation'])
        angles.append(rotation_angle_deg(np.asarray(frames[0]['cam_rotation'])))
    assert len(angles) == NUM_FRAMES and max(angles) > 3.0
    for images in zip(*warped):
        for img in images[1:]:
            assert torch.equal(img, images[0])


def _checkpoint(path: Path, config: Path, commit: Optional[str] = 'c0ffee') -> Path:
    """A checkpoint as mmengine's Runner saves it (``meta['cfg']``: the training config's text)
    and MoGDEProvenanceHook marks it (``meta['mogde_provenance']``), with the weights of the
    config's model (randomly initialised)."""
    from mmdet3d.registry import MODELS
    from mmengine.registry import init_default_scope

    cfg = Config.fromfile(str(config))
    meta: dict = dict(cfg=cfg.pretty_text, time='20261219_120000')
    if commit is not None:
        meta['mogde_provenance'] = dict(git_commit=commit, git_uncommitted=[])
    init_default_scope('mmdet3d')
    cfg.model.pop('init_cfg', None)  # random init: nothing to download
    torch.save(dict(meta=meta, state_dict=MODELS.build(cfg.model).state_dict()), path)
    return path


def test_benchmark_plan(tmp_path: Path) -> None:
    """The tool's plan for the three SMOKE configs: the labels of the fair comparison, sigma 0
    added, one run per model and sigma with the same seeded perturbation and its checkpoint,
    and the commit each checkpoint was trained at, read from its meta."""
    stem = BASELINES['SMOKE']
    configs = dict(
        free=SMOKE_CONFIGS / f'{stem}.py',
        aug=SMOKE_CONFIGS / f'{stem}_pose-aug.py',
        mogde=SMOKE_CONFIGS / f'mogde-{stem}_pose-aug.py',
    )
    ckpts = {
        name: _checkpoint(tmp_path / f'{name}.pth', configs[name], commit=f'commit-{name}')
        for name in configs
    }
    specs = [f'{n}={configs[n]}:{ckpts[n]}' for n in configs]
    args = robustness_run.parse_args(
        ['--models', *specs, '--sigmas', '2', '1', '--seed', '7', '--work-dir', str(tmp_path)]
    )
    models, runs = robustness_run.plan_runs(args)
    assert {n: m['comparison'] for n, m in models.items()} == dict(
        free='baseline (no pose aug)', aug='baseline + pose aug', mogde='MoGDE'
    )
    assert [(n, s) for n, s, _ in runs] == [(n, s) for n in configs for s in (0.0, 2.0, 1.0)]
    for name, sigma, cfg in runs:
        steps = [p for p in cfg.test_dataloader.dataset.pipeline if p['type'] == 'RandomCameraPose']
        assert steps == [
            dict(type='RandomCameraPose', pitch=sigma, roll=sigma, dist='normal', seed=7)
        ]
        assert cfg.load_from == str(ckpts[name])
        assert Path(cfg.work_dir).parent == tmp_path / name
    assert len({cfg.experiment_name for _, _, cfg in runs}) == len(runs)
    assert {n: m['trained_commit'] for n, m in models.items()} == {
        n: f'commit-{n}' for n in configs
    }


def test_benchmark_refuses_a_checkpoint_of_another_model(tmp_path: Path, capsys) -> None:
    """The SMOKE baseline's checkpoint tested under the +MoGDE config is refused, naming the
    model fields that differ; so are an unreadable file and a checkpoint without its training
    config. A checkpoint without the provenance hook's record says 'not recorded'."""
    stem = BASELINES['SMOKE']
    base, mogde = SMOKE_CONFIGS / f'{stem}.py', SMOKE_CONFIGS / f'mogde-{stem}.py'
    ckpt = _checkpoint(tmp_path / 'base.pth', base)
    assert robustness_run.main(['--models', f'm={mogde}:{ckpt}']) == 2
    err = capsys.readouterr().err
    assert f"model 'm': {ckpt} was trained as another model than its config describes" in err
    assert 'model.gde differs' in err and 'model.type differs' in err
    empty = tmp_path / 'empty.pth'
    empty.write_bytes(b'')
    assert robustness_run.main(['--models', f'b={base}:{empty}']) == 2
    assert f"model 'b': {empty} is not a readable checkpoint" in capsys.readouterr().err
    bare = tmp_path / 'bare.pth'
    torch.save(dict(state_dict=dict(w=torch.zeros(1))), bare)
    assert robustness_run.main(['--models', f'b={base}:{bare}']) == 2
    assert f"model 'b': {bare} has no training config in its meta" in capsys.readouterr().err
    unmarked = _checkpoint(tmp_path / 'unmarked.pth', base, commit=None)
    args = robustness_run.parse_args(['--models', f'b={base}:{unmarked}', '--sigmas', '1'])
    models, _ = robustness_run.plan_runs(args)
    assert models['b']['trained_commit'] is None


def test_benchmark_refuses_unfair_or_missing_inputs(tmp_path: Path, capsys) -> None:
    base = SMOKE_CONFIGS / f'{BASELINES["SMOKE"]}.py'
    ckpt = _checkpoint(tmp_path / 'a.pth', base)
    other = tmp_path / 'other_data.py'  # the baseline tested on other frames
    other.write_text(
        f'_base_ = [{str(base)!r}]\n'
        "test_dataloader = dict(dataset=dict(ann_file='kitti_infos_train.pkl'))\n"
    )
    rc = robustness_run.main(['--models', f'a={base}:{ckpt}', f'b={other}:{ckpt}'])
    assert rc == 2
    assert "models 'a' and 'b' are tested on different data" in capsys.readouterr().err
    missing = tmp_path / 'missing.pth'
    assert robustness_run.main(['--models', f'a={base}:{missing}']) == 2
    assert f'checkpoint {missing} does not exist' in capsys.readouterr().err
    assert robustness_run.main(['--models', f'a={base}:{ckpt}', f'a={base}:{ckpt}']) == 2
    assert 'repeated: a' in capsys.readouterr().err


def test_the_tool_is_the_command_line_of_the_benchmark(tmp_path: Path) -> None:
    """``tools/analysis_tools/robustness_eval.py`` runs `robustness_run.main`: a missing
    checkpoint is refused with exit status 2 and the reason on stderr, before any test loop."""
    base = SMOKE_CONFIGS / f'{BASELINES["SMOKE"]}.py'
    missing = tmp_path / 'missing.pth'
    done = subprocess.run(
        [
            sys.executable,
            str(REPO / 'tools' / 'analysis_tools' / 'robustness_eval.py'),
            '--models',
            f'a={base}:{missing}',
            '--sigmas',
            '1',
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 2, done.stderr
    assert f'checkpoint {missing} does not exist' in done.stderr
