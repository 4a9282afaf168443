"""GUPNet's training recipe in the GUPNet configs: object filter, weight decay, learning rate.

References, independent of the code under test:

- the object filter: KITTI levels worked out by hand for a hand-made instance list, and on real
  frames GUPNet's level rule applied to the label files' text, read here line by line;
- the weight decay: GUPNet's rule (no decay on a parameter whose name holds ``bias``), listed
  by hand for a tiny model and applied by name to the whole GUPNet model;
- the learning rate: GUPNet's trainer loop replayed with torch's own ``LambdaLR`` and the
  cosine warm-up formula, stepped as its trainer steps them, and hand-computed values.
"""

from __future__ import annotations

import math
from pathlib import Path

import mmengine
import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT
from mmcv.transforms import Compose
from mmdet3d.datasets import KittiDataset
from mmdet3d.registry import MODELS
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.config import Config
from mmengine.optim import build_optim_wrapper
from mmengine.registry import PARAM_SCHEDULERS, init_default_scope

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.models.cores.gupnet import MoGDEGUPNetObjectFilter, gupnet_unknown_level
from mogde_plugin.utils.data_paths import repo_root

CONFIGS = repo_root() / 'projects/GUPNet/configs'
#: GUPNet's full configs (both twins, 3 classes and Car only, with and without pose augmentation)
FULL_CONFIGS = sorted(CONFIGS.glob('*_kitti-mono3d*.py'))
CPU_CONFIG = CONFIGS / 'gupnet_dla34_dlaneck-nodcn_bn_1xb2-2e_kitti-mini-cpu.py'
LR = 1.25e-3
WARMUP_START = 1e-5
MAX_EPOCHS = 140


def _name(path: Path) -> str:
    return path.stem


@pytest.fixture(scope='module')
def configs() -> dict[Path, Config]:
    return {p: Config.fromfile(str(p)) for p in FULL_CONFIGS}


def test_the_full_configs_are_found() -> None:
    names = {p.stem for p in FULL_CONFIGS}
    assert len(names) == 6 and sum(n.startswith('mogde-') for n in names) == 3, names


# ----------------------------------------------------------------------------- object filter
#: (truncated, occluded, (x1, y1, x2, y2), GUPNet's level), each level worked out by hand:
#: height h = y2 - y1 + 1; Easy h >= 40, trunc <= 0.15, occ 0; Moderate h >= 25, trunc <= 0.3,
#: occ <= 1; Hard h >= 25, trunc <= 0.5, occ <= 2; DontCare trunc -1; else UnKnown
LEVELS = [
    (0.00, 0, (100.0, 100.0, 200.0, 160.0), 'Easy'),  # h = 61
    (0.20, 1, (100.0, 100.0, 200.0, 130.0), 'Moderate'),  # h = 31
    (0.50, 2, (100.0, 100.0, 200.0, 124.0), 'Hard'),  # h = 25 exactly, trunc 0.5, occ 2
    (0.00, 0, (100.0, 100.0, 200.0, 123.5), 'UnKnown'),  # h = 24.5
    (0.51, 0, (100.0, 100.0, 200.0, 200.0), 'UnKnown'),  # truncated too much
    (0.00, 3, (100.0, 100.0, 200.0, 200.0), 'UnKnown'),  # occlusion unknown
    (-1.0, -1, (0.0, 0.0, 10.0, 10.0), 'DontCare'),
    (0.00, 0, (10.0, 50.0, 60.0, 74.5), 'Hard'),  # h = 25.5: KITTI's devkit needs y2 - y1 > 25
]


def test_unknown_level_by_hand() -> None:
    truncated = np.array([t for t, _, _, _ in LEVELS])
    occluded = np.array([o for _, o, _, _ in LEVELS])
    boxes = np.array([b for _, _, b, _ in LEVELS])
    expected = np.array([level == 'UnKnown' for _, _, _, level in LEVELS])
    np.testing.assert_array_equal(gupnet_unknown_level(truncated, occluded, boxes), expected)


def _instances(levels: list) -> dict:
    """A results dict after LoadAnnotations3D with one object per row of ``levels``."""
    n = len(levels)
    boxes = np.zeros((n, 7), dtype=np.float32)
    boxes[:, 2] = 10.0 + np.arange(n)  # tag each object by its depth
    boxes[:, 3:6] = (4.0, 1.5, 1.6)
    bboxes = np.array([b for _, _, b, _ in levels], dtype=np.float32)
    return dict(
        img_path='hand_made.png',
        gt_bboxes_3d=CameraInstance3DBoxes(boxes),
        gt_labels_3d=np.arange(n),
        gt_bboxes=bboxes,
        gt_bboxes_labels=np.arange(n),
        centers_2d=np.stack([np.arange(n), np.arange(n)], 1).astype(np.float32),
        depths=boxes[:, 2].copy(),
        ann_info=dict(
            truncated=np.array([t for t, _, _, _ in levels]),
            occluded=np.array([o for _, o, _, _ in levels]),
            annotated_bbox=bboxes.astype(np.float64),
        ),
    )


