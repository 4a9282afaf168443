"""The head's loss against M3D-RPN's loss written out independently (numpy, loops): the ignore
rules, compute_targets' assignment, the hardest-example sampling, the class weights, the
clipped cross-entropy, the -log IoU 2D loss and the smooth-L1 3D loss (lib/loss/rpn_3d.py and
lib/rpn_util.py of M3D-RPN, in this package's box conventions)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from mmdet3d.registry import MODELS
from mmdet3d.structures import CameraInstance3DBoxes, Det3DDataSample
from mmengine.registry import init_default_scope
from mmengine.structures import InstanceData

import mogde_plugin  # noqa: F401
from mogde_plugin.models.cores.m3drpn.anchors import anchor_sizes

IMG_SHAPE = (64, 96)  # a 4 x 6 map at stride 16
VIS = {-1: 1.0, 0: 1.0, 1: 0.66, 2: 0.33, 3: 0.0}
CFG = dict(
    fg_iou=0.5,
    bg_iou=0.5,
    best_iou=0.35,
    ignore_ioa=0.5,
    box_samples=0.02,  # few samples, so that the hardest-example choice matters
    fg_fraction=0.2,
    min_visibility=0.65,
    min_height=0.0625,
    max_cls_loss=2000.0,
)


def _fragment(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    sizes = anchor_sizes()
    a = len(sizes)
    priors = np.c_[
        rng.uniform(5, 50, a), rng.uniform(0.5, 2, (a, 3)), rng.uniform(-3, 3, a)
    ].tolist()
    return dict(
        sizes=sizes.tolist(),
        priors=priors,
        target_means=rng.uniform(-0.1, 0.1, 11).tolist(),
        target_stds=rng.uniform(0.2, 1.0, 11).tolist(),
    )


def _sample(objects: list[tuple]) -> Det3DDataSample:
    """objects: (box_2d, label, occlusion, box_3d bottom centre (x, y, z, l, h, w, ry))."""
    sample = Det3DDataSample(metainfo=dict(img_shape=IMG_SHAPE))
    boxes = torch.tensor([o[0] for o in objects], dtype=torch.float32).reshape(-1, 4)
    b3d = torch.tensor([o[3] for o in objects], dtype=torch.float32).reshape(-1, 7)
    sample.gt_instances = InstanceData(bboxes=boxes, labels=torch.tensor([o[1] for o in objects]))
    sample.gt_instances_3d = InstanceData(
        bboxes_3d=CameraInstance3DBoxes(b3d),
        labels_3d=torch.tensor([o[1] for o in objects]),
        attr_labels=torch.tensor([o[2] for o in objects]),
        centers_2d=(boxes[:, :2] + boxes[:, 2:]) / 2 + torch.tensor([1.5, -2.0]),
        depths=b3d[:, 2] + 0.003,
    )
    return sample


SAMPLES = [
    [
        ([10.0, 20.0, 40.0, 44.0], 2, 0, (1.0, 1.6, 20.0, 3.9, 1.5, 1.6, 0.3)),  # car
        ([60.0, 10.0, 70.0, 40.0], 0, 1, (3.0, 1.7, 15.0, 0.8, 1.7, 0.6, -1.0)),  # pedestrian
        ([40.0, 0.0, 90.0, 60.0], -1, 0, (2.0, 1.6, 12.0, 4.5, 1.9, 1.8, 2.0)),  # a Van
        ([0.0, 40.0, 30.0, 60.0], 2, 2, (-2.0, 1.6, 25.0, 4.0, 1.5, 1.7, 1.2)),  # occluded
        ([85.5, 53.6, 89.5, 57.5], 1, 0, (4.0, 1.6, 40.0, 1.7, 1.6, 0.6, 0.0)),  # 3.9 px high
    ],
    [
        ([30.0, 10.0, 62.0, 50.0], 2, 0, (0.5, 1.6, 10.0, 4.1, 1.5, 1.7, -2.5)),
        ([5.0, 5.0, 25.0, 33.0], 1, 1, (-3.0, 1.7, 18.0, 1.8, 1.7, 0.6, 0.9)),
    ],
]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / area


def _ioa(anchor: np.ndarray, region: np.ndarray) -> float:
    iw = max(0.0, min(anchor[2], region[2]) - max(anchor[0], region[0]))
    ih = max(0.0, min(anchor[3], region[3]) - max(anchor[1], region[1]))
    return iw * ih / ((anchor[2] - anchor[0]) * (anchor[3] - anchor[1]))


def _smooth_l1(x: np.ndarray) -> np.ndarray:
    return np.where(np.abs(x) < 1, 0.5 * x**2, np.abs(x) - 0.5)


def m3drpn_reference(cls, deltas, anchors, priors, means, stds, samples, cfg) -> dict:
    """M3D-RPN's RPN_3D_loss (with determine_ignores and compute_targets), by loops."""
    n_cls = cls.shape[-1] - 1  # background is the last class here, M3D-RPN's 0
    fg_samples, bg_samples, ious, reg = [], [], [], []
    num_fg_candidates = []
    for i, sample in enumerate(samples):
        boxes = sample.gt_instances.bboxes.double().numpy()
        labels = sample.gt_instances_3d.labels_3d.numpy()
        occ = sample.gt_instances_3d.attr_labels.numpy()
        b3d = sample.gt_instances_3d.bboxes_3d.tensor.double().numpy()
        centers = sample.gt_instances_3d.centers_2d.double().numpy()
        depths = sample.gt_instances_3d.depths.double().numpy()
        height = IMG_SHAPE[0]
        ign = [
            labels[m] < 0
            or VIS[int(occ[m])] < cfg['min_visibility']
            or boxes[m, 3] - boxes[m, 1] < cfg['min_height'] * height
            for m in range(len(boxes))
        ]
        valid = [m for m in range(len(boxes)) if not ign[m]]
        ignore = [m for m in range(len(boxes)) if ign[m]]
        if not valid:
            continue
        N = len(anchors)
        ols = np.array([[_iou(anchors[n], boxes[m]) for m in valid] for n in range(N)])
        ols_max, targets = ols.max(1), ols.argmax(1)
        gt_best = [int(ols[:, j].argmax()) for j in range(len(valid)) if ols[:, j].max() >= 0.35]
        fg = np.unique(np.concatenate([np.flatnonzero(ols_max >= cfg['fg_iou']), gt_best]))
        fg = fg.astype(int)
        ign_ol = np.array(
            [max([_ioa(anchors[n], boxes[m]) for m in ignore], default=0.0) for n in range(N)]
        )
        bg = np.flatnonzero(ols_max < cfg['bg_iou'])
        bg = np.setdiff1d(bg, np.flatnonzero(ign_ol >= cfg['ignore_ioa']))
        bg = np.setdiff1d(np.setdiff1d(bg, fg), gt_best)
        num_fg_candidates.append(len(fg))
        fg_num = min(round(N * cfg['box_samples'] * cfg['fg_fraction']), len(fg))
        bg_num = min(round(N * cfg['box_samples'] - fg_num), len(bg))
        logits = cls[i].astype(np.float64)
        prob = np.exp(logits - logits.max(1, keepdims=True))
        prob /= prob.sum(1, keepdims=True)
        fg_lbl = labels[np.array(valid)[targets[fg]]]
        if fg_num > 0 and fg_num != len(fg):
            order = np.argsort(prob[fg, fg_lbl], kind='stable')
            fg, fg_lbl = fg[order][:fg_num], fg_lbl[order][:fg_num]
        if bg_num > 0 and bg_num != len(bg):
            bg = bg[np.argsort(prob[bg, n_cls], kind='stable')][:bg_num]
        for n, lbl in zip(fg, fg_lbl):
            fg_samples.append((i, n, lbl))
            m = valid[targets[n]]
            d = deltas[i, n].astype(np.float64) * stds + means
            ax, ay = (anchors[n, 0] + anchors[n, 2]) / 2, (anchors[n, 1] + anchors[n, 3]) / 2
            aw, ah = anchors[n, 2] - anchors[n, 0], anchors[n, 3] - anchors[n, 1]
            cx, cy, w, h = ax + d[0] * aw, ay + d[1] * ah, aw * math.exp(d[2]), ah * math.exp(d[3])
            pred = np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
            ious.append(_iou(pred, boxes[m]))
            x, y, z, l, hh, ww, ry = b3d[m]
            alpha = ry - math.atan2(x, z)
            alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
            pz, pw, ph, pl, pa = priors[n]
            t = np.array(
                [
                    (centers[m, 0] - ax) / aw,
                    (centers[m, 1] - ay) / ah,
                    depths[m] - pz,
                    math.log(ww / pw),
                    math.log(hh / ph),
                    math.log(l / pl),
                    alpha - pa,
                ]
            )
            t = (t - means[4:]) / stds[4:]
            reg.append(_smooth_l1(deltas[i, n, 4:].astype(np.float64) - t))
        bg_samples += [(i, n, n_cls) for n in bg]
    nfg, nbg = len(fg_samples), len(bg_samples)
    fg_w = cfg['fg_fraction'] / (1 - cfg['fg_fraction']) * nbg / nfg
    ce = []
    for (i, n, lbl), w in [(s, fg_w) for s in fg_samples] + [(s, 1.0) for s in bg_samples]:
        logits = cls[i, n].astype(np.float64)
        lse = logits.max() + math.log(np.exp(logits - logits.max()).sum())
        ce.append(min(max((lse - logits[lbl]) * w, 0.0), cfg['max_cls_loss']))
    return dict(
        loss_cls=float(np.mean(ce)),
        loss_bbox_2d=float(np.mean([-math.log(max(v, 1e-6)) for v in ious])),
        loss_bbox_3d=float(np.sum(reg) / nfg),
        num_fg_candidates=num_fg_candidates,
        fg_cap=round(len(anchors) * cfg['box_samples'] * cfg['fg_fraction']),
    )


