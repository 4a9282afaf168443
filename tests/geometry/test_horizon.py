"""Horizon line and vanishing point: defining properties, hand-worked cases, round trips."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mogde_plugin.geometry import (
    flip_intrinsics,
    ground_normal,
    horizon_line,
    horizon_to_params,
    params_to_horizon,
    pose_from_horizon,
    pose_from_horizon_vp,
    pose_to_rotation,
    vanishing_point,
)

from ._refs import random_K, ray_cast_depth, rot_x, rot_z

RNG = np.random.default_rng(2)
N = 30
POSES = RNG.uniform(-np.radians(10), np.radians(10), size=(N, 2))
KS = np.stack([random_K(RNG) for _ in range(N)])


def _horizon_vp():
    A = pose_to_rotation(POSES[:, 0], POSES[:, 1])
    return horizon_line(KS, A), vanishing_point(KS, A), A


def test_horizon_pixels_have_zero_n_dot_r() -> None:
    line, _, A = _horizon_vp()
    for K, l, Ai in zip(KS, line, A):
        n = Ai[:, 1]
        for u in (0.0, 640.0, 1241.0):
            v = -(l[0] * u + l[2]) / l[1]
            r = np.linalg.solve(K, [u, v, 1.0])
            assert abs(n @ r) < 1e-12
        assert abs(np.hypot(l[0], l[1]) - 1) < 1e-12


def test_positive_side_sees_the_ground() -> None:
    line, _, _ = _horizon_vp()
    for K, (p, r), l in zip(KS, POSES, line):
        uv = np.stack([RNG.uniform(0, 1280, 100), RNG.uniform(0, 400, 100)], 1)
        hits = np.isfinite(ray_cast_depth(K, rot_x(p) @ rot_z(r), 1.65, uv))
        side = uv @ l[:2] + l[2]
        assert np.array_equal(side > 0, hits)


def test_vp_is_the_image_of_the_forward_direction_and_lies_on_horizon() -> None:
    line, vp, _ = _horizon_vp()
    for K, (p, r), l, q in zip(KS, POSES, line, vp):
        far = rot_x(p) @ rot_z(r) @ np.array([0.0, 0.0, 1e9])  # a point far ahead in P0
        x = K @ far
        np.testing.assert_allclose(q, x[:2] / x[2], rtol=0, atol=1e-6)
        assert abs(l @ [q[0], q[1], 1.0]) < 1e-9


def test_zero_roll_hand_worked() -> None:
    fx, fy, cx, cy = 720.0, 710.0, 610.0, 173.0
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    p = np.radians(4.0)
    l = horizon_line(K, pose_to_rotation(np.array(p), np.array(0.0)))
    # horizontal line v = c_y - f_y tan(p), ground below (l1 > 0)
    np.testing.assert_allclose(l, [0.0, 1.0, -(cy - fy * np.tan(p))], atol=1e-12)
    vp = vanishing_point(K, pose_to_rotation(np.array(p), np.array(0.0)))
    np.testing.assert_allclose(vp, [cx, cy - fy * np.tan(p)], atol=1e-12)


def test_slope_hand_worked() -> None:
    fx, fy = 700.0, 650.0
    K = np.array([[fx, 0, 600], [0, fy, 180], [0, 0, 1.0]])
    for p, r in POSES:
        l = horizon_line(K, pose_to_rotation(np.array(p), np.array(r)))
        slope = -l[0] / l[1]  # dv/du
        assert abs(slope - fy * np.tan(r) / (fx * np.cos(p))) < 1e-12


def test_round_trip_pose_from_horizon_and_vp() -> None:
    line, vp, A = _horizon_vp()
    for fn in (lambda: pose_from_horizon_vp(line, vp, KS), lambda: pose_from_horizon(line, KS)):
        pitch, roll, A2 = fn()
        np.testing.assert_allclose(pitch, POSES[:, 0], atol=1e-12)
        np.testing.assert_allclose(roll, POSES[:, 1], atol=1e-12)
        np.testing.assert_allclose(A2, A, atol=1e-12)
    # line scale does not matter
    pitch, roll, _ = pose_from_horizon_vp(7.0 * line, vp, KS)
    np.testing.assert_allclose(roll, POSES[:, 1], atol=1e-12)


def test_inconsistent_inputs_keep_vp_elevation_and_horizon_slope() -> None:
    line, vp, _ = _horizon_vp()
    vp_moved = vp + RNG.normal(0, 5, vp.shape)  # vp no longer on the horizon
    line_moved = line.copy()
    line_moved[:, 2] += RNG.normal(0, 10, N)  # horizon shifted (same slope)
    pitch, roll, A = pose_from_horizon_vp(line_moved, vp_moved, KS)
    l2 = horizon_line(KS, A)
    vp2 = vanishing_point(KS, A)
    # the result is self-consistent: its vp is on its horizon
    on_line = np.einsum('ij,ij->i', l2, np.concatenate([vp2, np.ones((N, 1))], 1))
    np.testing.assert_allclose(on_line, 0, atol=1e-9)
    # the horizon keeps the given slope
    np.testing.assert_allclose(-l2[:, 0] / l2[:, 1], -line[:, 0] / line[:, 1], atol=1e-12)
    # the vp keeps the given elevation: the vp ray's y/z (for zero skew: its row)
    f_in = np.linalg.solve(KS, np.concatenate([vp_moved, np.ones((N, 1))], 1)[..., None])[..., 0]
    f_out = np.linalg.solve(KS, np.concatenate([vp2, np.ones((N, 1))], 1)[..., None])[..., 0]
    np.testing.assert_allclose(f_in[:, 1] / f_in[:, 2], f_out[:, 1] / f_out[:, 2], atol=1e-12)
    np.testing.assert_allclose(pitch, np.arctan2(-f_in[:, 1], f_in[:, 2]), atol=1e-12)


def test_params_round_trip_and_meaning() -> None:
    line, _, _ = _horizon_vp()
    W = 1242
    params = horizon_to_params(line, W)
    np.testing.assert_allclose(params[:, 0], -line[:, 2] / line[:, 1], atol=1e-9)  # v at u = 0
    np.testing.assert_allclose(
        line[:, 0] * (W - 1) + line[:, 1] * params[:, 1] + line[:, 2], 0, atol=1e-9
    )  # (W - 1, v_right) on the line
    np.testing.assert_allclose(params_to_horizon(params, W), line, atol=1e-12)


def test_params_swap_under_flip() -> None:
    W = 1242
    for K, (p, r) in zip(KS[:5], POSES[:5]):
        A = pose_to_rotation(np.array(p), np.array(r))
        Af = pose_to_rotation(np.array(p), np.array(-r))  # flip mirrors the scene: roll -> -roll
        before = horizon_to_params(horizon_line(K, A), W)
        after = horizon_to_params(horizon_line(flip_intrinsics(K, W), Af), W)
        np.testing.assert_allclose(after, before[::-1], atol=1e-9)


def test_torch_batched_float32() -> None:
    K = torch.tensor(KS[:4], dtype=torch.float32)
    A = pose_to_rotation(torch.tensor(POSES[:4, 0]).float(), torch.tensor(POSES[:4, 1]).float())
    l = horizon_line(K, A)
    assert l.shape == (4, 3) and l.dtype == torch.float32
    assert vanishing_point(K, A).shape == (4, 2)
    # one K for a batch of poses broadcasts
    assert horizon_line(K[0], A).shape == (4, 3)
    p, r, A2 = pose_from_horizon_vp(l, vanishing_point(K, A), K)
    torch.testing.assert_close(A2, A, atol=1e-5, rtol=0)
    n = ground_normal(p, r)
    assert n.shape == (4, 3)


def test_bad_shapes_raise() -> None:
    with pytest.raises(ValueError, match='K'):
        horizon_line(torch.eye(2), torch.eye(3))
    with pytest.raises(ValueError, match='horizon'):
        pose_from_horizon_vp(torch.zeros(2), torch.zeros(2), torch.eye(3))
    with pytest.raises(ValueError, match='params'):
        params_to_horizon(torch.zeros(3), 100)