def test_filter_drops_the_unknown_objects_from_every_array() -> None:
    results = MoGDEGUPNetObjectFilter()(_instances(LEVELS))
    kept = [i for i, (_, _, _, level) in enumerate(LEVELS) if level != 'UnKnown']
    assert kept == [0, 1, 2, 6, 7]
    np.testing.assert_array_equal(results['gt_labels_3d'], kept)
    np.testing.assert_array_equal(results['gt_bboxes_labels'], kept)
    np.testing.assert_array_equal(results['centers_2d'][:, 0], kept)
    np.testing.assert_allclose(results['depths'], 10.0 + np.array(kept))
    np.testing.assert_allclose(results['gt_bboxes_3d'].tensor[:, 2].numpy(), 10.0 + np.array(kept))
    assert isinstance(results['gt_bboxes_3d'], CameraInstance3DBoxes)
    np.testing.assert_array_equal(results['gt_bboxes'], np.array([LEVELS[i][2] for i in kept]))


def test_filter_errors_and_empty_frames() -> None:
    results = _instances(LEVELS[:2])
    del results['ann_info']['occluded']
    with pytest.raises(KeyError, match="hand_made.png.*'occluded'.*create_kitti_infos"):
        MoGDEGUPNetObjectFilter()(results)
    results = _instances(LEVELS[:3])
    results['depths'] = results['depths'][:2]
    with pytest.raises(ValueError, match='different lengths'):
        MoGDEGUPNetObjectFilter()(results)
    results = _instances(LEVELS[:3])
    for key in ('gt_bboxes', 'gt_bboxes_labels', 'gt_labels_3d', 'centers_2d', 'depths'):
        results[key] = results[key][:2]
    results['gt_bboxes_3d'] = results['gt_bboxes_3d'][:2]
    with pytest.raises(ValueError, match='right after LoadAnnotations3D'):
        MoGDEGUPNetObjectFilter()(results)
    empty = _instances([])
    empty['ann_info'] = {}  # mmdet3d's ann_info of a frame without objects
    assert len(MoGDEGUPNetObjectFilter()(empty)['gt_labels_3d']) == 0


def _gupnet_level(line: str) -> str:
    """GUPNet's level of one label line, from the text (its Object3d.get_obj_level)."""
    f = line.split()
    truncation, occlusion = float(f[1]), float(f[2])
    y1, y2 = np.float32(f[5]), np.float32(f[7])
    height = float(y2) - float(y1) + 1
    if truncation == -1:
        return 'DontCare'
    if height >= 40 and truncation <= 0.15 and occlusion <= 0:
        return 'Easy'
    if height >= 25 and truncation <= 0.3 and occlusion <= 1:
        return 'Moderate'
    if height >= 25 and truncation <= 0.5 and occlusion <= 2:
        return 'Hard'
    return 'UnKnown'


@pytest.fixture(scope='module')
def kitti_root(tmp_path_factory) -> Path:
    """Every labelled frame of the KITTI root (kitti_mini, else the embedded frames), converted
    by the package's converter (no LiDAR)."""
    root = tmp_path_factory.mktemp('kitti_gupnet_filter')
    (root / 'training').mkdir()
    (root / 'ImageSets').mkdir()
    for sub in ('image_2', 'calib', 'label_2'):
        (root / 'training' / sub).symlink_to(KITTI_ROOT / 'training' / sub)
    frames = sorted(p.stem for p in (KITTI_ROOT / 'training' / 'label_2').glob('*.txt'))
    (root / 'ImageSets' / 'train.txt').write_text(''.join(f + '\n' for f in frames))
    create_kitti_infos(root, root, splits=['train'], progress=False)
    return root


