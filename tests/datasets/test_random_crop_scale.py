"""``RandomCropScale``: GUPNet's crop window, and the camera it leaves after the affine resize.

References, independent of the code under test: the window worked out by hand for given
normal draws (clip ranges included), the share of clipped draws from the normal CDF, the
affine map of a window written out from its definition (window centre to output centre, scale
``out_w / window width``), and the 3D centres read from the label files and projected by hand.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
from data_helpers import KITTI_ROOT
from mmcv.transforms import Compose
from mmdet3d.datasets import KittiDataset
from mmdet3d.registry import TRANSFORMS
from mmdet3d.utils import register_all_modules

import mogde_plugin.datasets.transforms as mt
from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.datasets.kitti_io import read_label_file

register_all_modules(init_default_scope=True)

W, H = 1242, 375
OUT_W, OUT_H = 1280, 384
CLASSES = ('Pedestrian', 'Cyclist', 'Car')


class _Draws:
    """Stand-in for ``np.random.random`` / ``np.random.randn`` returning scripted values."""

    def __init__(self, uniform: float, normals: tuple[float, ...]) -> None:
        self.uniform = uniform
        self.normals = list(normals)

    def random(self) -> float:
        return self.uniform

    def randn(self) -> float:
        return self.normals.pop(0)


def _window(monkeypatch, uniform: float, normals: tuple[float, ...], **kwargs) -> dict:
    draws = _Draws(uniform, normals)
    monkeypatch.setattr(np.random, 'random', draws.random)
    monkeypatch.setattr(np.random, 'randn', draws.randn)
    results = dict(img=np.zeros((H, W, 3), dtype=np.uint8), cam2img=np.eye(3).tolist())
    out = mt.RandomCropScale(**kwargs)(results)
    assert draws.normals == []  # every scripted normal used, none more
    return out


# (normals n0, n1, n2) -> (scale, dx, dy) by hand, with scale = 0.4, shift = 0.1:
# s = clip(1 + 0.4 n0, 0.6, 1.4), d = clip(0.1 n, -0.2, 0.2)
WINDOWS = [
    ((0.5, 0.3, -0.7), (1.2, 0.03, -0.07)),
    ((-1.0, 2.0, -2.0), (0.6, 0.2, -0.2)),  # exactly at the clip limits
    ((5.0, -5.0, 5.0), (1.4, -0.2, 0.2)),  # clipped
    ((-5.0, 3.0, -3.0), (0.6, 0.2, -0.2)),  # clipped
    ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
]


@pytest.mark.parametrize('normals,expected', WINDOWS)
def test_window_by_hand(monkeypatch, normals, expected) -> None:
    s, dx, dy = expected
    out = _window(monkeypatch, 0.49, normals)
    assert out['affine_aug'] is True
    np.testing.assert_allclose(out['size'], (W * s, H * s), rtol=1e-6)
    np.testing.assert_allclose(out['center'], (W / 2 + W * dx, H / 2 + H * dy), rtol=1e-6)
    assert out['center'].dtype == out['size'].dtype == np.float32


def test_no_window_leaves_the_whole_image(monkeypatch) -> None:
    out = _window(monkeypatch, 0.5, ())  # not below prob 0.5: nothing drawn
    assert out['affine_aug'] is False
    np.testing.assert_array_equal(out['center'], (W / 2, H / 2))
    np.testing.assert_array_equal(out['size'], (W, H))
    out = _window(monkeypatch, 0.2, (1.0, 0.5, 0.5), scale=0.2, shift=0.05, prob=0.25)
    np.testing.assert_allclose(out['size'], (W * 1.2, H * 1.2), rtol=1e-6)  # 1 + 0.2 * 1
    np.testing.assert_allclose(out['center'], (W * 0.525, H * 0.525), rtol=1e-6)


def _phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def test_draw_distribution() -> None:
    """Seeded draws: half get a window; the scale sits on its lower (upper) clip with the
    probability P(n < -1) (P(n > 1)), a shift on one of its clips with P(|n| > 2)."""
    np.random.seed(0)
    transform = mt.RandomCropScale()
    n = 20000
    scales, shifts, drawn = [], [], 0
    for _ in range(n):
        out = transform(dict(img=np.zeros((H, W, 3), dtype=np.uint8), cam2img=np.eye(3)))
        if out['affine_aug']:
            drawn += 1
            scales.append(out['size'][0] / W)
            shifts.append(out['center'][0] / W - 0.5)
    scales, shifts = np.array(scales), np.array(shifts)
    sigma = math.sqrt(0.25 / n)
    assert abs(drawn / n - 0.5) < 5 * sigma
    assert scales.min() == pytest.approx(0.6, abs=1e-6)
    assert scales.max() == pytest.approx(1.4, abs=1e-6)
    m = len(scales)
    for share, p in (
        (np.mean(scales < 0.6 + 1e-6), _phi(-1.0)),
        (np.mean(scales > 1.4 - 1e-6), _phi(-1.0)),
        (np.mean(np.abs(shifts) > 0.2 - 1e-6), 2 * _phi(-2.0)),
    ):
        assert abs(share - p) < 5 * math.sqrt(p * (1 - p) / m), (share, p)
    assert np.abs(shifts).max() == pytest.approx(0.2, abs=1e-6)


def test_bad_arguments() -> None:
    for kwargs in (dict(scale=1.0), dict(scale=-0.1), dict(shift=-0.1), dict(prob=1.5)):
        with pytest.raises(ValueError, match='RandomCropScale'):
            mt.RandomCropScale(**kwargs)
    assert TRANSFORMS.get('RandomCropScale') is mt.RandomCropScale


# ----------------------------------------------------------------------------- on real frames
@pytest.fixture(scope='module')
def dataset(tmp_path_factory) -> KittiDataset:
    """Three labelled frames of the KITTI root with the package's infos (no LiDAR)."""
    frames = sorted(p.stem for p in (KITTI_ROOT / 'training' / 'label_2').glob('*.txt'))[:3]
    root = tmp_path_factory.mktemp('kitti_crop')
    (root / 'training').mkdir()
    (root / 'ImageSets').mkdir()
    for sub in ('image_2', 'calib', 'label_2'):
        (root / 'training' / sub).symlink_to(KITTI_ROOT / 'training' / sub)
    (root / 'ImageSets' / 'train.txt').write_text(''.join(f + '\n' for f in frames))
    create_kitti_infos(root, root, splits=['train'], progress=False)
    return KittiDataset(
        data_root=str(root) + '/',
        ann_file='kitti_infos_train.pkl',
        data_prefix=dict(img='training/image_2'),
        pipeline=[],
        modality=dict(use_lidar=False, use_camera=True),
        load_type='fov_image_based',
        box_type_3d='Camera',
        metainfo=dict(classes=CLASSES),
    )


