"""The ignore-region data step (MoGDEM3DRPNIgnoreRegions): a hand-made frame, then two real KITTI
frames through the kitti-mini config's training pipeline (no augmentation) against their label
and calib files."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.config import Config
from mmengine.registry import init_default_scope
from mmengine.runner import Runner

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.datasets.kitti_io import read_calib_file, read_label_file
from mogde_plugin.models.cores.m3drpn import MoGDEM3DRPNIgnoreRegions
from mogde_plugin.utils.data_paths import repo_root

CONFIG = (
    repo_root()
    / 'projects/M3DRPN/configs/m3drpn_dla34_dlaneck-s16_gn-all_1xb2-2e_kitti-mini-cpu.py'
)
FRAMES = ('000038', '000021')  # both have Vans
CLASSES = ('Pedestrian', 'Cyclist', 'Car')


def _instance(label: int, x: float, occluded: int | None = 0) -> dict:
    inst = dict(
        bbox_label=label,
        bbox=[x, 10.0, x + 20.0, 40.0],
        bbox_3d=[x / 10, 1.6, 20.0, 4.0, 1.5, 1.7, 0.1],
        center_2d=[x + 10.0, 25.0],
        depth=20.0,
    )
    if occluded is not None:
        inst['occluded'] = occluded
    return inst


def _results(instances: list[dict]) -> dict:
    """What LoadAnnotations3D leaves: the arrays of the instances of CLASSES."""
    kept = [i for i in instances if i['bbox_label'] in (0, 1, 2)]  # KITTI categories 0..2
    return dict(
        img_path='frame.png',
        instances=instances,
        gt_bboxes=np.array([i['bbox'] for i in kept], dtype=np.float32).reshape(-1, 4),
        gt_bboxes_labels=np.array([i['bbox_label'] for i in kept], dtype=np.int64),
        gt_bboxes_3d=CameraInstance3DBoxes(
            np.array([i['bbox_3d'] for i in kept], dtype=np.float32).reshape(-1, 7)
        ),
        gt_labels_3d=np.array([i['bbox_label'] for i in kept], dtype=np.int64),
        centers_2d=np.array([i['center_2d'] for i in kept], dtype=np.float32).reshape(-1, 2),
        depths=np.array([i['depth'] for i in kept], dtype=np.float32),
    )


def test_hand_made_frame() -> None:
    # a Car, a Van (category 3), a Truck (4: neither class nor ignore class), a Pedestrian
    instances = [
        _instance(2, 0.0, 1),
        _instance(3, 100.0, 2),
        _instance(4, 200.0),
        _instance(0, 300.0, 0),
    ]
    out = MoGDEM3DRPNIgnoreRegions(CLASSES)(_results(instances))
    assert out['gt_labels_3d'].tolist() == [2, 0, -1]
    assert out['gt_bboxes_labels'].tolist() == [2, 0, -1]
    assert out['gt_bboxes'].tolist() == [[0, 10, 20, 40], [300, 10, 320, 40], [100, 10, 120, 40]]
    assert out['attr_labels'].tolist() == [1, 0, 2]
    assert np.allclose(out['centers_2d'][-1], [110, 25]) and out['depths'][-1] == 20
    # the Van's 3D box: bottom centre (10, 1.6, 20), as the loaded boxes
    assert torch.allclose(
        out['gt_bboxes_3d'].tensor[-1], torch.tensor([10, 1.6, 20, 4, 1.5, 1.7, 0.1])
    )
    assert torch.allclose(out['gt_bboxes_3d'].bottom_center[-1], torch.tensor([10, 1.6, 20.0]))


def test_occlusion_not_recorded_and_errors() -> None:
    out = MoGDEM3DRPNIgnoreRegions(CLASSES)(_results([_instance(2, 0.0, None)]))
    assert out['attr_labels'].tolist() == [-1]
    step = MoGDEM3DRPNIgnoreRegions(CLASSES)
    with pytest.raises(ValueError, match='already set'):
        step(dict(_results([_instance(2, 0.0)]), attr_labels=np.zeros(1)))
    with pytest.raises(ValueError, match="frame.png.*not the frame's instances"):
        step(dict(_results([_instance(2, 0.0)]), gt_labels_3d=np.array([0])))
    with pytest.raises(ValueError, match='both classes and ignore classes'):
        MoGDEM3DRPNIgnoreRegions(CLASSES, ignore_classes=('Car',))
    with pytest.raises(ValueError, match='not KITTI categories'):
        MoGDEM3DRPNIgnoreRegions(CLASSES, ignore_classes=('Bus',))


def _label_reference(frame: str) -> tuple[list[int], np.ndarray, list[int]]:
    """From the label and calib files: occlusion states of the class objects then the Vans
    (in file order), the Vans' projected 3D boxes (original pixels), the two counts."""
    objs = read_label_file(KITTI_ROOT / 'training' / 'label_2' / f'{frame}.txt')
    P2 = read_calib_file(KITTI_ROOT / 'training' / 'calib' / f'{frame}.txt')['P2']
    kept = [o for o in objs if o['type'] in CLASSES]
    vans = [o for o in objs if o['type'] == 'Van']
    boxes = []
    for o in vans:
        h, w, l = o['dimensions']
        x, y, z = o['location']
        ry = o['rotation_y']
        c, s = np.cos(ry), np.sin(ry)
        local = np.array(
            [[a * l / 2, -b * h, d * w / 2] for a in (-1, 1) for b in (0, 1) for d in (-1, 1)]
        )
        pts = np.c_[
            c * local[:, 0] + s * local[:, 2] + x,
            local[:, 1] + y,
            -s * local[:, 0] + c * local[:, 2] + z,
        ]
        uvw = np.c_[pts, np.ones(8)] @ P2.T
        uv = uvw[:, :2] / uvw[:, 2:]
        boxes.append(np.r_[uv.min(0), uv.max(0)])
    return (
        [o['occluded'] for o in kept] + [o['occluded'] for o in vans],
        np.array(boxes),
        [len(kept), len(vans)],
    )


