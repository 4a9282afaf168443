"""Rotated BEV / 3D overlaps against shapely polygon clipping of KITTI devkit boxes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from shapely.geometry import Polygon

from mogde_plugin.evaluation.rotated_iou import (
    bev_box_corners,
    bev_intersection_aligned,
    bev_overlap,
    bev_overlap_aligned,
    box3d_overlap,
    box3d_overlap_aligned,
)


def devkit_polygon(x: float, z: float, length: float, width: float, ry: float) -> Polygon:
    """BEV footprint as the KITTI devkit builds it (computeBox3D / toPolygon).

    Corners (l/2, w/2), (l/2, -w/2), (-l/2, -w/2), (-l/2, w/2) in the object frame, rotated
    by R_y(ry) = [[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]] and kept on the x-z plane.
    """
    rot = np.array([[np.cos(ry), np.sin(ry)], [-np.sin(ry), np.cos(ry)]])
    local = np.array([[1, 1, -1, -1], [1, -1, -1, 1]], dtype=float)
    local *= np.array([[length / 2], [width / 2]])
    pts = rot @ local + np.array([[x], [z]])
    return Polygon(pts.T)


def shapely_bev(b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Intersection areas of (x, z, l, w, ry) pairs."""
    areas = [devkit_polygon(*p).intersection(devkit_polygon(*q)).area for p, q in zip(b1, b2)]
    return np.array(areas)


def random_bev(rng: np.random.Generator, n: int, spread: float = 3.0) -> np.ndarray:
    return np.c_[
        rng.uniform(-spread, spread, (n, 2)),
        rng.uniform(0.3, 5.0, (n, 2)),
        rng.uniform(-np.pi, np.pi, n),
    ]


def test_bev_random_pairs_match_shapely_all_criteria():
    rng = np.random.default_rng(0)
    b1, b2 = random_bev(rng, 3000), random_bev(rng, 3000)
    inter_ref = shapely_bev(b1, b2)
    area1, area2 = b1[:, 2] * b1[:, 3], b2[:, 2] * b2[:, 3]
    assert 0.3 < (inter_ref > 0).mean() < 0.8  # a real mix of overlapping and disjoint pairs
    np.testing.assert_allclose(bev_intersection_aligned(b1, b2), inter_ref, atol=1e-12)
    np.testing.assert_allclose(
        bev_overlap_aligned(b1, b2), inter_ref / (area1 + area2 - inter_ref), atol=1e-12
    )
    np.testing.assert_allclose(bev_overlap_aligned(b1, b2, 0), inter_ref / area1, atol=1e-12)
    np.testing.assert_allclose(bev_overlap_aligned(b1, b2, 1), inter_ref / area2, atol=1e-12)
    np.testing.assert_allclose(bev_overlap_aligned(b1, b2, 2), inter_ref, atol=1e-12)


def test_bev_near_identical_pairs_match_shapely():
    """Tiny perturbations of one box: the regime of the identical-box corner case."""
    rng = np.random.default_rng(1)
    b1 = random_bev(rng, 500)
    b2 = b1 + rng.normal(0, 1e-6, b1.shape) * rng.integers(0, 2, b1.shape)
    inter_ref = shapely_bev(b1, b2)
    iou_ref = inter_ref / (b1[:, 2] * b1[:, 3] + b2[:, 2] * b2[:, 3] - inter_ref)
    np.testing.assert_allclose(bev_overlap_aligned(b1, b2), iou_ref, atol=1e-9)


def test_identical_boxes_give_one():
    rng = np.random.default_rng(2)
    b = random_bev(rng, 1000, spread=60.0)
    np.testing.assert_allclose(bev_overlap_aligned(b, b), 1.0, atol=1e-12)
    b3 = np.c_[rng.uniform(-40, 40, (1000, 3)), rng.uniform(0.3, 5, (1000, 3)), b[:, 4]]
    np.testing.assert_allclose(box3d_overlap_aligned(b3, b3), 1.0, atol=1e-12)
    # Axis-aligned and the exact multiples of pi/2 where corners coincide bit for bit.
    for ry in (0.0, np.pi / 2, np.pi, -np.pi / 2):
        box = np.array([[1.0, 20.0, 4.0, 1.8, ry]])
        assert bev_overlap_aligned(box, box)[0] == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize('ry', [0.0, 0.3, -1.2, np.pi / 2, 2.9])
def test_touching_boxes_give_zero(ry: float):
    length, width = 4.0, 1.8
    base = np.array([5.0, 30.0, length, width, ry])
    along = np.array([np.cos(ry), -np.sin(ry)])  # length axis in (x, z), devkit R_y
    across = np.array([np.sin(ry), np.cos(ry)])
    for offset in (along * length, across * width, along * length + across * width):
        other = base.copy()
        other[:2] += offset
        assert abs(bev_overlap_aligned(base[None], other[None])[0]) < 1e-12
        assert devkit_polygon(*base).intersection(devkit_polygon(*other)).area < 1e-12
    # Stacked vertically (y is the bottom, pointing down): the height overlap is exactly 0.
    b3 = np.array([[5.0, 1.6, 30.0, length, 1.5, width, ry]])
    top = b3.copy()
    top[0, 1] -= 1.5
    assert box3d_overlap_aligned(b3, top)[0] == 0.0


