"""The GUPNet box code on real KITTI labels: encode -> decode reproduces the ground truth.

Every labelled frame of the KITTI root (kitti_mini's 34 when found, else the six embedded
frames; no LiDAR is read) goes through the GUPNet config's own training pipeline
(1280x384 affine resize, without and with a horizontal flip; no random crop or camera-pose
perturbation). The targets built from each frame's ground truth are decoded back as if they
were the network's outputs; the decoded boxes must match the ground truth boxes with 3D IoU
> 0.99 (the exact rotated-box IoU of the package's KITTI evaluation; mmdet3d's
``CameraInstance3DBoxes.overlaps`` is no reference here: mmcv's ``box_iou_rotated`` gives 0.30
for two identical boxes whose yaws differ by 2 pi, which the flip produces). Also checked
against the pipeline: the heatmap peaks sit at the projected 3D centres that mmdet3d writes as
``centers_2d``, and the 2D targets reproduce ``gt_bboxes``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT
from mmdet3d.registry import DATASETS
from mmengine.config import Config
from mmengine.registry import init_default_scope

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.evaluation.rotated_iou import box3d_overlap_aligned
from mogde_plugin.models.cores.gupnet import MoGDEGUPNetCoder
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
CONFIG = REPO / 'projects/GUPNet/configs/gupnet_dla34_dlaneck-nodcn_bn_4xb8-140e_kitti-mono3d.py'
RANDOM_STEPS = ('RandomCameraPose', 'RandomCropScale')


@pytest.fixture(scope='module')
def kitti_root(tmp_path_factory) -> Path:
    """Every labelled frame of the KITTI root as one split (no LiDAR), with its info file."""
    root = tmp_path_factory.mktemp('kitti_all')
    (root / 'training').mkdir()
    (root / 'ImageSets').mkdir()
    for sub in ('image_2', 'calib', 'label_2'):
        (root / 'training' / sub).symlink_to(KITTI_ROOT / 'training' / sub)
    frames = sorted(p.stem for p in (KITTI_ROOT / 'training' / 'label_2').glob('*.txt'))
    (root / 'ImageSets' / 'train.txt').write_text(''.join(f + '\n' for f in frames))
    create_kitti_infos(root, root, splits=['train'], progress=False)
    return root


def _samples(root: Path, flip: bool) -> list:
    cfg = Config.fromfile(str(CONFIG))
    init_default_scope('mmdet3d')
    ds_cfg = cfg.train_dataloader.dataset
    ds_cfg.data_root = str(root) + '/'
    ds_cfg.ann_file = 'kitti_infos_train.pkl'
    pipeline = []
    for p in ds_cfg.pipeline:
        if p['type'] in RANDOM_STEPS:
            continue
        if p['type'] == 'MoGDERandomFlip3D':
            if not flip:
                continue
            p = dict(p, flip_ratio_bev_horizontal=1.0)
        pipeline.append(p)
    ds_cfg.pipeline = pipeline
    dataset = DATASETS.build(ds_cfg)
    return [dataset[i]['data_samples'] for i in range(len(dataset))], cfg


@pytest.mark.parametrize('flip', [False, True], ids=['plain', 'flipped'])
def test_encode_decode_round_trip(kitti_root: Path, flip: bool) -> None:
    samples, cfg = _samples(kitti_root, flip)
    coder_cfg = dict(cfg.model.bbox_head.bbox_coder)
    coder_cfg.pop('type')
    coder = MoGDEGUPNetCoder(**coder_cfg)
    w_in, h_in = 1280, 384
    feat_size = (h_in // coder.stride, w_in // coder.stride)
    ious, kept, total = [], 0, 0
    for sample in samples:
        gt3d, gt2d = sample.gt_instances_3d, sample.gt_instances
        boxes = gt3d.bboxes_3d
        P = torch.as_tensor(np.asarray(sample.metainfo['input_cam2img']), dtype=torch.float64)
        t = coder.encode(
            boxes.gravity_center.double(),
            boxes.dims.double(),
            boxes.yaw.double(),
            gt3d.labels_3d,
            gt2d.bboxes.double(),
            P,
            feat_size,
        )
        keep = t['keep']
        total += len(keep)
        kept += int(keep.sum())
        if not keep.any():
            continue
        # the heatmap peak and the 3D offset give back mmdet3d's projected 3D centre
        c3d = (t['cells'].double() + t['offset_3d']) * coder.stride
        assert torch.allclose(c3d, gt3d.centers_2d[keep].double(), atol=0.02)
        # the 2D targets give back the 2D box
        c2d = t['cells'].double() + t['offset_2d']
        box = torch.cat([c2d - t['size_2d'] / 2, c2d + t['size_2d'] / 2], 1) * coder.stride
        assert torch.allclose(box, gt2d.bboxes[keep].double(), atol=1e-3)
        # each object is a peak (value 1) of its class's heatmap
        assert torch.all(t['heatmap'][t['labels'], t['cells'][:, 1], t['cells'][:, 0]] == 1)
        # decode the targets as if they were predictions
        nb = coder.num_heading_bins
        heading = torch.zeros(len(t['labels']), 2 * nb, dtype=torch.float64)
        heading[torch.arange(len(t['labels'])), t['heading_bin']] = 10.0
        heading[torch.arange(len(t['labels'])), nb + t['heading_bin']] = t['heading_res']
        centres, dims, yaw = coder.decode(
            t['labels'],
            t['cells'],
            t['offset_3d'],
            t['depth'],
            t['size_offset'],
            heading,
            P[:3].expand(len(t['labels']), 3, 4),
        )
        bottom = centres + torch.stack([0 * dims[:, 1], dims[:, 1] / 2, 0 * dims[:, 1]], 1)
        decoded = torch.cat([bottom, dims, yaw[:, None]], 1)
        ious.append(box3d_overlap_aligned(decoded, boxes[keep].tensor.double()))
    ious = torch.cat(ious)
    # nearly every labelled object gets a target (the others: 3D centre outside the image or
    # nearer than 2 m)
    assert kept >= 0.9 * total, (kept, total)
    assert len(ious) == kept
    assert float(ious.min()) > 0.99, ious.min()