LOAD = [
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


def _run(dataset: KittiDataset, i: int, steps: list) -> dict:
    info = copy.deepcopy(dataset.get_data_info(i))
    info['box_type_3d'], info['box_mode_3d'] = dataset.box_type_3d, dataset.box_mode_3d
    results = Compose(LOAD)(info)
    results['gt_labels_3d'] = np.arange(len(results['gt_labels_3d']))  # tag: label-file order
    return Compose(steps)(results)


def _gravity_centres(frame_dir: Path, frame: str) -> np.ndarray:
    """The gravity centres ``(x, y - h / 2, z)`` of the frame's Car / Pedestrian / Cyclist."""
    objects = read_label_file(frame_dir / 'label_2' / f'{frame}.txt')
    centres = [
        np.asarray(o['location']) - (0.0, o['dimensions'][0] / 2, 0.0)
        for o in objects
        if o['type'] in CLASSES
    ]
    return np.array(centres).reshape(-1, 3)


def _affine(center: np.ndarray, size: np.ndarray) -> np.ndarray:
    """The window's map to the network input: centre to output centre, scale out_w / width."""
    a = OUT_W / float(size[0])
    return np.array(
        [[a, 0.0, OUT_W / 2 - a * center[0]], [0.0, a, OUT_H / 2 - a * center[1]], [0, 0, 1]]
    )


def _project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    uvw = X @ P[:3, :3].T + P[:3, 3]
    return uvw[:, :2] / uvw[:, 2:3]


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_labelled_centres_project_onto_centers_2d(dataset, seed) -> None:
    """After RandomCropScale (a window always drawn) and MoGDEAffineResize, the label files'
    gravity centres project through ``input_cam2img`` onto the transformed ``centers_2d``, and
    ``input_cam2img`` is the window's affine times the frame's P2."""
    np.random.seed(seed)
    steps = [
        dict(type='RandomCropScale', prob=1.0),
        dict(type='MoGDEAffineResize', img_scale=(OUT_W, OUT_H), down_ratio=4),
    ]
    frame_dir = Path(dataset.data_root) / 'training'
    for i in range(len(dataset)):
        results = _run(dataset, i, steps)
        frame = Path(results['img_path']).stem
        assert results['affine_aug'] is True and results['img'].shape[:2] == (OUT_H, OUT_W)
        T = _affine(results['center'], results['size'])
        P2 = np.asarray(dataset.get_data_info(i)['images']['CAM2']['cam2img'], dtype=np.float64)
        P = np.asarray(results['input_cam2img'])
        np.testing.assert_allclose(P[:3], T @ P2[:3], rtol=1e-6, atol=1e-4)
        np.testing.assert_array_equal(P[3:], P2[3:])
        kept = results['gt_labels_3d']
        assert len(kept) == len(results['centers_2d']) > 0
        centres = _gravity_centres(frame_dir, frame)[kept]
        np.testing.assert_allclose(
            _project(results['input_cam2img'], centres), results['centers_2d'], atol=1e-2
        )
        # the window's centre lands on the output centre
        np.testing.assert_allclose(
            (T @ np.append(results['center'], 1.0))[:2], (OUT_W / 2, OUT_H / 2), atol=1e-9
        )


def test_after_a_flip_the_flipped_labels_project_onto_centers_2d(dataset) -> None:
    np.random.seed(3)
    steps = [
        dict(type='MoGDERandomFlip3D', flip_ratio_bev_horizontal=1.0),
        dict(type='RandomCropScale', prob=1.0),
        dict(type='MoGDEAffineResize', img_scale=(OUT_W, OUT_H), down_ratio=4),
    ]
    for i in range(len(dataset)):
        results = _run(dataset, i, steps)
        assert results['flip'] is True
        centres = results['gt_bboxes_3d'].gravity_center.numpy().astype(np.float64)
        np.testing.assert_allclose(
            _project(results['input_cam2img'], centres), results['centers_2d'], atol=1e-2
        )


def test_an_untracked_transform_before_it_is_an_error(dataset) -> None:
    steps = [
        dict(type='Resize3D', scale=(621, 188), keep_ratio=True),
        dict(type='RandomCropScale', prob=1.0),
    ]
    with pytest.raises(RuntimeError, match='RandomCropScale: the image geometry changed'):
        _run(dataset, 0, steps)