def test_converter_writes_the_label_fields(kitti_root: Path) -> None:
    """Every cam_instances record carries the truncation, occlusion and 2D box of its label
    line (records are matched to lines by their 3D box, in file order)."""
    infos = mmengine.load(kitti_root / 'kitti_infos_train.pkl')['data_list']
    checked = 0
    for info in infos:
        frame = Path(info['images']['CAM2']['img_path']).stem
        lines = (kitti_root / 'training' / 'label_2' / f'{frame}.txt').read_text().splitlines()
        fields = iter([line.split() for line in lines if not line.startswith('DontCare')])
        for record in info['cam_instances']['CAM2']:
            for f in fields:
                h, w, length = map(float, f[8:11])
                box = [*map(float, f[11:14]), length, h, w, float(f[14])]
                if np.allclose(record['bbox_3d'], box, atol=1e-5):
                    break
            else:
                raise AssertionError(f'{frame}: no label line for {record["bbox_3d"]}')
            assert record['truncated'] == float(f[1]) and record['occluded'] == int(f[2])
            assert record['annotated_bbox'] == [float(v) for v in f[4:8]]
            checked += 1
    assert checked > 0


def test_filter_on_real_frames_keeps_gupnets_objects(kitti_root: Path, configs) -> None:
    """The GUPNet config's steps up to the filter keep exactly the Car / Pedestrian / Cyclist
    label lines that GUPNet's level rule keeps, in file order."""
    init_default_scope('mmdet3d')
    cfg = configs[CONFIGS / 'gupnet_dla34_dlaneck-nodcn_bn_4xb8-140e_kitti-mono3d.py']
    steps = [p['type'] for p in cfg.train_pipeline]
    upto = steps.index('MoGDEGUPNetObjectFilter')
    assert steps[upto - 1] == 'LoadAnnotations3D'
    classes = ('Pedestrian', 'Cyclist', 'Car')
    dataset = KittiDataset(
        data_root=str(kitti_root) + '/',
        ann_file='kitti_infos_train.pkl',
        data_prefix=dict(img='training/image_2'),
        pipeline=[],
        modality=dict(use_lidar=False, use_camera=True),
        load_type='fov_image_based',
        box_type_3d='Camera',
        metainfo=dict(classes=classes),
    )
    pipeline = Compose(list(cfg.train_pipeline[: upto + 1]))
    dropped = 0
    for i in range(len(dataset)):
        info = dataset.get_data_info(i)
        frame = Path(info['img_path']).stem
        lines = (kitti_root / 'training' / 'label_2' / f'{frame}.txt').read_text().splitlines()
        expected = []
        for line in lines:
            f = line.split()
            if f[0] not in classes:
                continue
            if _gupnet_level(line) == 'UnKnown':
                dropped += 1
                continue
            h, w, length = map(float, f[8:11])
            x, y, z, ry = map(float, f[11:15])
            expected.append([x, y, z, length, h, w, ry])
        info['box_type_3d'], info['box_mode_3d'] = dataset.box_type_3d, dataset.box_mode_3d
        results = pipeline(info)
        got = results['gt_bboxes_3d'].tensor.numpy().reshape(-1, 7)
        np.testing.assert_allclose(got, np.array(expected).reshape(-1, 7), atol=1e-4)
        assert len(results['gt_bboxes']) == len(results['centers_2d']) == len(expected)
    assert dropped > 0, 'no label line at the UnKnown level: the check would be vacuous'


# ----------------------------------------------------------------------------- weight decay
class _Tiny(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 4, 3)
        self.bn = torch.nn.BatchNorm2d(4)
        self.plain = torch.nn.Conv2d(4, 4, 1, bias=False)
        self.fc = torch.nn.Linear(4, 2)


#: GUPNet's optimizer_helper, by hand: the parameters named '...bias...' get no decay
TINY_DECAY = {
    'conv.weight': 1e-5,
    'conv.bias': 0.0,
    'bn.weight': 1e-5,
    'bn.bias': 0.0,
    'plain.weight': 1e-5,
    'fc.weight': 1e-5,
    'fc.bias': 0.0,
}


def _decays(model: torch.nn.Module, optim_wrapper: dict) -> dict[str, float]:
    wrapper = build_optim_wrapper(model, optim_wrapper)
    decay = {id(p): g['weight_decay'] for g in wrapper.optimizer.param_groups for p in g['params']}
    return {name: decay[id(p)] for name, p in model.named_parameters()}


@pytest.mark.parametrize('path', FULL_CONFIGS, ids=_name)
def test_weight_decay_skips_the_biases(path: Path, configs) -> None:
    cfg = configs[path]
    assert cfg.optim_wrapper.optimizer.type == 'Adam' and cfg.optim_wrapper.optimizer.lr == LR
    assert _decays(_Tiny(), cfg.optim_wrapper) == TINY_DECAY


