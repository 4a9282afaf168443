"""Pose <-> rotation <-> normal <-> plane, against hand-built rotations and real KITTI planes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from data_helpers import KITTI_MINI

from mogde_plugin.geometry import (
    ground_normal,
    normal_to_pose,
    plane_to_pose,
    pose_to_plane,
    pose_to_rotation,
    rotation_to_pose,
)

from ._refs import rot_x, rot_y, rot_z

#: The fourth line of the first four planes files of kitti_mini (KITTI's third-party ground
#: planes, ``a b c d`` with ``a x + b y + c z + d = 0`` in the camera frame), typed in: the
#: embedded frames have no planes files. With kitti_mini present the test checks these are
#: the files' values.
PLANES = {
    '000000.txt': '-7.051729e-03 -9.997791e-01 -1.980151e-02 1.680367e+00',
    '000001.txt': '-1.851372e-02 -9.998285e-01 -5.362325e-04 1.678761e+00',
    '000002.txt': '-8.587473e-03 -9.995657e-01 2.818883e-02 1.519515e+00',
    '000003.txt': '-4.009626e-02 -9.986394e-01 3.334112e-02 1.473070e+00',
}
RNG = np.random.default_rng(0)
POSES = RNG.uniform(-np.radians(10), np.radians(10), size=(20, 2))


def test_rotation_is_rx_times_rz() -> None:
    for p, r in POSES:
        A = pose_to_rotation(torch.tensor(p, dtype=torch.float64), torch.tensor(r)).numpy()
        np.testing.assert_allclose(A, rot_x(p) @ rot_z(r), atol=1e-15)


def test_batched_shapes_and_dtypes() -> None:
    p = torch.zeros(4, 5, dtype=torch.float32)
    A = pose_to_rotation(p, 0.1)
    assert A.shape == (4, 5, 3, 3) and A.dtype == torch.float32
    assert ground_normal(p, p).shape == (4, 5, 3)
    pitch, roll = rotation_to_pose(A)
    assert pitch.shape == (4, 5)


def test_sign_conventions_hand_worked() -> None:
    # pitch > 0: camera looks down -> a point straight ahead in P0 (on the horizon) appears
    # above the image centre (negative y in the camera frame).
    A = pose_to_rotation(np.radians(5.0), 0.0)
    ahead = A @ np.array([0.0, 0.0, 10.0])
    assert ahead[1] < 0
    # roll > 0 -> n_x < 0
    n = ground_normal(0.0, np.radians(3.0))
    assert n[0] < 0 and n[1] > 0
    # explicit values
    p, r = 0.1, -0.05
    np.testing.assert_allclose(
        ground_normal(np.array(p), np.array(r)),
        [-np.sin(r), np.cos(r) * np.cos(p), np.cos(r) * np.sin(p)],
        atol=1e-15,
    )


def test_normal_is_A_ey_and_round_trip() -> None:
    p, r = torch.from_numpy(POSES[:, 0]), torch.from_numpy(POSES[:, 1])
    A = pose_to_rotation(p, r)
    n = ground_normal(p, r)
    torch.testing.assert_close(n, A[..., :, 1], rtol=0, atol=1e-15)
    p2, r2 = normal_to_pose(3.7 * n)  # any length
    torch.testing.assert_close(p2, p, rtol=0, atol=1e-12)
    torch.testing.assert_close(r2, r, rtol=0, atol=1e-12)


def test_rotation_to_pose_ignores_yaw_about_the_normal() -> None:
    for (p, r), yaw in zip(POSES, RNG.uniform(-np.pi, np.pi, len(POSES))):
        A = rot_x(p) @ rot_z(r) @ rot_y(yaw)  # extra yaw about the ground normal e_y
        p2, r2 = rotation_to_pose(A)
        assert abs(p2 - p) < 1e-12 and abs(r2 - r) < 1e-12


def test_plane_conversions_round_trip_and_sign() -> None:
    p, r = torch.from_numpy(POSES[:, 0]), torch.from_numpy(POSES[:, 1])
    h = torch.linspace(1.2, 2.0, len(POSES), dtype=torch.float64)
    plane = pose_to_plane(p, r, h)
    assert (plane[:, 1] < 0).all() and (plane[:, 3] > 0).all()
    torch.testing.assert_close(plane[:, :3].norm(dim=-1), torch.ones_like(h))
    for sign in (1.0, -2.5):  # either sign and any scale
        p2, r2, h2 = plane_to_pose(sign * plane)
        torch.testing.assert_close(p2, p, rtol=0, atol=1e-12)
        torch.testing.assert_close(r2, r, rtol=0, atol=1e-12)
        torch.testing.assert_close(h2, h, rtol=0, atol=1e-12)


def test_plane_points_are_at_height_along_normal() -> None:
    # A point X0 = (x, h, z) on the ground in P0 maps to A X0 on the camera-frame plane.
    for (p, r), h in zip(POSES, RNG.uniform(1, 2, len(POSES))):
        A = rot_x(p) @ rot_z(r)
        X = A @ np.array([RNG.uniform(-5, 5), h, RNG.uniform(5, 50)])
        a, b, c, d = pose_to_plane(np.array(p), np.array(r), np.array(h))
        assert abs(a * X[0] + b * X[1] + c * X[2] + d) < 1e-12


@pytest.mark.parametrize('name', sorted(PLANES))
def test_real_kitti_planes_files(name: str) -> None:
    vals = np.array([float(v) for v in PLANES[name].split()])
    if KITTI_MINI is not None:
        path = KITTI_MINI / 'training' / 'planes' / name
        np.testing.assert_array_equal(
            [float(v) for v in path.read_text().split('\n')[3].split()], vals
        )
    pitch, roll, h = plane_to_pose(vals)
    # KITTI's planes: camera ~1.65-1.75 m above the road, a few degrees at most.
    assert 1.4 < h < 1.9
    assert abs(np.degrees(pitch)) < 5 and abs(np.degrees(roll)) < 5
    # the camera's distance to the plane (point-plane distance of the origin) is |d| / |(a,b,c)|
    assert abs(h - abs(vals[3]) / np.linalg.norm(vals[:3])) < 1e-12
    # and the recovered normal is the normalised -(a, b, c)
    np.testing.assert_allclose(
        ground_normal(pitch, roll), -vals[:3] / np.linalg.norm(vals[:3]), atol=1e-12
    )


def test_bad_shapes_raise() -> None:
    with pytest.raises(ValueError, match='normal'):
        normal_to_pose(torch.zeros(4))
    with pytest.raises(ValueError, match='plane'):
        plane_to_pose(torch.zeros(3))
    with pytest.raises(ValueError, match='3, 3'):
        rotation_to_pose(torch.zeros(2, 3))
