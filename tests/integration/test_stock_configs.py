"""mmdet3d's own SMOKE and PGD configs with the README's MoGDE lines, through mmengine's Runner.

The config is the README's block ("Use it in any mmdet3d config"), read from the README and
written to a file; for PGD only its ``_base_`` path differs. On top of it, only test-size
overrides: the embedded frames as data root (infos written to a temp folder), no pretrained
download, a small input, batch 1, no workers, one training iteration, no validation, two
test frames, and the CPU KITTI metric (mmdet3d's ``KittiMetric`` needs CUDA;
``MoGDEKittiMetric`` takes the same keys). DCN stays on (mmcv's CPU kernels run it).

References: the ground depth map of a test frame against a float64 ray cast through the
frame's camera written out from its calib file and the test pipeline's resize (hand-worked),
with the pose the GDE used; finite losses; the metric's figures.
"""

from __future__ import annotations

import math
import os
import pickle
import re
import uuid
from pathlib import Path

import numpy as np
import pytest
import torch
from data_helpers import EMBEDDED
from mmdet3d.datasets import KittiDataset
from mmdet3d.registry import MODELS
from mmdet3d.utils import register_all_modules
from mmengine.config import Config
from mmengine.hub import get_config
from mmengine.runner import Runner

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.datasets.transforms import MOGDE_META_KEYS
from mogde_plugin.datasets.transforms.ground_pose_hook import add_ground_pose

register_all_modules(init_default_scope=True)

ROOT = Path(__file__).resolve().parents[2]
SMOKE = 'mmdet3d::smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py'
PGD = 'mmdet3d::pgd/pgd_r101-caffe_fpn_head-gn_4xb3-4x_kitti-mono3d.py'
BASELINE, EL = 0.54, 1.65  # the GDE's defaults: KITTI's stereo baseline, fixed camera height
SMALL_AFFINE = (320, 96)  # SMOKE's AffineResize img_scale (stock: 1280 x 384)
SMALL_RESIZE = (320, 96)  # PGD's training Resize scale (stock: 1242 x 375)
PGD_TEST_SCALE = 0.2  # PGD's test Resize scale_factor (stock: 1.0)
TRAIN_FRAMES = ('000008',)
TEST_FRAMES = ('000008', '000021')


def readme_block() -> str:
    """The python block of the README's "Use it in any mmdet3d config" section."""
    text = (ROOT / 'README.md').read_text()
    section = text.split('## Use it in any mmdet3d config\n', 1)[1].split('\n## ', 1)[0]
    return re.search(r'```python\n(.*?)```', section, re.S).group(1)


def config_file(tmp_path: Path, base: str) -> Path:
    block = readme_block()
    assert SMOKE in block
    path = tmp_path / 'user_config.py'
    path.write_text(block.replace(SMOKE, base))
    return path


@pytest.fixture(scope='module')
def kitti_root(tmp_path_factory) -> Path:
    """Embedded frames with their infos: ``TRAIN_FRAMES`` (train), ``TEST_FRAMES`` (val)."""
    root = tmp_path_factory.mktemp('kitti') / 'kitti'
    (root / 'training').mkdir(parents=True)
    for sub in ('calib', 'image_2', 'label_2'):
        os.symlink(EMBEDDED / 'training' / sub, root / 'training' / sub)
    (root / 'ImageSets').mkdir()
    for split, frames in (('train', TRAIN_FRAMES), ('val', TEST_FRAMES)):
        (root / 'ImageSets' / f'{split}.txt').write_text('\n'.join(frames) + '\n')
    create_kitti_infos(root, root, splits=['train', 'val'], progress=False)
    return root


def _set(pipeline: list, type_name: str, **values) -> None:
    steps = [t for t in pipeline if t['type'] == type_name]
    assert steps, f'no {type_name} in {[t["type"] for t in pipeline]}'
    for t in steps:
        t.update(values)


def shrink(cfg: Config, root: Path, work_dir: Path) -> Config:
    """The test-size overrides of the module docstring, in place."""
    for loader in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        cfg[loader].update(num_workers=0, persistent_workers=False, batch_size=1)
        cfg[loader].dataset.data_root = f'{root}/'
    for evaluator in ('val_evaluator', 'test_evaluator'):
        cfg[evaluator].update(type='MoGDEKittiMetric', ann_file=f'{root}/kitti_infos_val.pkl')
    cfg.model.backbone.init_cfg = None
    cfg.train_cfg.update(max_epochs=1)
    cfg.val_cfg = cfg.val_dataloader = cfg.val_evaluator = None  # no validation after training
    cfg.default_hooks.logger.interval = 1
    cfg.work_dir = str(work_dir)
    cfg.experiment_name = f'stock-{uuid.uuid4().hex[:8]}'
    return cfg