def test_weight_decay_of_the_whole_model_follows_gupnets_rule() -> None:
    cfg = Config.fromfile(str(CPU_CONFIG))
    init_default_scope('mmdet3d')
    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    decays = _decays(model, cfg.optim_wrapper)
    expected = {name: 0.0 if 'bias' in name else 1e-5 for name, _ in model.named_parameters()}
    assert decays == expected
    assert 0 < sum(d == 0.0 for d in decays.values()) < len(decays)


# ----------------------------------------------------------------------------- learning rate
def _gupnet_lrs() -> list[float]:
    """GUPNet's trainer (code/lib/helpers/trainer_helper.py) replayed: the lr of each epoch.

    Its step scheduler is torch's LambdaLR over the decay list [90, 120] (x0.1 each); its
    warm-up sets ``1e-5 + (lr - 1e-5) (1 - cos(pi k / 5)) / 2`` at its k-th step; after each
    epoch e it steps the warm-up while e < 5, else the step scheduler.
    """
    param = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.Adam([param], lr=LR)

    def decay(epoch: int) -> float:
        return 0.1 ** sum(epoch >= step for step in (90, 120))

    step_scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, decay)
    warmup_step = 0

    def warm_up() -> None:
        for group in optimizer.param_groups:
            cosine = (1 - math.cos(math.pi * warmup_step / 5)) / 2
            group['lr'] = WARMUP_START + (LR - WARMUP_START) * cosine

    warm_up()
    lrs = []
    for epoch in range(MAX_EPOCHS):
        lrs.append(optimizer.param_groups[0]['lr'])
        optimizer.step()
        if epoch < 5:
            warmup_step += 1
            warm_up()
        else:
            step_scheduler.step()
    return lrs


def _config_lrs(cfg: Config) -> list[float]:
    """The lr of each epoch under the config's schedulers (stepped once per epoch, as the
    runner steps epoch-based schedulers)."""
    wrapper = build_optim_wrapper(_Tiny(), cfg.optim_wrapper)
    schedulers = [PARAM_SCHEDULERS.build(dict(s, optimizer=wrapper)) for s in cfg.param_scheduler]
    assert all(s.by_epoch for s in schedulers)
    lrs = []
    for _ in range(cfg.train_cfg.max_epochs):
        lrs.append(wrapper.optimizer.param_groups[0]['lr'])
        wrapper.optimizer.step()
        for scheduler in schedulers:
            scheduler.step()
    return lrs


def test_gupnet_trainer_replay_by_hand() -> None:
    lrs = _gupnet_lrs()
    # cos(36 deg) = 0.80902: 1e-5 + 1.24e-3 * (1 - 0.80902) / 2 = 1.28409e-4
    assert lrs[0] == pytest.approx(1e-5) and lrs[1] == pytest.approx(1.28409e-4, rel=1e-5)
    assert lrs[5] == lrs[94] == pytest.approx(LR)
    assert lrs[95] == lrs[124] == pytest.approx(LR / 10)
    assert lrs[125] == lrs[139] == pytest.approx(LR / 100)


@pytest.mark.parametrize('path', FULL_CONFIGS, ids=_name)
def test_learning_rate_is_gupnets(path: Path, configs) -> None:
    cfg = configs[path]
    assert cfg.train_cfg.max_epochs == MAX_EPOCHS
    np.testing.assert_allclose(_config_lrs(cfg), _gupnet_lrs(), rtol=1e-9, atol=0.0)


# ----------------------------------------------------------------------------- pipelines
@pytest.mark.parametrize('path', FULL_CONFIGS, ids=_name)
def test_training_pipeline_is_gupnets(path: Path, configs) -> None:
    """Filter after the labels, flip 0.5, GUPNet's crop right before the affine resize, and a
    camera-pose augmentation only in the _pose-aug configs."""
    steps = list(configs[path].train_dataloader.dataset.pipeline)
    types = [p['type'] for p in steps]
    expected = ['LoadImageFromFileMono3D', 'LoadAnnotations3D', 'MoGDEGUPNetObjectFilter']
    expected += ['LoadGroundPose', 'MoGDERandomFlip3D']
    expected += ['RandomCameraPose'] if path.stem.endswith('_pose-aug') else []
    expected += ['RandomCropScale', 'MoGDEAffineResize', 'MoGDEPack3DDetInputs']
    assert types == expected
    assert steps[types.index('MoGDERandomFlip3D')]['flip_ratio_bev_horizontal'] == 0.5
    crop = dict(steps[types.index('RandomCropScale')])
    assert crop == dict(type='RandomCropScale', scale=0.4, shift=0.1, prob=0.5)
    assert 'RandomCropScale' in configs[path].ground_pose_augmentations
