"""The angle helpers (mogde_plugin.geometry.angles) against the alpha written in KITTI label
files, in numpy and in torch, and a hand-worked case."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT

from mogde_plugin.datasets.kitti_io import read_label_file
from mogde_plugin.geometry.angles import alpha_to_yaw, wrap_angle, yaw_to_alpha

CLASSES = ('Car', 'Pedestrian', 'Cyclist')


def test_alpha_matches_kitti_labels_numpy() -> None:
    """``alpha = ry - atan2(x, z)`` agrees with the labels' own alpha (KITTI's annotation tool
    computed it from unrounded poses: a few hundredths of a radian apart at close range; a sign
    or convention error would be off by up to pi)."""
    objs = []
    for path in sorted((KITTI_ROOT / 'training' / 'label_2').glob('*.txt')):
        objs += [o for o in read_label_file(path) if o['type'] in CLASSES]
    x = np.array([o['location'][0] for o in objs])
    z = np.array([o['location'][2] for o in objs])
    ry = np.array([o['rotation_y'] for o in objs])
    alpha = np.array([o['alpha'] for o in objs])
    ours = yaw_to_alpha(ry, x, z)
    err = np.abs(wrap_angle(ours - alpha))
    assert np.median(err) < 0.01 and err.max() < 0.06
    assert np.allclose(wrap_angle(alpha_to_yaw(ours, x, z) - ry), 0, atol=1e-12)
    assert yaw_to_alpha(np.array([0.3]), np.array([2.0]), np.array([2.0]))[0] == pytest.approx(
        0.3 - math.pi / 4
    )


def test_alpha_matches_kitti_labels_torch() -> None:
    # KITTI writes alpha (col 3), location x y z (cols 11-13) and rotation_y (col 14) with 2
    # decimals. alpha = ry - atan2(x, z) holds up to KITTI's own labelling: over the kitti_mini
    # objects the difference has a median of 0.005 rad and a maximum of 0.05 rad (near objects);
    # a wrong sign or argument order would be off by tenths of a radian. The label lines are
    # split here (not read by the package); every class but DontCare: kitti_mini has more than
    # 100 such objects, the six embedded frames 6 + 8 + 10 + 7 + 12 + 8 = 51.
    rows = []
    for path in sorted((KITTI_ROOT / 'training' / 'label_2').glob('*.txt')):
        rows += [line.split() for line in path.read_text().splitlines() if line.strip()]
    a = np.array([[float(r[k]) for k in (3, 11, 13, 14)] for r in rows if r[0] != 'DontCare'])
    assert len(a) >= 51
    alpha, x, z, ry = (torch.from_numpy(a[:, k]) for k in range(4))
    diff = torch.remainder(yaw_to_alpha(ry, x, z) - alpha + math.pi, 2 * math.pi) - math.pi
    assert float(diff.abs().median()) < 0.01
    assert float(diff.abs().max()) < 0.06
    back = torch.remainder(alpha_to_yaw(alpha, x, z) - ry + math.pi, 2 * math.pi) - math.pi
    assert torch.allclose(back, -diff, atol=1e-9)


def test_wrap_angle_by_hand() -> None:
    # pi and -pi both map to -pi (the interval is [-pi, pi)); 3 pi / 2 -> -pi / 2; 7 -> 7 - 2 pi
    got = wrap_angle(
        torch.tensor([math.pi, -math.pi, 1.5 * math.pi, -0.25, 7.0], dtype=torch.float64)
    )
    want = [-math.pi, -math.pi, -math.pi / 2, -0.25, 7.0 - 2 * math.pi]
    assert got.tolist() == pytest.approx(want, abs=1e-12)
    assert wrap_angle(torch.tensor([3.5])).dtype == torch.float32
