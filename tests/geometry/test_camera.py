"""Camera under augmentation: warp-then-compute equals compute-then-warp, checked against
cv2 / mmcv image operations and explicit 3D constructions."""

from __future__ import annotations

import cv2
import mmcv
import numpy as np
import pytest
import torch

from mogde_plugin.geometry import (
    MIRROR_X,
    affine_intrinsics,
    crop_intrinsics,
    flip_intrinsics,
    ground_depth_at,
    ground_depth_map,
    ground_normal,
    horizon_line,
    pose_to_rotation,
    project_points,
    rotate_ground_pose,
    rotate_points,
    rotate_yaw,
    rotation_from_pose_delta,
    rotation_homography,
    rotation_to_pose,
    scale_intrinsics,
)

from ._refs import random_K, ray_cast_depth, rot_x, rot_y, rot_z

RNG = np.random.default_rng(3)
M = np.array(MIRROR_X)


def _points(n: int = 50) -> np.ndarray:
    return np.stack([RNG.uniform(-10, 10, n), RNG.uniform(-1, 2.5, n), RNG.uniform(4, 60, n)], 1)


def _ramp_maps(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    return u, v


@pytest.mark.parametrize('sx, sy', [(0.5, 0.5), (0.625, 0.75), (2.0, 1.5)])
def test_scale_intrinsics_matches_cv2_resize(sx: float, sy: float) -> None:
    # Resize an image whose pixel values are their own (u, v) coordinates with cv2 (bilinear is
    # exact on a linear ramp): the value at new pixel p' is the original coordinate it samples.
    h, w = 96, 160
    u, v = _ramp_maps(h, w)
    W2, H2 = round(w * sx), round(h * sy)
    u2 = cv2.resize(u, (W2, H2), interpolation=cv2.INTER_LINEAR)
    v2 = cv2.resize(v, (W2, H2), interpolation=cv2.INTER_LINEAR)
    K = random_K(RNG, skew=False)
    K2 = scale_intrinsics(K, sx, sy)
    # a 3D point that projects to new pixel (j, i) must project to (u2, v2)[i, j] originally
    for i, j in [(5, 7), (20, 30), (H2 - 10, W2 - 12)]:
        X = np.linalg.solve(K2, [j, i, 1.0]) * 13.0
        uv, _ = project_points(K, X[None])
        np.testing.assert_allclose(uv[0], [u2[i, j], v2[i, j]], atol=1e-3)
    # half_pixel=False is plain scaling (mmdet3d's Resize3D)
    np.testing.assert_allclose(
        scale_intrinsics(K, sx, sy, half_pixel=False), np.diag([sx, sy, 1.0]) @ K, atol=1e-12
    )


def test_crop_intrinsics_matches_array_slicing() -> None:
    K = random_K(RNG)
    X = _points()
    uv, _ = project_points(K, X)
    x0, y0 = 37, -12  # negative = padding
    uv2, _ = project_points(crop_intrinsics(K, x0, y0), X)
    np.testing.assert_allclose(uv2, uv - [x0, y0], atol=1e-9)
    # with a real image: a lit pixel moves where slicing puts it
    img = np.zeros((100, 200), np.uint8)
    img[60, 150] = 255
    crop = img[20:, 30:]
    i, j = np.argwhere(crop == 255)[0]
    Xp = np.linalg.solve(K, [150, 60, 1.0]) * 9.0
    np.testing.assert_allclose(project_points(crop_intrinsics(K, 30, 20), Xp[None])[0][0], [j, i])


def _smoke_affine(center: np.ndarray, size: np.ndarray, out: tuple[int, int]) -> np.ndarray:
    # SMOKE / CenterNet style: map centre and two edge points of the source box to the output.
    src = np.float32([center, center + [0, -size[1] / 2], center + [-size[0] / 2, -size[1] / 2]])
    dst = np.float32([[out[0] / 2, out[1] / 2], [out[0] / 2, 0], [0, 0]])
    return cv2.getAffineTransform(src, dst)


def test_affine_intrinsics_matches_cv2_warp_affine() -> None:
    K = random_K(RNG, skew=False)
    h, w = 120, 200
    T = _smoke_affine(np.array([w / 2, h / 2]), np.array([w * 1.1, h * 1.1]), (160, 96))
    u, v = _ramp_maps(h, w)
    u2 = cv2.warpAffine(u, T, (160, 96), flags=cv2.INTER_LINEAR)
    v2 = cv2.warpAffine(v, T, (160, 96), flags=cv2.INTER_LINEAR)
    for K2 in (affine_intrinsics(K, T), affine_intrinsics(K, np.vstack([T, [0, 0, 1]]))):
        for i, j in [(10, 10), (50, 80), (80, 150)]:
            X = np.linalg.solve(K2, [j, i, 1.0]) * 21.0
            np.testing.assert_allclose(
                project_points(K, X[None])[0][0], [u2[i, j], v2[i, j]], atol=2e-3
            )


def test_ground_depth_is_invariant_under_image_warps() -> None:
    # The warped camera sees the same scene: its depth at T p equals the original depth at p.
    K = random_K(RNG)
    n = ground_normal(np.array(0.04), np.array(-0.03))
    uv = np.stack([RNG.uniform(0, 1200, 100), RNG.uniform(150, 370, 100)], 1)
    z = ground_depth_at(K, n, np.array(1.7), uv)
    T_rot = np.array([[0.9, 0.1, 5.0], [-0.1, 0.9, 3.0], [0.0, 0.0, 1.0]])  # general affine
    warps = [
        (scale_intrinsics(K, 0.5, 0.4), np.array([[0.5, 0, -0.25], [0, 0.4, -0.3], [0, 0, 1]])),
        (crop_intrinsics(K, 20, -7), np.array([[1.0, 0, -20], [0, 1, 7], [0, 0, 1]])),
        (affine_intrinsics(K, T_rot), T_rot),
    ]
    for K2, T in warps:
        uv2 = (uv @ T[:2, :2].T) + T[:2, 2]
        np.testing.assert_allclose(ground_depth_at(K2, n, np.array(1.7), uv2), z, rtol=1e-9)


def test_flip_matches_mmcv_imflip_and_mirrors_the_scene() -> None:
    K = random_K(RNG)
    W, H = 320, 200
    Kf = flip_intrinsics(K, W)
    assert Kf[0, 0] > 0 and abs(Kf[0, 2] - (W - 1 - K[0, 2])) < 1e-12
    img = np.zeros((H, W), np.uint8)
    for u, v in [(10, 20), (200, 150), (319, 0)]:
        img[:] = 0
        img[v, u] = 255
        i, j = np.argwhere(mmcv.imflip(img) == 255)[0]
        X = np.linalg.solve(K, [u, v, 1.0]) * 17.0
        # the flipped image of the mirrored scene through Kf
        np.testing.assert_allclose(project_points(Kf, (M @ X)[None])[0][0], [j, i], atol=1e-9)


def test_flip_ground_depth_map_and_roll_sign() -> None:
    K = random_K(RNG)
    p, r = 0.03, 0.05
    A = pose_to_rotation(np.array(p), np.array(r))
    h, w = 40, 64
    d, _ = ground_depth_map(K[None], A[None, :, 1], np.array([1.6]), (h, w))
    Af = M @ A @ M  # mirrored scene
    p2, r2 = rotation_to_pose(Af)
    assert abs(p2 - p) < 1e-12 and abs(r2 + r) < 1e-12  # roll flips sign
    df, _ = ground_depth_map(flip_intrinsics(K, w)[None], Af[None, :, 1], np.array([1.6]), (h, w))
    np.testing.assert_allclose(df, mmcv.imflip(d[0, 0])[None, None], rtol=1e-9)


def test_rotation_homography_maps_old_pixels_to_new() -> None:
    K = random_K(RNG)
    R = rotation_from_pose_delta(np.array(0.05), np.array(-0.04)) @ rot_y(0.03)
    X = _points()
    uv, _ = project_points(K, X)
    uv_after, _ = project_points(K, rotate_points(X, R))
    H = rotation_homography(K, R)
    ph = np.concatenate([uv, np.ones((len(uv), 1))], 1) @ H.T
    np.testing.assert_allclose(ph[:, :2] / ph[:, 2:], uv_after, atol=1e-8)


def test_rotation_homography_direction_with_cv2_warp_perspective() -> None:
    K = np.array([[300.0, 0, 160], [0, 300, 100], [0, 0, 1]])
    R = rotation_from_pose_delta(np.array(np.radians(4.0)), np.array(np.radians(3.0)))
    H = rotation_homography(K, R)
    img = np.zeros((200, 320), np.uint8)
    img[120, 200] = 255
    out = cv2.warpPerspective(img, H, (320, 200), flags=cv2.INTER_NEAREST)
    i, j = np.argwhere(out == 255).mean(0)
    p = H @ [200, 120, 1.0]
    assert abs(j - p[0] / p[2]) <= 1 and abs(i - p[1] / p[2]) <= 1
    assert abs(p[1] / p[2] - 120) > 10  # a wrong direction would be far off


def test_rotated_camera_sees_the_same_ground() -> None:
    # Ground point seen at p by the original camera, then the camera rotates by R: the new
    # camera (normal R n, same K) sees it at H p with depth (R X)_z.
    for _ in range(5):
        K = random_K(RNG)
        p, r = RNG.uniform(-0.1, 0.1, 2)
        A = rot_x(p) @ rot_z(r)
        R = (
            rot_x(RNG.uniform(-0.1, 0.1))
            @ rot_z(RNG.uniform(-0.1, 0.1))
            @ rot_y(RNG.uniform(-0.3, 0.3))
        )
        uv = np.stack([RNG.uniform(0, 1200, 40), RNG.uniform(250, 400, 40)], 1)
        z = ray_cast_depth(K, A, 1.6, uv)
        m = np.isfinite(z)
        X = z[m, None] * np.linalg.solve(K, np.concatenate([uv[m], np.ones((m.sum(), 1))], 1).T).T
        Xr = rotate_points(X, R)
        A2 = rotate_ground_pose(A, R)
        np.testing.assert_allclose(A2, R @ A, atol=1e-15)
        H = rotation_homography(K, R)
        ph = np.concatenate([uv[m], np.ones((m.sum(), 1))], 1) @ H.T
        uv2 = ph[:, :2] / ph[:, 2:]
        z2 = ground_depth_at(K, A2[:, 1], np.array(1.6), uv2)
        np.testing.assert_allclose(z2, Xr[:, 2], rtol=1e-9)
        # and the new horizon is the warped old horizon: l' ~ H^-T l
        l_new = horizon_line(K, A2)
        l_warp = np.linalg.solve(H.T, horizon_line(K, A))
        l_warp /= np.hypot(*l_warp[:2])
        np.testing.assert_allclose(l_new, l_warp, atol=1e-9)


def test_rotation_from_pose_delta() -> None:
    dp, dr = 0.03, -0.02
    np.testing.assert_allclose(
        rotation_from_pose_delta(np.array(dp), np.array(dr)), rot_x(dp) @ rot_z(dr), atol=1e-15
    )
    p, r = 0.05, 0.04
    R = rotation_from_pose_delta(np.array(dp), np.array(dr), np.array(p), np.array(r))
    p2, r2 = rotation_to_pose(R @ rot_x(p) @ rot_z(r))
    assert abs(p2 - p - dp) < 1e-12 and abs(r2 - r - dr) < 1e-12
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    with pytest.raises(ValueError, match='both'):
        rotation_from_pose_delta(0.1, 0.1, pitch=0.0)


def test_rotate_yaw_against_box_corners() -> None:
    ry = RNG.uniform(-np.pi, np.pi, 20)
    # about the camera y axis: exact addition
    a = 0.4
    out = rotate_yaw(ry, rot_y(a))
    np.testing.assert_allclose(np.angle(np.exp(1j * (out - ry - a))), 0, atol=1e-12)
    # a general rotation: the heading from the rotated box's front and back face centres,
    # projected onto the camera x-z plane
    R = rot_x(0.08) @ rot_z(-0.05) @ rot_y(0.2)
    out = rotate_yaw(ry, R)
    for k, t in enumerate(ry):
        l = 4.0
        front = rot_y(t) @ [l / 2, 0, 0]  # KITTI box: length along the local x axis
        back = rot_y(t) @ [-l / 2, 0, 0]
        h = R @ front - R @ back
        assert abs(np.angle(np.exp(1j * (out[k] - np.arctan2(-h[2], h[0]))))) < 1e-12
    assert out.shape == ry.shape


def test_project_points_hand_worked_and_batched() -> None:
    K = np.array([[700.0, 0, 600], [0, 710, 180], [0, 0, 1]])
    uv, z = project_points(K, np.array([[1.0, 2.0, 10.0]]))
    np.testing.assert_allclose(uv, [[670.0, 322.0]])
    np.testing.assert_allclose(z, [10.0])
    Kt = torch.tensor(K).float().expand(4, 3, 3)
    uv, z = project_points(Kt, torch.rand(4, 7, 3) + 1)
    assert uv.shape == (4, 7, 2) and z.shape == (4, 7)


def test_bad_shapes_raise() -> None:
    with pytest.raises(ValueError, match='T'):
        affine_intrinsics(torch.eye(3), torch.eye(4))
    with pytest.raises(ValueError, match='K'):
        flip_intrinsics(torch.eye(2), 10)
