"""Ground-depth helpers: hand-worked depths, medians and tables, a synthetic flat-ground scan,
and the command line's refusal of frames without LiDAR."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from data_helpers import EMBEDDED

from mogde_plugin.analysis.lidar_ground_depth import (
    bin_table,
    depth_report,
    format_depth_report,
    ground_points,
    plane_depth,
)
from mogde_plugin.datasets.kitti_io import read_calib_file
from mogde_plugin.utils.data_paths import repo_root


def test_plane_depth_nominal_by_hand() -> None:
    K = np.array([[700.0, 0.0, 600.0], [0.0, 700.0, 180.0], [0.0, 0.0, 1.0]])
    uv = np.array([[600.0, 250.0], [100.0, 320.0], [600.0, 150.0]])
    # flat ground 1.65 m below: z = f EL / (v - c_y); above the horizon no ground (inf)
    got = plane_depth(K, [0.0, 2.0, 0.0, -3.3], uv)  # other sign and scale
    np.testing.assert_allclose(got[:2], [700 * 1.65 / 70, 700 * 1.65 / 140])
    assert np.isinf(got[2])


def test_bin_table_by_hand() -> None:
    results = [
        dict(depth=np.array([5.0, 15.0, 16.0]), errors=dict(a=np.array([0.1, 0.2, 0.4]))),
        dict(depth=np.array([9.0]), errors=dict(a=np.array([0.3]))),
    ]
    rows = bin_table(results, bins=((0, 10), (10, 20), (20, 30)), columns=('a',))
    assert rows[0] == dict(bin='0-10', points=2, frames=2, a=pytest.approx(0.2))
    assert rows[1] == dict(bin='10-20', points=2, frames=1, a=pytest.approx(0.3))
    assert rows[2] == dict(bin='20-30', points=0, frames=0, a=None)


def test_ground_points_of_a_flat_scan() -> None:
    calib = read_calib_file(EMBEDDED / 'training' / 'calib' / '000038.txt')
    rng = np.random.default_rng(0)
    x, z = rng.uniform(-30, 30, 5000), rng.uniform(1, 70, 5000)
    rect = np.stack([x, np.full(5000, 1.65), z], 1)
    lidar2cam = np.eye(4)
    lidar2cam[:3, :3] = calib['R0_rect']
    velo = np.eye(4)
    velo[:3] = calib['Tr_velo_to_cam']
    pts = np.c_[rect, np.ones(5000)] @ np.linalg.inv(lidar2cam @ velo).T
    scan = np.c_[pts[:, :3], np.zeros(5000)].astype(np.float32)
    uv, depth = ground_points(scan, calib, (375, 1242), max_depth=60.0)
    # by hand: the points with z <= 60, |x| <= 20 whose K-projection lies inside the image
    K = calib['P2'][:, :3]
    proj = rect @ K.T
    u, v = proj[:, 0] / proj[:, 2], proj[:, 1] / proj[:, 2]
    want = (z <= 60) & (np.abs(x) <= 20) & (u >= 0) & (u <= 1241) & (v >= 0) & (v <= 374)
    np.testing.assert_allclose(np.sort(depth), np.sort(z[want]), atol=1e-4)
    np.testing.assert_allclose(np.sort(uv[:, 0]), np.sort(u[want]), atol=1e-2)


def test_report_tables_hand_made() -> None:
    row = dict(bin='0-10', points=5, frames=2, nominal=0.1234, lidar=0.01, objects=None, planes=0.5)
    report = dict(
        frames=['000001', '000002'],
        bins=[row],
        bins_objects_frames=[dict(row, frames=1)],
        sources={
            '000001': dict(objects='objects', planes='planes'),
            '000002': dict(objects='nominal', planes='nominal'),
        },
    )
    assert format_depth_report(report).splitlines() == [
        'Median relative ground-depth error at LiDAR ground pixels, all 2 frames with LiDAR:',
        '| depth (m) | ground points | frames | nominal | lidar (in-sample) | objects | planes |',
        '|---|---|---|---|---|---|---|',
        '| 0-10 | 5 | 2 | 0.123 | 0.010 | - | 0.500 |',
        "objects column is the nominal pose on 1 frames (< 3 objects): ['000002']",
        "planes column is the nominal pose on (no planes file): ['000002']",
        '',
        'Median relative ground-depth error at LiDAR ground pixels, the 1 frames with an '
        'objects plane:',
        '| depth (m) | ground points | frames | nominal | lidar (in-sample) | objects | planes |',
        '|---|---|---|---|---|---|---|',
        '| 0-10 | 5 | 1 | 0.123 | 0.010 | - | 0.500 |',
    ]


def test_tool_needs_velodyne_scans() -> None:
    tool = repo_root() / 'tools' / 'analysis_tools' / 'lidar_ground_depth.py'
    done = subprocess.run(
        [sys.executable, str(tool), '--root', str(EMBEDDED)], capture_output=True, text=True
    )
    assert done.returncode == 1
    assert f'no velodyne scans under {EMBEDDED / "training"}' in done.stderr
    with pytest.raises(FileNotFoundError, match='no velodyne scans'):
        depth_report(EMBEDDED)
