"""The yaw refinement: M3D-RPN's hill climbing on the L1 distance of the projected 3D box to the
2D box (lib/rpn_util.py: hill_climb, test_projection), written out here per box in numpy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mogde_plugin.models.cores.m3drpn.anchors import box_l1_distance, refine_yaw

# P2 of KITTI frame 000000
P2 = np.array(
    [
        [721.5377, 0.0, 609.5593, 44.85728],
        [0.0, 721.5377, 172.854, 0.2163791],
        [0.0, 0.0, 1.0, 0.002745884],
    ]
)


def _projected_box(centre, dims, ry):
    """2D box around the 8 projected corners of a KITTI box (gravity centre, (l, h, w)) and
    whether every corner is in front of the camera."""
    l, h, w = dims
    corners = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            for sz in (-1, 1):
                x, y, z = sx * l / 2, sy * h / 2, sz * w / 2
                corners.append(
                    [
                        math.cos(ry) * x + math.sin(ry) * z + centre[0],
                        y + centre[1],
                        -math.sin(ry) * x + math.cos(ry) * z + centre[2],
                    ]
                )
    corners = np.array(corners)
    p = np.c_[corners, np.ones(8)] @ P2.T
    uv = p[:, :2] / p[:, 2:]
    return np.r_[uv.min(0), uv.max(0)], bool((p[:, 2] > 0.1).all())


def _hill_climb(box_2d, centre, dims, ry, step=0.3 * math.pi, r_lim=0.01):
    """M3D-RPN's hill_climb on the yaw alone (step_z_init = 0), ol = -L1."""

    def ol(r):
        proj, valid = _projected_box(centre, dims, r)
        return -np.abs(proj - box_2d).sum(), valid

    best, valid = ol(ry)
    if not valid:
        return ry
    while step > r_lim:
        ol_neg, valid_neg = ol(ry - step)
        ol_pos, valid_pos = ol(ry + step)
        if ol_pos - best <= 0 and ol_neg - best <= 0:
            step *= 0.5
        elif ol_pos - best > 0 and ol_pos > ol_neg and valid_pos:
            ry, best = ry + step, ol_pos
        elif ol_neg - best > 0 and valid_neg:
            ry, best = ry - step, ol_neg
        else:
            step *= 0.5
    while ry > math.pi:
        ry -= 2 * math.pi
    while ry < -math.pi:
        ry += 2 * math.pi
    return ry


def test_box_l1_distance_by_hand() -> None:
    a = np.array([[0.0, 0.0, 10.0, 5.0]])
    b = np.array([[1.0, -2.0, 10.0, 8.0]])
    assert box_l1_distance(a, b).tolist() == [1 + 2 + 0 + 3]


def _scene(seed: int):
    rng = np.random.default_rng(seed)
    n = 12
    centres = np.c_[rng.uniform(-8, 8, n), rng.uniform(1.0, 1.8, n), rng.uniform(6, 45, n)]
    dims = np.c_[rng.uniform(3.2, 4.8, n), rng.uniform(1.3, 1.8, n), rng.uniform(1.4, 1.9, n)]
    true = rng.uniform(-math.pi, math.pi, n)
    # the 2D boxes: the projections at the true yaw, moved by a few pixels (as a detector's)
    boxes = np.array([_projected_box(c, d, r)[0] for c, d, r in zip(centres, dims, true)])
    boxes += rng.normal(0, 2.0, boxes.shape)
    start = true + rng.uniform(-0.5, 0.5, n)
    return boxes, centres, dims, start


@pytest.mark.parametrize('seed', [0, 1])
def test_plain_climb_equals_m3drpn_hill_climb_written_out(seed: int) -> None:
    boxes, centres, dims, start = _scene(seed)
    yaw, _ = refine_yaw(P2, boxes, centres, dims, start, num_candidates=1)
    want = [_hill_climb(b, c, d, r) for b, c, d, r in zip(boxes, centres, dims, start)]
    assert np.allclose(yaw, want, atol=1e-9)


def test_refined_yaw_is_a_local_minimum_of_the_l1_distance() -> None:
    """With the default 25-yaw grid over +-0.3 pi the climb starts with the grid spacing
    0.6 pi / 24 and halves it to 0.0196 before it stops (at most 0.01): neither yaw +- 0.0196
    is closer in L1, nor is the best yaw of the grid."""
    boxes, centres, dims, start = _scene(2)
    yaw, _ = refine_yaw(P2, boxes, centres, dims, start)
    last_step = 0.6 * math.pi / 24 / 4
    grid = np.linspace(-0.3 * math.pi, 0.3 * math.pi, 25)
    for b, c, d, r, r0 in zip(boxes, centres, dims, yaw, start):
        at = np.abs(_projected_box(c, d, r)[0] - b).sum()
        grid_best = min(np.abs(_projected_box(c, d, r0 + g)[0] - b).sum() for g in grid)
        assert at <= grid_best + 1e-9
        for dr in (-last_step, last_step):
            assert at <= np.abs(_projected_box(c, d, r + dr)[0] - b).sum() + 1e-9
