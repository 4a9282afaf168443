"""The M3D-RPN-style head on a real batch: two KITTI frames through the kitti-mini config's
pipeline (augmentations off), the head built from that config.

- ``loss``: finite classification, 2D and 3D terms; gradients reach both towers and the blend
  weights; a few optimiser steps on fixed features lower the loss;
- ``predict``: outputs built by hand to say "this object at its best anchor" for every labelled
  object (the coder's targets) come back, after decoding, NMS and back-projection, as the
  labelled 3D boxes (3D IoU > 0.99 against the ground truth, computed with the package's
  exact rotated IoU), as ``CameraInstance3DBoxes`` with the right labels.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT
from mmdet3d.registry import MODELS
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.config import Config
from mmengine.registry import init_default_scope
from mmengine.runner import Runner

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.evaluation.rotated_iou import box3d_overlap
from mogde_plugin.geometry.angles import yaw_to_alpha
from mogde_plugin.models.cores.m3drpn.anchors import box_iou
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
CONFIG = REPO / 'projects/M3DRPN/configs/m3drpn_dla34_dlaneck-s16_gn-all_1xb2-2e_kitti-mini-cpu.py'
FRAMES = ('000038', '000021')


@pytest.fixture(scope='module')
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp('kitti_two_frames')
    (root / 'training').mkdir()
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
    # no augmentation, and only the labelled objects of the classes (the ignore regions have
    # their own test, test_m3drpn_ignore_regions.py)
    skipped = (*cfg.augmentations, 'MoGDEM3DRPNIgnoreRegions')
    loader.dataset.pipeline = [p for p in loader.dataset.pipeline if p['type'] not in skipped]
    batch = next(iter(Runner.build_dataloader(loader)))
    head_cfg = dict(cfg.model.bbox_head, train_cfg=cfg.model.train_cfg, test_cfg=cfg.model.test_cfg)
    samples = batch['data_samples']
    for s, img in zip(samples, batch['inputs']['img']):
        s.set_metainfo(dict(batch_input_shape=tuple(img.shape[-2:])))
    return head_cfg, samples


def _feats(samples, seed=0) -> tuple[torch.Tensor]:
    h, w = samples[0].metainfo['img_shape'][:2]
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(len(samples), 256, -(-h // 32) * 2, -(-w // 32) * 2, generator=g),)


def test_loss_on_a_real_batch_is_finite_and_trains(setup) -> None:
    head_cfg, samples = setup
    torch.manual_seed(0)
    head = MODELS.build(head_cfg)
    head.init_weights()
    feats = _feats(samples)
    losses = head.loss(feats, samples)
    assert set(losses) == {'loss_cls', 'loss_bbox_2d', 'loss_bbox_3d'}
    assert all(torch.isfinite(v) and v > 0 for v in losses.values())
    sum(losses.values()).backward()
    for name in ('prop_global.weight', 'prop_banded.conv.weight', 'outputs.blend_logits'):
        grad = dict(head.named_parameters())[name].grad
        assert grad is not None and grad.abs().sum() > 0, name
    opt = torch.optim.Adam(head.parameters(), lr=1e-3)
    totals = []
    for _ in range(6):
        opt.zero_grad()
        total = sum(head.loss(feats, samples).values())
        total.backward()
        opt.step()
        totals.append(float(total))
    assert totals[-1] < 0.8 * totals[0]


@pytest.mark.parametrize('refine', [False, True])
def test_predict_recovers_the_labelled_boxes(setup, refine: bool) -> None:
    head_cfg, samples = setup
    head = MODELS.build(dict(head_cfg, test_cfg=dict(head_cfg['test_cfg'], refine_yaw=refine)))
    feat_h, feat_w = _feats(samples)[0].shape[-2:]
    A, C = head.num_anchors, head.num_classes
    cls = torch.zeros(len(samples), A, C + 1, feat_h, feat_w)
    cls[:, :, C] = 10.0  # background everywhere
    deltas = torch.zeros(len(samples), 11, A, feat_h, feat_w)
    metas = [s.metainfo for s in samples]
    for i, s in enumerate(samples):
        anchors, priors = head.bbox_coder.grid(feat_h, feat_w, float(metas[i]['img_shape'][0]))
        gt2d = s.gt_instances.bboxes
        gt3d = s.gt_instances_3d
        best = box_iou(anchors, gt2d).argmax(0)  # each object's best anchor
        centre = gt3d.bboxes_3d.gravity_center
        target = head.bbox_coder.encode(
            anchors[best],
            priors[best],
            gt2d,
            gt3d.centers_2d,
            gt3d.depths,
            gt3d.bboxes_3d.dims,
            yaw_to_alpha(gt3d.bboxes_3d.yaw, centre[:, 0], centre[:, 2]),
        )
        cell, a = best // A, best % A
        r, c = cell // feat_w, cell % feat_w
        cls[i, a, :, r, c] = 0.0
        cls[i, a, gt3d.labels_3d, r, c] = 10.0
        deltas[i, :, a, r, c] = target.T.float()
    results = head.predict_by_feat(cls.flatten(1, 2), deltas.flatten(1, 2), metas)
    for s, res in zip(samples, results):
        gt = s.gt_instances_3d
        assert isinstance(res.bboxes_3d, CameraInstance3DBoxes)
        assert len(res.bboxes_3d) == len(gt.bboxes_3d) > 0
        iou = box3d_overlap(res.bboxes_3d.tensor.double(), gt.bboxes_3d.tensor.double())
        match = iou.argmax(1)
        assert (res.labels_3d == gt.labels_3d[match]).all()
        if refine:  # the label's 2D box is not exactly the projected 3D box: yaw may move
            assert np.median(iou.max(1).values.numpy()) > 0.7
        else:
            assert iou.max(1).values.min() > 0.99
