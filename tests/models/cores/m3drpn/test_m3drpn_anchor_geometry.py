"""Anchor geometry (mogde_plugin.models.cores.m3drpn.anchors) against hand computations, brute
force, mmdet3d's box corners and real KITTI labels."""

from __future__ import annotations

import tarfile

import numpy as np
import pytest
import torch
from data_helpers import KITTI_LABELS, KITTI_ROOT, requires_kitti_labels
from mmdet3d.structures import CameraInstance3DBoxes

from mogde_plugin.datasets.kitti_io import read_calib_file, read_label_file
from mogde_plugin.evaluation.rotated_iou import box3d_overlap_aligned
from mogde_plugin.geometry.angles import alpha_to_yaw, wrap_angle, yaw_to_alpha
from mogde_plugin.models.cores.m3drpn.anchors import (
    anchor_grid,
    anchor_priors,
    anchor_sizes,
    assign_anchors,
    backproject,
    box3d_corners,
    box_iou,
    centred_box_iou,
    decode_deltas,
    encode_deltas,
    refine_yaw,
)

CLASSES = ('Car', 'Pedestrian', 'Cyclist')
NOMINAL_HEIGHT = 375.0  # the unit for label-only statistics (KITTI images are 370-375 rows)
# P2 of KITTI frame 000000 (data/kitti_labels/README.md: a stand-in for any frame)
P2 = np.array(
    [
        [721.5377, 0.0, 609.5593, 44.85728],
        [0.0, 721.5377, 172.854, 0.2163791],
        [0.0, 0.0, 1.0, 0.002745884],
    ]
)


def test_anchor_sizes_m3drpn_series() -> None:
    """12 heights from 32 to 384 px of a 512 px image in a geometric series, 3 ratios each."""
    s = anchor_sizes().numpy()
    assert s.shape == (36, 2)
    h = s[::3, 1] * 512
    assert h[0] == pytest.approx(32) and h[-1] == pytest.approx(384)
    assert np.allclose(h[1:] / h[:-1], 12 ** (1 / 11))
    assert np.allclose(s[:, 0] / s[:, 1], np.tile([0.5, 1.0, 1.5], 12))


def test_box_ious_by_hand() -> None:
    a = np.array([[0.0, 0.0, 4.0, 2.0]])
    b = np.array([[2.0, 1.0, 6.0, 3.0], [10.0, 10.0, 11.0, 11.0], [0.0, 0.0, 4.0, 2.0]])
    # overlap 2 x 1 = 2, union 8 + 8 - 2 = 14
    assert np.allclose(box_iou(a, b), [[2 / 14, 0.0, 1.0]])
    # centred: 2x4 vs 4x1 -> inter 2 x 1 = 2, union 8 + 4 - 2 = 10
    assert np.allclose(centred_box_iou(np.array([[2.0, 4.0]]), np.array([[4.0, 1.0]])), 0.2)


def test_anchor_grid_centres_and_order() -> None:
    sizes = torch.tensor([[0.1, 0.2], [0.3, 0.1]], dtype=torch.float64)
    grid = anchor_grid(sizes, 2, 3, 16, img_height=100.0)
    assert grid.shape == (2 * 3 * 2, 4)
    for i in range(2):
        for j in range(3):
            for a in range(2):
                x1, y1, x2, y2 = grid[(i * 3 + j) * 2 + a].tolist()
                assert (x1 + x2) / 2 == pytest.approx(16 * j + 7.5)
                assert (y1 + y2) / 2 == pytest.approx(16 * i + 7.5)
                assert x2 - x1 == pytest.approx(100 * sizes[a, 0].item())
                assert y2 - y1 == pytest.approx(100 * sizes[a, 1].item())


def test_assign_anchors_rules() -> None:
    ious = torch.tensor(
        [
            [0.6, 0.1],  # fg of object 0
            [0.45, 0.2],  # ignored (>= bg_iou 0.4 here), not best of any object
            [0.1, 0.38],  # best anchor of object 1 (>= best_iou 0.35): fg
            [0.0, 0.1],  # background
        ]
    )
    out = assign_anchors(ious, fg_iou=0.5, bg_iou=0.4, best_iou=0.35)
    assert out.tolist() == [0, -2, 1, -1]
    assert assign_anchors(torch.zeros(3, 0)).tolist() == [-1, -1, -1]