def test_real_frames_through_the_training_pipeline(tmp_path) -> None:
    root = tmp_path / 'kitti'
    (root / 'training').mkdir(parents=True)
    (root / 'ImageSets').mkdir()
    for sub in ('image_2', 'calib', 'label_2'):
        (root / 'training' / sub).symlink_to(KITTI_ROOT / 'training' / sub)
    (root / 'ImageSets' / 'train.txt').write_text(''.join(f + '\n' for f in FRAMES))
    create_kitti_infos(root, root, splits=['train'], progress=False)
    cfg = Config.fromfile(str(CONFIG))
    init_default_scope('mmdet3d')
    loader = cfg.train_dataloader
    loader.dataset.data_root = str(root) + '/'
    loader.sampler = dict(type='DefaultSampler', shuffle=False)
    loader.dataset.pipeline = [
        p for p in loader.dataset.pipeline if p['type'] not in cfg.augmentations
    ]
    assert 'MoGDEM3DRPNIgnoreRegions' in [p['type'] for p in loader.dataset.pipeline]
    batch = next(iter(Runner.build_dataloader(loader)))
    for sample in batch['data_samples']:
        frame = sample.metainfo['img_path'].split('/')[-1][:6]
        occluded, van_boxes, (n_kept, n_vans) = _label_reference(frame)
        gt3d, gt2d = sample.gt_instances_3d, sample.gt_instances
        assert n_vans > 0
        assert gt3d.labels_3d.tolist()[n_kept:] == [-1] * n_vans
        assert (gt3d.labels_3d[:n_kept] >= 0).all() and len(gt3d.labels_3d) == n_kept + n_vans
        assert gt3d.attr_labels.tolist() == occluded
        # the Vans' boxes: their projected 3D boxes clipped to the image, resized (pixel
        # centres: x' = s (x + 1/2) - 1/2, docs/conventions.md)
        height, width = sample.metainfo['ori_shape'][:2]
        sy, sx = np.divide(sample.metainfo['img_shape'][:2], (height, width))
        scale = np.array([sx, sy, sx, sy])
        want = (np.clip(van_boxes, 0, [width, height, width, height]) + 0.5) * scale - 0.5
        assert np.allclose(gt2d.bboxes[n_kept:].numpy(), want, atol=0.01)
