"""Ground-pose labels: synthetic scans with known planes, hand-built objects, and the real
kitti_mini scans against KITTI's third-party planes files."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from data_helpers import EMBEDDED, KITTI_MINI, requires_kitti_mini

from mogde_plugin.datasets.ground_pose_labels import (
    NOMINAL_HEIGHT,
    LidarGroundConfig,
    PoseLimits,
    estimate_ground_pose,
    fit_lidar_ground,
    ground_candidates,
    lidar_to_rect,
    plane_to_ground_pose,
    range_weights,
)
from mogde_plugin.datasets.kitti_io import read_calib_file, read_plane_file, read_velodyne

CALIB = EMBEDDED / 'training' / 'calib' / '000038.txt'


def _lidar2cam(calib: dict) -> np.ndarray:
    rect = np.eye(4)
    rect[:3, :3] = calib['R0_rect']
    velo = np.eye(4)
    velo[:3] = calib['Tr_velo_to_cam']
    return rect @ velo


def _to_velodyne(rect_pts: np.ndarray, calib: dict) -> np.ndarray:
    """Rectified-camera points -> a float32 ``(N, 4)`` Velodyne scan (reflectance 0)."""
    velo = np.c_[rect_pts, np.ones(len(rect_pts))] @ np.linalg.inv(_lidar2cam(calib)).T
    return np.c_[velo[:, :3], np.zeros(len(rect_pts))].astype(np.float32)


def _angle_deg(p: np.ndarray, q: np.ndarray) -> float:
    u, v = p[:3] / np.linalg.norm(p[:3]), q[:3] / np.linalg.norm(q[:3])
    return math.degrees(math.acos(min(1.0, abs(float(u @ v)))))


def test_lidar_to_rect_by_hand() -> None:
    calib = read_calib_file(CALIB)
    pts = np.array([[10.0, 2.0, -1.5, 0.3], [5.0, -3.0, 0.2, 0.9]], dtype=np.float32)
    want = []
    for x, y, z, _ in pts.astype(np.float64):
        cam = calib['Tr_velo_to_cam'] @ np.array([x, y, z, 1.0])  # (3,)
        want.append(calib['R0_rect'] @ cam)
    np.testing.assert_allclose(lidar_to_rect(pts, calib), want, atol=1e-12)


def test_candidate_region_and_range_weights() -> None:
    cfg = LidarGroundConfig(z_min=0.0, z_max=40.0, x_max=20.0, y_min=1.0)
    pts = np.array(
        [
            [0.0, 1.6, 10.0],  # ground ahead: in
            [0.0, 1.6, -5.0],  # behind the camera
            [0.0, 1.6, 40.5],  # too far
            [20.5, 1.6, 10.0],  # too far to the side
            [0.0, 0.5, 10.0],  # car body, 0.5 m below the camera
            [-20.0, 1.0, 40.0],  # on the boundaries: in
        ]
    )
    np.testing.assert_array_equal(ground_candidates(pts, cfg), [1, 0, 0, 0, 0, 1])
    # r = hypot(6, 8) = 10 -> 1 / (1 + 1) at r0 = 10; r = 0 -> 1; r = 20 -> 1 / 5
    w = range_weights(np.array([[6.0, 1.6, 8.0], [0.0, 1.6, 0.0], [0.0, 1.6, 20.0]]), 10.0)
    np.testing.assert_allclose(w, [0.5, 1.0, 0.2])
    with pytest.raises(ValueError, match='weight_range'):
        range_weights(pts, 0.0)


def _road_with_kerb(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A road plane (pitch 1 deg, roll -1.5 deg, 1.6 m below), a pavement 12 cm above it for
    x > 4 m, and clutter above the ground. Returns (rect points, road plane, KITTI sign)."""
    p, r = math.radians(1.0), math.radians(-1.5)
    n_down = np.array([-math.sin(r), math.cos(r) * math.cos(p), math.cos(r) * math.sin(p)])
    road = np.r_[-n_down, 1.6]

    def on_plane(x: np.ndarray, z: np.ndarray, lift: float) -> np.ndarray:
        y = (road[3] + road[0] * x + road[2] * z) / -road[1] - lift  # lift: metres up
        return np.stack([x, y, z], axis=1)

    ground = on_plane(rng.uniform(-8, 4, 6000), rng.uniform(2, 40, 6000), 0.0)
    kerb = on_plane(rng.uniform(4, 12, 4000), rng.uniform(2, 40, 4000), 0.12)
    clutter = rng.uniform([-15, 1.0, 2], [15, 1.3, 40], (1500, 3))
    return np.concatenate([ground, kerb, clutter]), road