def _label_objects() -> list[dict]:
    """Every labelled object of the 7481 files (Car / Pedestrian / Cyclist), parsed here."""
    objs = []
    with tarfile.open(next(KITTI_LABELS.glob('*.tar.gz'))) as tar:
        for member in tar:
            if not member.isfile() or not member.name.endswith('.txt'):
                continue
            for line in tar.extractfile(member).read().decode().splitlines():
                f = line.split()
                if f and f[0] in CLASSES:
                    objs.append(dict(zip(('x1', 'y1', 'x2', 'y2'), map(float, f[4:8]))))
                    objs[-1].update(
                        h3=float(f[8]),
                        w3=float(f[9]),
                        l3=float(f[10]),
                        z=float(f[13]),
                        alpha=float(f[3]),
                    )
    return objs


@requires_kitti_labels('every Car, Pedestrian and Cyclist of the 7481 label files (the .tar.gz)')
def test_anchor_priors_equal_brute_force_over_7481_label_files() -> None:
    objs = [o for o in _label_objects() if (o['y2'] - o['y1']) / NOMINAL_HEIGHT >= 0.0625]
    assert len(objs) > 20000
    sizes = anchor_sizes().numpy()
    buckets = [[] for _ in sizes]
    for o in objs:  # brute force: every anchor shape by hand, first maximum wins
        w, h = (o['x2'] - o['x1']) / NOMINAL_HEIGHT, (o['y2'] - o['y1']) / NOMINAL_HEIGHT
        best, best_a = -1.0, -1
        for a, (aw, ah) in enumerate(sizes):
            inter = min(w, aw) * min(h, ah)
            iou = inter / (w * h + aw * ah - inter)
            if iou > best:
                best, best_a = iou, a
        if best > 0.2:
            buckets[best_a].append([o['z'], o['w3'], o['h3'], o['l3'], o['alpha']])
    wh = np.array([[o['x2'] - o['x1'], o['y2'] - o['y1']] for o in objs]) / NOMINAL_HEIGHT
    values = np.array([[o['z'], o['w3'], o['h3'], o['l3'], o['alpha']] for o in objs])
    priors, counts = anchor_priors(wh, values, sizes)
    assert counts.tolist() == [len(b) for b in buckets]
    for a, bucket in enumerate(buckets):
        if bucket:
            assert np.allclose(priors[a], np.mean(bucket, axis=0), rtol=1e-12, atol=1e-9)
        else:
            assert np.isnan(priors[a]).all()
    # the priors are physically sensible: smaller anchors are farther away
    used = counts > 100
    z = priors[used, 0]
    assert z[0] > 3 * z[-1]


def _frame(frame_id: str):
    """Objects of one real frame: 2D boxes, projected gravity centres, boxes (gravity)."""
    calib = read_calib_file(KITTI_ROOT / 'training' / 'calib' / f'{frame_id}.txt')
    labels = [
        o
        for o in read_label_file(KITTI_ROOT / 'training' / 'label_2' / f'{frame_id}.txt')
        if o['type'] in CLASSES
    ]
    P = np.asarray(calib['P2'])[:3]
    boxes2d = np.array([o['bbox'] for o in labels])
    hwl = np.array([o['dimensions'] for o in labels])
    loc = np.array([o['location'] for o in labels])
    centre = loc - np.stack([np.zeros(len(loc)), hwl[:, 0] / 2, np.zeros(len(loc))], -1)
    proj = np.c_[centre, np.ones(len(centre))] @ P.T
    ry = np.array([o['rotation_y'] for o in labels])
    boxes_bottom = np.c_[loc, hwl[:, 2], hwl[:, 0], hwl[:, 1], ry]  # (x, y, z, l, h, w, ry)
    return (
        P,
        boxes2d,
        proj[:, :2] / proj[:, 2:],
        proj[:, 2],
        centre,
        hwl[:, [2, 0, 1]],
        ry,
        (boxes_bottom),
    )