def test_contained_and_disjoint():
    big = np.array([[0.0, 10.0, 6.0, 4.0, 0.4]])
    small = np.array([[0.3, 10.2, 1.0, 0.5, -0.7]])
    assert bev_overlap_aligned(small, big)[0] == pytest.approx(0.5 / 24.0, abs=1e-14)
    assert bev_overlap_aligned(small, big, 0)[0] == pytest.approx(1.0, abs=1e-14)
    assert bev_overlap_aligned(small, big, 1)[0] == pytest.approx(0.5 / 24.0, abs=1e-14)
    far = np.array([[20.0, 10.0, 6.0, 4.0, 0.4]])
    assert bev_overlap_aligned(far, big)[0] == 0.0


def test_rotation_sign_follows_kitti_ry():
    """Positive ry turns the length axis from +x towards -z (R_y of the devkit)."""
    long_box = np.array([[0.0, 0.0, 4.0, 0.5, np.pi / 4]])
    probe = np.array([[1.2, -1.2, 0.2, 0.2, 0.0]])  # on the line z = -x
    assert bev_overlap_aligned(probe, long_box, 0)[0] == pytest.approx(1.0, abs=1e-12)
    mirrored = long_box.copy()
    mirrored[0, 4] = -np.pi / 4
    assert bev_overlap_aligned(probe, mirrored, 0)[0] == 0.0
    # The corners agree with the devkit polygon (same vertex set).
    corners = bev_box_corners(torch.tensor(long_box))[0].numpy()
    ref = np.array(devkit_polygon(*long_box[0]).exterior.coords)[:4]
    assert sorted(map(tuple, corners.round(12))) == sorted(map(tuple, ref.round(12)))


def test_3d_random_pairs_match_shapely_times_height():
    rng = np.random.default_rng(3)
    n = 2000
    b1 = np.c_[rng.uniform(-2, 2, n), rng.uniform(0, 2, n), rng.uniform(-2, 2, n)]
    b2 = np.c_[rng.uniform(-2, 2, n), rng.uniform(0, 2, n), rng.uniform(-2, 2, n)]
    dims1, dims2 = rng.uniform(0.3, 4, (n, 3)), rng.uniform(0.3, 4, (n, 3))  # l, h, w
    ry1, ry2 = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    box1 = np.c_[b1, dims1, ry1]
    box2 = np.c_[b2, dims2, ry2]
    inter_area = shapely_bev(box1[:, [0, 2, 3, 5, 6]], box2[:, [0, 2, 3, 5, 6]])
    # Box k occupies y in [y_k - h_k, y_k].
    lo = np.maximum(b1[:, 1] - dims1[:, 1], b2[:, 1] - dims2[:, 1])
    hi = np.minimum(b1[:, 1], b2[:, 1])
    inter = inter_area * np.clip(hi - lo, 0, None)
    vol1, vol2 = dims1.prod(1), dims2.prod(1)
    assert 0.2 < (inter > 0).mean() < 0.8
    np.testing.assert_allclose(
        box3d_overlap_aligned(box1, box2), inter / (vol1 + vol2 - inter), atol=1e-12
    )
    np.testing.assert_allclose(box3d_overlap_aligned(box1, box2, 0), inter / vol1, atol=1e-12)
    np.testing.assert_allclose(box3d_overlap_aligned(box1, box2, 1), inter / vol2, atol=1e-12)
    np.testing.assert_allclose(box3d_overlap_aligned(box1, box2, 2), inter, atol=1e-12)


def test_all_pairs_and_torch_inputs():
    rng = np.random.default_rng(4)
    a, b = random_bev(rng, 7), random_bev(rng, 5)
    full = bev_overlap(a, b)
    assert full.shape == (7, 5)
    ref = np.array([shapely_bev(np.repeat(a[i : i + 1], 5, 0), b) for i in range(7)])
    area = a[:, 2:3] * a[:, 3:4] + (b[:, 2] * b[:, 3])[None]
    np.testing.assert_allclose(full, ref / (area - ref), atol=1e-12)
    out = bev_overlap(torch.tensor(a), torch.tensor(b))
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float64
    np.testing.assert_allclose(out.numpy(), full, atol=0)
    out32 = bev_overlap(torch.tensor(a, dtype=torch.float32), torch.tensor(b, dtype=torch.float32))
    np.testing.assert_allclose(out32.numpy(), full, atol=1e-5)
    a3 = np.c_[a[:, 0], np.zeros(7), a[:, 1], a[:, 2], np.ones(7), a[:, 3], a[:, 4]]
    b3 = np.c_[b[:, 0], np.zeros(5), b[:, 1], b[:, 2], np.ones(5), b[:, 3], b[:, 4]]
    np.testing.assert_allclose(box3d_overlap(a3, b3), full, atol=1e-12)  # equal heights
    assert bev_overlap(np.zeros((0, 5)), b).shape == (0, 5)


def test_bad_input_raises():
    with pytest.raises(ValueError, match=r'shape \(N, 5\)'):
        bev_overlap_aligned(np.zeros((3, 4)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match='equal lengths'):
        bev_overlap_aligned(np.zeros((3, 5)), np.zeros((2, 5)))
    with pytest.raises(ValueError, match='criterion'):
        bev_overlap_aligned(np.ones((1, 5)), np.ones((1, 5)), criterion=3)