def smoke_config(tmp_path: Path, root: Path) -> Config:
    cfg = Config.fromfile(config_file(tmp_path, SMOKE))
    for loader in ('train_dataloader', 'test_dataloader', 'val_dataloader'):
        _set(cfg[loader].dataset.pipeline, 'AffineResize', img_scale=SMALL_AFFINE)
    return shrink(cfg, root, tmp_path / 'work')


def pgd_config(tmp_path: Path, root: Path) -> Config:
    cfg = Config.fromfile(config_file(tmp_path, PGD))
    _set(cfg.train_dataloader.dataset.pipeline, 'mmdet.Resize', scale=SMALL_RESIZE)
    for loader in ('test_dataloader', 'val_dataloader'):
        _set(cfg[loader].dataset.pipeline, 'mmdet.Resize', scale_factor=PGD_TEST_SCALE)
    return shrink(cfg, root, tmp_path / 'work')


def calib_P2(frame: str) -> np.ndarray:
    """``P2`` of the frame's calib file, read here (3 x 4)."""
    for line in (EMBEDDED / 'training' / 'calib' / f'{frame}.txt').read_text().splitlines():
        if line.startswith('P2:'):
            return np.array([float(v) for v in line.split()[1:]]).reshape(3, 4)
    raise AssertionError(f'no P2 in the calib of {frame}')


def input_K(name: str, frame: str, size: tuple[int, int]) -> np.ndarray:
    """K of the test input, written out: SMOKE's AffineResize of the whole image (scale
    W' / W about the centres), PGD's resize (``u' = s (u + 0.5) - 0.5``, s = W' / W)."""
    K = calib_P2(frame)[:, :3]
    H, W = size
    if name == 'smoke':
        w_out, h_out = SMALL_AFFINE
        s = w_out / W
        T = np.array([[s, 0, w_out / 2 - s * W / 2], [0, s, h_out / 2 - s * H / 2], [0, 0, 1]])
    else:
        sx = int(W * PGD_TEST_SCALE + 0.5) / W
        sy = int(H * PGD_TEST_SCALE + 0.5) / H
        T = np.array([[sx, 0, (sx - 1) / 2], [0, sy, (sy - 1) / 2], [0, 0, 1]])
    return T @ K


def ray_cast(K: np.ndarray, pitch: float, roll: float, h: int, w: int, stride: int) -> np.ndarray:
    """``B / z`` of the ground (0 where a cell-centre ray does not go down), pose in degrees:
    the ray ``K^-1 (u, v, 1)`` in the ground frame of ``A = R_x(pitch) R_z(roll)``."""
    p, r = math.radians(pitch), math.radians(roll)
    A = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    A = A @ np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    v, u = np.meshgrid(np.arange(h), np.arange(w), indexing='ij')
    pix = np.stack([stride * u + (stride - 1) / 2, stride * v + (stride - 1) / 2, np.ones_like(u)])
    rays = np.einsum('ij,jhw->ihw', np.linalg.inv(K), pix.astype(np.float64))
    down = np.einsum('ji,jhw->ihw', A, rays)[1]  # y of the ray in the ground frame
    depth = np.where(down > 0, EL / np.where(down > 0, down, 1.0) * rays[2], np.inf)
    return BASELINE / depth


def train_and_test(cfg: Config, name: str) -> None:
    runner = Runner.from_cfg(cfg)
    runner.train()
    scalars = runner.message_hub.log_scalars
    losses = {k: v.current() for k, v in scalars.items() if k.startswith('train/loss')}
    assert 'train/loss_pose' in losses, sorted(losses)  # the hook gave the pose labels
    assert all(math.isfinite(v) for v in losses.values()), losses

    metrics = runner.test()
    ap = [v for k, v in metrics.items() if k.endswith('Car_3D_AP40_moderate_strict')]
    assert ap and all(0.0 <= v <= 100.0 for v in ap), metrics

    model = runner.model
    model.eval()
    batch = model.data_preprocessor(next(iter(runner.test_dataloader)), False)
    with torch.no_grad():
        feats, gde = model.extract_feat_and_ground(batch['inputs'], batch['data_samples'])
    meta = batch['data_samples'][0].metainfo
    frame = Path(meta['img_path']).stem
    _, _, h, w = gde['ground_depth'].shape
    # the level's stride and channels, read from the neck (64: DLANeck, 256: FPN)
    assert model.gde.stride == 4 and feats[0].shape[-2:] == (h, w)
    channels = {'smoke': 64, 'pgd': 256}[name]
    assert model.gde.pose_head.in_channels == model.fusion.in_channels == channels
    K = input_K(name, frame, meta['ori_shape'])
    ref = ray_cast(K, float(gde['pitch'][0]), float(gde['roll'][0]), h, w, stride=4)
    got = gde['ground_depth'][0, 0].double().numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-6)
    assert ref.max() > 0.05  # the map sees ground