@pytest.mark.parametrize('frame_id', ['000038', '000021'])
def test_encode_decode_round_trip_on_real_labels(frame_id: str) -> None:
    """Encode each object at its assigned anchors, decode, back-project: 3D IoU > 0.99."""
    P, boxes2d, centers2d, depths, centre, dims, ry, boxes_bottom = _frame(frame_id)
    sizes = anchor_sizes()
    anchors = anchor_grid(sizes, 24, 78, 16, img_height=375.0).numpy()
    assigned = assign_anchors(torch.from_numpy(box_iou(anchors, boxes2d))).numpy()
    fg = np.flatnonzero(assigned >= 0)
    gt = assigned[fg]
    assert len(np.unique(gt)) == len(boxes2d)  # every object gets an anchor
    rng = np.random.default_rng(0)
    priors = np.c_[rng.uniform(5, 50, 36), rng.uniform(0.5, 2, (36, 3)), rng.uniform(-3, 3, 36)]
    a_priors = priors[fg % 36]
    alphas = yaw_to_alpha(ry, centre[:, 0], centre[:, 2])[gt]
    d = encode_deltas(
        anchors[fg], a_priors, boxes2d[gt], centers2d[gt], depths[gt], dims[gt], alphas
    )
    b2, c2, dep, dm, al = decode_deltas(anchors[fg], a_priors, d)
    assert np.allclose(b2, boxes2d[gt], atol=1e-6)
    xyz = backproject(c2, dep, P)
    yaw = alpha_to_yaw(al, xyz[:, 0], xyz[:, 2])
    bottom = xyz + np.stack([np.zeros(len(xyz)), dm[:, 1] / 2, np.zeros(len(xyz))], -1)
    decoded = np.c_[bottom, dm, yaw]
    iou = box3d_overlap_aligned(decoded, boxes_bottom[gt])
    assert iou.min() > 0.99


def test_box_corners_equal_mmdet3d() -> None:
    boxes = torch.tensor(
        [[1.0, 1.5, 12.0, 4.0, 1.5, 1.7, 0.7], [-3.0, 1.6, 30.0, 0.8, 1.8, 0.6, -2.5]]
    )
    ref = CameraInstance3DBoxes(boxes).corners  # bottom-centre origin
    gravity = CameraInstance3DBoxes(boxes).gravity_center
    ours = box3d_corners(gravity, boxes[:, 3:6], boxes[:, 6])
    for r, o in zip(ref, ours):  # same 8 points (order may differ)
        dist = torch.cdist(r, o)
        assert dist.min(1).values.max() < 1e-5 and dist.min(0).values.max() < 1e-5


@pytest.mark.parametrize('offset', [0.45, -0.4, 0.25])
def test_refine_yaw_recovers_known_yaw(offset: float) -> None:
    """The 2D box of a box projected at a known yaw (projected here with mmdet3d's corners)
    brings a perturbed yaw back to the true one."""
    boxes = torch.tensor(
        [
            [2.0, 1.6, 15.0, 4.0, 1.5, 1.7, 0.6],
            [-6.0, 1.7, 25.0, 3.8, 1.5, 1.6, -1.2],
            [4.0, 1.6, 9.0, 4.2, 1.4, 1.8, 2.8],
            [-1.0, 1.7, 35.0, 0.9, 1.7, 0.6, 0.1],
        ],
        dtype=torch.float64,
    )
    corners = CameraInstance3DBoxes(boxes).corners.numpy()
    uvw = np.c_[corners.reshape(-1, 3), np.ones(len(boxes) * 8)] @ P2.T
    uv = (uvw[:, :2] / uvw[:, 2:]).reshape(len(boxes), 8, 2)
    target = np.c_[uv.min(1), uv.max(1)]
    gravity = boxes[:, :3].numpy() - np.c_[np.zeros(4), boxes[:, 4].numpy() / 2, np.zeros(4)]
    true = boxes[:, 6].numpy()
    yaw, iou = refine_yaw(P2, target, gravity, boxes[:, 3:6].numpy(), true + offset)
    assert np.abs(wrap_angle(yaw - true)).max() < 0.02
    assert iou.min() > 0.98
