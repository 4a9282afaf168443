"""The MonoPair box and pair code on real KITTI labels (kitti_mini, or the embedded frames).

- encode -> decode round trip: every kept object decodes to its own 3D box (3D IoU > 0.99 by
  the package's exact rotated-box overlap) and 2D box;
- pair targets equal a brute-force computation from the label file: range-circle pairs of
  same-class 2D box centres ordered left to right, the midpoint's cell and the offset
  ``R_y(theta)^T (C_j - C_i)`` written out with ``math``;
- heatmaps peak (value 1) at each object's and each pair's cell.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT

from mogde_plugin.datasets.kitti_io import read_calib_file, read_image_size, read_label_file
from mogde_plugin.evaluation.rotated_iou import box3d_overlap_aligned
from mogde_plugin.models.cores.monopair.coder import MoGDEMonoPairCoder

CLASSES = ('Pedestrian', 'Cyclist', 'Car')  # mmdet3d's KITTI label order
STRIDE = 4
FRAMES = sorted(p.stem for p in (KITTI_ROOT / 'training' / 'label_2').glob('*.txt'))


def _frame(frame: str) -> dict:
    """Labels of one frame as camera boxes (bottom centre, ``(l, h, w)``) and 2D boxes."""
    root = KITTI_ROOT / 'training'
    objs = [o for o in read_label_file(root / 'label_2' / f'{frame}.txt') if o['type'] in CLASSES]
    h, w = read_image_size(root / 'image_2' / f'{frame}.png')
    P2 = read_calib_file(root / 'calib' / f'{frame}.txt')['P2']
    boxes = torch.tensor(
        [
            [*o['location'], o['dimensions'][2], o['dimensions'][0], o['dimensions'][1]]
            + [o['rotation_y']]
            for o in objs
        ],
        dtype=torch.float64,
    ).reshape(-1, 7)
    return dict(
        objs=objs,
        boxes=boxes,
        bboxes_2d=torch.tensor(np.array([o['bbox'] for o in objs]), dtype=torch.float64).reshape(
            -1, 4
        ),
        labels=torch.tensor([CLASSES.index(o['type']) for o in objs], dtype=torch.long),
        P=torch.from_numpy(P2),
        feat_size=(math.ceil(h / STRIDE), math.ceil(w / STRIDE)),
    )


def _encode(coder: MoGDEMonoPairCoder, f: dict) -> dict:
    gravity = f['boxes'][:, :3].clone()
    gravity[:, 1] -= f['boxes'][:, 4] / 2
    return coder.encode(
        centers_3d=gravity,
        dims=f['boxes'][:, 3:6],
        yaw=f['boxes'][:, 6],
        labels=f['labels'],
        bboxes_2d=f['bboxes_2d'],
        cam2img=f['P'],
        feat_size=f['feat_size'],
    )


def test_frames_found() -> None:
    assert len(FRAMES) >= 6, KITTI_ROOT


@pytest.mark.parametrize('frame', FRAMES)
def test_encode_decode_round_trip_on_real_labels(frame: str) -> None:
    coder = MoGDEMonoPairCoder(stride=STRIDE, num_heading_bins=4)
    f = _frame(frame)
    t = _encode(coder, f)
    assert t['keep'].all(), 'a KITTI 2D box centre fell outside the feature map'
    n = len(t['labels'])
    heading = torch.full((n, 8), -10.0, dtype=torch.float64)
    heading[torch.arange(n), t['heading_bin']] = 10.0
    heading[torch.arange(n), 4 + t['heading_bin']] = t['heading_res']
    dec = coder.decode(
        labels=t['labels'],
        cells=t['cells'],
        offset_2d=t['offset_2d'],
        size_2d=t['size_2d'],
        offset_3d=t['offset_3d'],
        depth_raw=coder.encode_depth(t['depth']),
        log_size=t['log_size'],
        heading=heading,
        cam2img=f['P'],
    )
    bottom = dec['centers_3d'].clone()
    bottom[:, 1] += dec['dims'][:, 1] / 2
    decoded = torch.cat([bottom, dec['dims'], dec['yaw'][:, None]], dim=1)
    iou = box3d_overlap_aligned(decoded, f['boxes'])
    assert (iou > 0.99).all(), iou
    assert torch.allclose(dec['bboxes_2d'], f['bboxes_2d'], atol=1e-6)


def _brute_force_pair_targets(f: dict) -> dict:
    objs = f['objs']
    c2d = [((o['bbox'][0] + o['bbox'][2]) / 2, (o['bbox'][1] + o['bbox'][3]) / 2) for o in objs]
    c3d = [
        (o['location'][0], o['location'][1] - o['dimensions'][0] / 2, o['location'][2])
        for o in objs
    ]
    out = {}
    n = len(objs)
    for i in range(n):
        for j in range(i + 1, n):
            if objs[i]['type'] != objs[j]['type']:
                continue
            mid = ((c2d[i][0] + c2d[j][0]) / 2, (c2d[i][1] + c2d[j][1]) / 2)
            r = math.dist(c2d[i], c2d[j]) / 2
            if any(math.dist(c2d[k], mid) < r for k in range(n) if k not in (i, j)):
                continue
            a, b = (j, i) if c2d[i] > c2d[j] else (i, j)  # left to right: u, then v
            mx, mz = (c3d[a][0] + c3d[b][0]) / 2, (c3d[a][2] + c3d[b][2]) / 2
            th = math.atan2(mx, mz)
            dx, dy, dz = (c3d[b][k] - c3d[a][k] for k in range(3))
            out[(a, b)] = dict(
                cell=(math.floor(mid[0] / STRIDE), math.floor(mid[1] / STRIDE)),
                offset=(
                    math.cos(th) * dx - math.sin(th) * dz,
                    dy,
                    math.sin(th) * dx + math.cos(th) * dz,
                ),
            )
    return out


@pytest.mark.parametrize('frame', FRAMES)
def test_pair_targets_on_real_labels_equal_brute_force(frame: str) -> None:
    coder = MoGDEMonoPairCoder(stride=STRIDE)
    f = _frame(frame)
    t = _encode(coder, f)
    assert t['keep'].all()
    expected = _brute_force_pair_targets(f)
    got = {tuple(p): q for q, p in enumerate(t['pairs'].tolist())}
    assert set(got) == set(expected)
    for pair, q in got.items():
        assert tuple(t['pair_cells'][q].tolist()) == expected[pair]['cell']
        assert t['pair_offset'][q].tolist() == pytest.approx(expected[pair]['offset'], abs=1e-9)


def test_some_frame_has_pairs() -> None:
    coder = MoGDEMonoPairCoder(stride=STRIDE)
    assert any(len(_encode(coder, _frame(fr))['pairs']) for fr in FRAMES)


@pytest.mark.parametrize('frame', FRAMES[:6])
def test_heatmaps_peak_at_object_and_pair_cells(frame: str) -> None:
    coder = MoGDEMonoPairCoder(stride=STRIDE)
    f = _frame(frame)
    t = _encode(coder, f)
    x, y = t['cells'][:, 0], t['cells'][:, 1]
    assert (t['heatmap'][t['labels'], y, x] == 1).all()
    peaks = set(zip(t['labels'].tolist(), x.tolist(), y.tolist()))
    assert int(t['heatmap'].eq(1).sum()) == len(peaks)
    px, py = t['pair_cells'][:, 0], t['pair_cells'][:, 1]
    assert (t['pair_heatmap'][0, py, px] == 1).all()
    assert t['heatmap'].max() <= 1 and t['heatmap'].min() >= 0


def test_bad_mean_sizes_are_rejected() -> None:
    with pytest.raises(ValueError, match='mean_sizes'):
        MoGDEMonoPairCoder(mean_sizes=[[1.0, 2.0]])