def test_robust_fit_ignores_a_pavement_that_pulls_least_squares() -> None:
    calib = read_calib_file(CALIB)
    rect, road = _road_with_kerb(np.random.default_rng(0))
    scan = _to_velodyne(rect, calib)
    robust = fit_lidar_ground(scan, calib, LidarGroundConfig(threshold=0.15))
    # the float32 scan rounds positions to about 1e-6 m
    assert _angle_deg(robust.plane, road) < 0.01
    assert abs(robust.plane[3] - road[3]) < 1e-3
    # inliers: exactly the candidates within the threshold of the returned plane
    d = np.abs(robust.points_rect @ robust.plane[:3] + robust.plane[3])
    np.testing.assert_array_equal(robust.inliers, robust.candidates & (d < 0.15))
    # without the robust stage the 0.15 m band takes in the pavement and tilts the plane
    plain = fit_lidar_ground(scan, calib, LidarGroundConfig(threshold=0.15, robust_scale=None))
    assert _angle_deg(plain.plane, road) > 0.2
    # deterministic: the same scan gives the same plane, bit for bit
    again = fit_lidar_ground(scan, calib, LidarGroundConfig(threshold=0.15))
    np.testing.assert_array_equal(robust.plane, again.plane)


def test_plane_to_ground_pose_by_hand() -> None:
    # ground rising 1 m over 100 m ahead: y = 1.5 - 0.01 z, i.e. -y - 0.01 z + 1.5 = 0
    pose = plane_to_ground_pose([0.0, 2.0, 0.02, -3.0], 'lidar')  # any sign / scale
    norm = math.sqrt(1.0001)
    assert pose['plane'] == pytest.approx([0.0, -1 / norm, -0.01 / norm, 1.5 / norm])
    assert pose['height'] == pytest.approx(1.5 / norm)
    # n (down) = (0, 1, 0.01) / norm: pitch = atan2(n_z, n_y) = atan(0.01), roll 0
    assert pose['pitch'] == pytest.approx(math.degrees(math.atan(0.01)))
    assert pose['roll'] == 0.0 and pose['source'] == 'lidar'


def _tilted_objects(roll_deg: float) -> list[dict]:
    """Three objects on a plane rolled by roll_deg, 1.65 m below the camera."""
    r = math.radians(roll_deg)
    out = []
    for x, z in [(-6.0, 10.0), (5.0, 15.0), (0.0, 30.0)]:
        y = (1.65 + math.sin(r) * x) / math.cos(r)  # n . X = EL, n = (-sin r, cos r, 0)
        out.append(dict(type='Car', location=np.array([x, y, z])))
    return out


def test_sources_limits_and_fallbacks(caplog: pytest.LogCaptureFixture) -> None:
    calib = read_calib_file(CALIB)
    good = estimate_ground_pose(_tilted_objects(3.0))
    assert good['source'] == 'objects' and good['roll'] == pytest.approx(3.0)
    assert good['height'] == pytest.approx(1.65)
    with caplog.at_level(logging.WARNING):
        steep = estimate_ground_pose(_tilted_objects(14.0), frame='X1')
    assert steep == dict(
        pitch=0.0, roll=0.0, height=NOMINAL_HEIGHT, plane=[0.0, -1.0, 0.0, 1.65], source='nominal'
    )
    assert 'X1' in caplog.text and '|roll| = 14.00 > 10.0 deg' in caplog.text
    # a LiDAR "ground" 2.9 m below the camera (above the limit) falls back to the objects plane
    rng = np.random.default_rng(0)
    rect = np.stack([rng.uniform(-10, 10, 3000), np.full(3000, 2.9), rng.uniform(2, 35, 3000)], 1)
    pts = _to_velodyne(rect, calib)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        pose = estimate_ground_pose(_tilted_objects(3.0), calib, pts, frame='X2')
    assert pose['source'] == 'objects' and 'height 2.900 m outside 1.0-2.5 m' in caplog.text
    relaxed = estimate_ground_pose(None, calib, pts, limits=PoseLimits(max_height=3.0))
    assert relaxed['source'] == 'lidar' and relaxed['height'] == pytest.approx(2.9, abs=1e-4)
    few = estimate_ground_pose(None, calib, pts[:50])  # 50 < min_inliers candidates
    assert few['source'] == 'nominal'
    with pytest.raises(ValueError, match='without calib'):
        estimate_ground_pose(None, None, pts)


@requires_kitti_mini('the LiDAR scans and planes files of its 11 frames 000000-000009, 000217')
def test_real_scans_against_planes_files() -> None:
    """The default settings on the 11 kitti_mini scans with planes files: the goal of
    docs/pose_labels.md (median under 0.5 deg, worst under 1 deg; heights within 10 cm)."""
    train = KITTI_MINI / 'training'
    frames = sorted(p.stem for p in (train / 'planes').glob('*.txt'))
    assert len(frames) == 11
    angles, dh = [], []
    for frame in frames:
        calib = read_calib_file(train / 'calib' / f'{frame}.txt')
        plane = fit_lidar_ground(read_velodyne(train / 'velodyne' / f'{frame}.bin'), calib).plane
        ref = read_plane_file(train / 'planes' / f'{frame}.txt')
        ref = ref / np.linalg.norm(ref[:3])
        angles.append(_angle_deg(plane, ref))
        dh.append(abs(plane[3] - ref[3]))
    assert np.median(angles) < 0.5 and max(angles) < 1.0
    assert max(dh) < 0.10