def test_smoke_config_trains_and_tests(tmp_path: Path, kitti_root: Path) -> None:
    train_and_test(smoke_config(tmp_path, kitti_root), 'smoke')


def test_pgd_config_trains_and_tests(tmp_path: Path, kitti_root: Path) -> None:
    """PGD's FPN has four levels; MoGDE works on level 0 (P2, stride 4, the finest)."""
    train_and_test(pgd_config(tmp_path, kitti_root), 'pgd')


# -------------------------------------------------------------------- ground-pose labels
@pytest.fixture(scope='module')
def unlabelled_root(kitti_root: Path, tmp_path_factory) -> Path:
    """The same frames with infos that have no ``ground_pose`` (e.g. mmdet3d's converter's)."""
    root = tmp_path_factory.mktemp('unlabelled') / 'kitti'
    root.mkdir()
    os.symlink(kitti_root / 'training', root / 'training')
    for split in ('train', 'val'):
        infos = pickle.loads((kitti_root / f'kitti_infos_{split}.pkl').read_bytes())
        for info in infos['data_list']:
            del info['ground_pose']
        (root / f'kitti_infos_{split}.pkl').write_bytes(pickle.dumps(infos))
    return root


@pytest.mark.parametrize('pose_source', ['predicted', 'gt'])
def test_missing_labels_stop_training_naming_the_info_file(
    tmp_path: Path, unlabelled_root: Path, pose_source: str
) -> None:
    cfg = smoke_config(tmp_path, unlabelled_root)
    cfg.model.gde.pose_source = pose_source
    with pytest.raises(KeyError, match=r'1 of 1 frames .*kitti_infos_train\.pkl.*ground_pose'):
        Runner.from_cfg(cfg).train()


def test_nominal_pose_needs_no_labels(tmp_path: Path, unlabelled_root: Path) -> None:
    cfg = smoke_config(tmp_path, unlabelled_root)
    cfg.model.gde.pose_source = 'nominal'
    runner = Runner.from_cfg(cfg)
    assert runner.model.gde.pose_head is None
    with pytest.warns(UserWarning, match='nominal'):
        runner.train()
    losses = {k: v.current() for k, v in runner.message_hub.log_scalars.items()}
    assert 'train/loss_pose' not in losses
    assert math.isfinite(losses['train/loss'])


def test_stated_level_settings_are_checked(tmp_path: Path, kitti_root: Path) -> None:
    cfg = smoke_config(tmp_path, kitti_root)
    cfg.model.gde.stride = 8
    with pytest.raises(ValueError, match='gde.stride is 8, but neck output 0 has 64 channels'):
        MODELS.build(cfg.model)


# ------------------------------------------------------------ the hook's pipeline edits
def _dataset(pipeline: list) -> KittiDataset:
    return KittiDataset(
        data_root='unused/',
        ann_file='unused.pkl',
        pipeline=pipeline,
        modality=dict(use_lidar=False, use_camera=True),
        load_type='fov_image_based',
        lazy_init=True,
    )


def test_hook_edits_stock_pipelines_and_leaves_mogde_ones() -> None:
    stock = _dataset(get_config(SMOKE).train_pipeline)
    assert add_ground_pose(stock, strict=True)
    steps = stock.pipeline.transforms
    assert [type(t).__name__ for t in steps[-2:]] == ['LoadStockGroundPose', 'Pack3DDetInputs']
    assert steps[-2].strict and 'ground_pose' in steps[-1].meta_keys
    assert not add_ground_pose(stock, strict=True)  # once

    fragment = Config.fromfile(ROOT / 'configs/_base_/datasets/kitti-mono3d-ground-pose.py')
    assert not add_ground_pose(_dataset(fragment.ground_pose_train_pipeline), strict=True)
    no_loader = [t for t in fragment.ground_pose_train_pipeline if t.type != 'LoadGroundPose']
    tracked = _dataset(no_loader[:-1] + [dict(type='Pack3DDetInputs', keys=['img'])])
    assert add_ground_pose(tracked, strict=False)
    names = [type(t).__name__ for t in tracked.pipeline.transforms]
    assert names.index('LoadGroundPose') == names.index('MoGDERandomFlip3D') - 1
    assert set(MOGDE_META_KEYS) <= set(tracked.pipeline.transforms[-1].meta_keys)

    mixed = no_loader[:2] + [dict(type='RandomFlip3D')] + no_loader[2:]
    with pytest.raises(
        ValueError, match=r"mixes MoGDE transforms with the stock \['RandomFlip3D'\]"
    ):
        add_ground_pose(_dataset(mixed), strict=False)
    with pytest.raises(ValueError, match='no Pack3DDetInputs'):
        add_ground_pose(_dataset(get_config(SMOKE).train_pipeline[:-1]), strict=False)