@pytest.fixture(scope='module')
def head():
    init_default_scope('mmdet3d')
    torch.manual_seed(0)
    head = MODELS.build(
        dict(
            type='MoGDEM3DRPNHead',
            num_classes=3,
            in_channels=8,
            feat_channels=16,
            num_bands=2,
            bbox_coder=dict(type='MoGDEM3DRPNAnchorCoder', anchors=_fragment(), stride=16),
            train_cfg=CFG,
        )
    )
    head.init_weights()
    with torch.no_grad():  # outputs far from zero, so that the sampling has a choice to make
        for conv in (head.outputs.global_conv, head.outputs.banded_conv.conv):
            conv.weight.normal_(std=0.3)
            conv.bias.normal_(std=0.5)
    return head


def _reference_inputs(head, feats):
    with torch.no_grad():
        cls, deltas = head._flatten(*head(feats))
    anchors, priors = head.bbox_coder.grid(4, 6, float(IMG_SHAPE[0]))
    return (
        cls.numpy(),
        deltas.numpy(),
        anchors.double().numpy(),
        priors.double().numpy(),
        head.bbox_coder.means.double().numpy(),
        head.bbox_coder.stds.double().numpy(),
    )


def test_loss_equals_m3drpn_written_out(head) -> None:
    feats = (torch.randn(2, 8, 4, 6, generator=torch.Generator().manual_seed(1)),)
    samples = [_sample(o) for o in SAMPLES]
    losses = head.loss(feats, samples)
    ref = m3drpn_reference(*_reference_inputs(head, feats), samples, CFG)
    # the example exercises the hardest-example choice (more fg candidates than the cap)
    assert max(ref['num_fg_candidates']) > ref['fg_cap'] > 0
    for key in ('loss_cls', 'loss_bbox_2d', 'loss_bbox_3d'):
        assert float(losses[key]) == pytest.approx(ref[key], rel=1e-4), key


def test_an_image_without_target_objects_is_left_out(head) -> None:
    """An image whose only objects are ignore regions (a Van, a heavily occluded car) adds no
    sample: the batch's losses are those of the other image alone."""
    gen = torch.Generator().manual_seed(2)
    feats = torch.randn(2, 8, 4, 6, generator=gen)
    only_ignored = [SAMPLES[0][2], SAMPLES[0][3]]
    both = head.loss((feats,), [_sample(SAMPLES[1]), _sample(only_ignored)])
    alone = head.loss((feats[:1],), [_sample(SAMPLES[1])])
    for key in both:
        assert float(both[key]) == pytest.approx(float(alone[key]), rel=1e-6), key
    nothing = head.loss((feats[1:],), [_sample(only_ignored)])
    assert all(float(v) == 0 for v in nothing.values())
    sum(nothing.values()).backward()  # the graph is kept
