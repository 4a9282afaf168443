"""Plane comparison and leave-one-out helpers: hand-worked matrices and planes, synthetic scans
with known planes, and the real kitti_mini scans."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from data_helpers import EMBEDDED, KITTI_MINI, requires_kitti_mini

from mogde_plugin.analysis.ground_planes import (
    LidarPlaneFrame,
    compare_planes,
    config_grid,
    format_comparison,
    format_loo_table,
    leave_one_out,
    leave_one_out_report,
    load_lidar_plane_frames,
    normal_angle_deg,
    plane_difference,
    score_configs,
    summarise_pairs,
)
from mogde_plugin.datasets.ground_pose_labels import LidarGroundConfig
from mogde_plugin.datasets.kitti_io import read_calib_file

REPO = Path(__file__).resolve().parents[2]


def test_normal_angle_and_height_difference_by_hand() -> None:
    flat = [0.0, -1.0, 0.0, 1.65]
    t = math.radians(2.0)
    tilted = [0.0, -math.cos(t), math.sin(t), 1.60]
    assert normal_angle_deg(flat, tilted) == pytest.approx(2.0)
    assert normal_angle_deg([0, 2.0, 0, -3.3], flat) == 0.0  # sign and scale do not matter
    diff = plane_difference(tilted, [0.0, 3.0, 0.0, -4.95])  # = flat, other sign and scale
    assert diff['angle_deg'] == pytest.approx(2.0)
    assert diff['dheight_cm'] == pytest.approx(-5.0)


def test_leave_one_out_hand_worked() -> None:
    angles = np.array(
        [
            [0.1, 0.1, 5.0],  # g0: great on frames 0, 1; bad on 2
            [1.0, 1.0, 1.0],  # g1: mediocre everywhere
            [0.2, 3.0, 0.2],  # g2: bad on 1
        ]
    )
    # held out 0: means on (1, 2) are 2.55, 1.0, 1.6 -> g1; held out 1: on (0, 2) 2.55, 1.0,
    # 0.2 -> g2; held out 2: on (0, 1) 0.1, 1.0, 1.6 -> g0
    np.testing.assert_array_equal(leave_one_out(angles, 'mean'), [1, 2, 0])
    # max: held out 0: 5, 1, 3 -> g1; 1: 5, 1, 0.2 -> g2; 2: 0.1, 1, 3 -> g0
    np.testing.assert_array_equal(leave_one_out(angles, 'max'), [1, 2, 0])
    # ties go to the lowest index
    np.testing.assert_array_equal(leave_one_out(np.ones((3, 4))), [0, 0, 0, 0])
    with pytest.raises(ValueError, match='F >= 2'):
        leave_one_out(np.ones((3, 1)))
    with pytest.raises(ValueError, match='criterion'):
        leave_one_out(angles, 'mode')


def test_config_grid_product_order() -> None:
    grid = config_grid(x_max=(8.0, 20.0), robust_scale=(None, 0.05))
    assert [(c.x_max, c.robust_scale) for c in grid] == [
        (8.0, None),
        (8.0, 0.05),
        (20.0, None),
        (20.0, 0.05),
    ]
    assert all(c.z_max == LidarGroundConfig().z_max for c in grid)
    with pytest.raises(ValueError, match='unknown'):
        config_grid(xmax=(1,))
    with pytest.raises(ValueError, match='no values'):
        config_grid(x_max=())


def test_summarise_pairs_by_hand() -> None:
    rows = [
        dict(
            lidar_vs_planes=dict(angle_deg=a, dheight_cm=h),
            objects_vs_planes=None,
            objects_vs_lidar=None,
        )
        for a, h in [(0.2, -3.0), (0.6, 1.0), (1.0, 2.0)]
    ]
    out = summarise_pairs(rows)
    assert out['lidar_vs_planes'] == dict(frames=3, median_angle_deg=0.6, median_abs_dheight_cm=2.0)
    assert out['objects_vs_planes'] == dict(
        frames=0, median_angle_deg=None, median_abs_dheight_cm=None
    )


def _flat_scan(calib: dict, height: float) -> np.ndarray:
    """A Velodyne scan of flat ground ``height`` below the camera (rectified frame)."""
    rng = np.random.default_rng(0)
    x, z = rng.uniform(-15, 15, 4000), rng.uniform(2, 38, 4000)
    rect = np.stack([x, np.full(4000, height), z], 1)
    lidar2cam = np.eye(4)
    lidar2cam[:3, :3] = calib['R0_rect']
    velo = np.eye(4)
    velo[:3] = calib['Tr_velo_to_cam']
    lidar2cam = lidar2cam @ velo
    pts = np.c_[rect, np.ones(4000)] @ np.linalg.inv(lidar2cam).T
    return np.c_[pts[:, :3], np.zeros(4000)].astype(np.float32)


def test_score_configs_against_known_references() -> None:
    calib = read_calib_file(EMBEDDED / 'training' / 'calib' / '000038.txt')
    scan = _flat_scan(calib, 1.7)
    t = math.radians(1.0)
    frames = [
        LidarPlaneFrame('a', scan, calib, np.array([0.0, -1.0, 0.0, 1.7])),
        LidarPlaneFrame('b', scan, calib, np.array([0.0, -math.cos(t), math.sin(t), 1.65])),
    ]
    configs = [LidarGroundConfig(), LidarGroundConfig(min_inliers=10**6)]  # the 2nd finds none
    angles, dh = score_configs(frames, configs)
    np.testing.assert_allclose(angles[0], [0.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(dh[0], [0.0, 5.0], atol=1e-3)
    assert np.isinf(angles[1]).all() and np.isinf(dh[1]).all()


def test_load_frames_needs_velodyne_and_planes(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match='velodyne'):
        load_lidar_plane_frames(EMBEDDED)  # the embedded frames have no LiDAR
    (tmp_path / 'training' / 'velodyne').mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match=str(tmp_path / 'training')):
        load_lidar_plane_frames(tmp_path)


@requires_kitti_mini('the LiDAR scans and planes files of its 11 frames 000000-000009, 000217')
def test_loo_on_kitti_mini_and_its_tool(tmp_path: Path) -> None:
    frames = load_lidar_plane_frames(KITTI_MINI)
    assert [f.frame for f in frames] == [f'{i:06d}' for i in range(10)] + ['000217']
    values = dict(x_max=[20.0], z_max=[40.0], threshold=[0.1])
    values.update(robust_scale=[None, 0.05], weight_range=[None])
    report = leave_one_out_report(frames, values)
    angles = np.array(report['angles_deg'])
    assert angles.shape == (2, 11) and report['summary']['settings'] == 2
    # every held-out row is the chosen setting's error on that frame
    for f, row in enumerate(report['rows']):
        g = report['grid'].index(row['setting'])
        assert row['angle_deg'] == angles[g, f]
    text = format_loo_table(report)
    assert text.count('| 0000') == 10 and 'held-out median' in text
    # the command line: the same report and table
    out = tmp_path / 'loo.json'
    args = ['--root', str(KITTI_MINI), '--x-max', '20', '--z-max', '40', '--threshold', '0.1']
    args += ['--robust-scale', 'none', '0.05', '--weight-range', 'none', '--out', str(out)]
    tool = REPO / 'tools' / 'analysis_tools' / 'pose_label_loo.py'
    done = subprocess.run(
        [sys.executable, str(tool), *args], capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(out.read_text()) == json.loads(json.dumps(report))
    assert done.stdout.strip() == text


def test_comparison_table_hand_made() -> None:
    diff = dict(angle_deg=0.5, dheight_cm=-1.25)
    report = dict(
        frames=[
            dict(
                frame='000001',
                n_objects=7,
                lidar_vs_planes=diff,
                objects_vs_planes=None,
                objects_vs_lidar=diff,
            ),  # fmt: skip
        ],
        summary=dict(
            lidar_vs_planes=dict(frames=1, median_angle_deg=0.5, median_abs_dheight_cm=1.25),
            objects_vs_planes=dict(frames=0, median_angle_deg=None, median_abs_dheight_cm=None),
            objects_vs_lidar=dict(frames=1, median_angle_deg=0.5, median_abs_dheight_cm=1.25),
        ),
    )
    assert format_comparison(report).splitlines() == [
        '| frame  | objects | lidar vs planes: deg | dh cm | objects vs planes: deg | dh cm '
        '| objects vs lidar: deg | dh cm |',
        '|---|---|---|---|---|---|---|---|',
        '| 000001 |       7 |    0.50  |   -1.2  |     -    |    -    |    0.50  |   -1.2  |',
        '| median (abs dh) | |    0.50  |    1.2  |     -    |    -    |    0.50  |    1.2  |',
        'frames per pair: lidar vs planes: 1, objects vs planes: 0, objects vs lidar: 1',
    ]


def test_compare_tool_needs_velodyne_and_planes() -> None:
    tool = REPO / 'tools' / 'analysis_tools' / 'compare_ground_planes.py'
    done = subprocess.run(
        [sys.executable, str(tool), '--root', str(EMBEDDED)], capture_output=True, text=True
    )
    assert done.returncode == 1 and 'has both velodyne/ and planes/' in done.stderr
    with pytest.raises(FileNotFoundError, match='has both velodyne/ and planes/'):
        compare_planes(EMBEDDED)
