"""The ground-depth oracle (docs/ground_depth.md): package helpers and the command line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest
from data_helpers import KITTI_LABELS, KITTI_ROOT, requires_kitti_labels

from mogde_plugin.analysis.ground_depth_oracle import (
    binned_medians,
    car_bottom_centres,
    collect,
    leave_one_out_planes,
    oracle_table,
    relative_depth_errors,
)
from mogde_plugin.datasets.kitti_io import KittiFormatError, read_label_file

REPO = Path(__file__).resolve().parents[2]
TRAIN = KITTI_ROOT / 'training'

TOOL = REPO / 'tools' / 'analysis_tools' / 'ground_depth_oracle.py'

# docs/reports/ground_depth.md, measured independently: (lo, hi, cars, fixed pose, per-frame plane)
PRIOR_TABLE = [
    (0, 10, 3781, 0.046, 0.025),
    (10, 20, 6707, 0.073, 0.021),
    (20, 30, 6660, 0.103, 0.028),
    (30, 40, 5033, 0.145, 0.032),
    (40, 50, 3249, 0.167, 0.040),
    (50, 80, 3109, 0.199, 0.052),
]


# ------------------------------------------------------------------------ package helpers
def test_leave_one_out_equals_separate_fits_on_real_frames() -> None:
    frames = [
        car_bottom_centres(read_label_file(p)) for p in sorted((TRAIN / 'label_2').glob('*.txt'))
    ]
    frames = [f for f in frames if len(f)]
    planes, ok = leave_one_out_planes(frames)
    k = 0
    for loc in frames:
        for i in range(len(loc)):
            others = np.delete(loc, i, 0)
            assert ok[k] == (len(others) >= 3)
            if ok[k]:
                # independent reference: numpy lstsq of y on (1, z, x) over the other cars
                D = np.stack([np.ones(len(others)), others[:, 2], others[:, 0]], 1)
                c = np.linalg.lstsq(D, others[:, 1], rcond=None)[0]
                ref = np.array([c[2], -1, c[1], c[0]])
                np.testing.assert_allclose(planes[k], ref / np.linalg.norm(ref[:3]), atol=1e-9)
            k += 1
    # the embedded frames alone hold 43 Cars, every one with at least 5 others
    assert k == len(planes) and ok.sum() >= 40


def test_collinear_others_get_no_plane() -> None:
    # label 3's others lie on one line in (x, z): no plane for it, the rest are fitted
    loc = np.array([[0, 1.6, 10], [0, 1.7, 20], [0, 1.8, 30], [3, 1.5, 15.0]])
    planes, ok = leave_one_out_planes([loc])
    assert ok.tolist() == [True, True, True, False] and np.isnan(planes[3]).all()


def test_relative_depth_errors_hand_worked() -> None:
    # f = 700, c = (600, 180). A car at (2, 1.5, 20) on a level ground at 1.65 m seen at
    # v = 180 + 700 * 1.5 / 20: the fixed pose reads z_hat = 1.65 * 700 / (v - 180) = 22.
    K = np.array([[[700.0, 0, 600], [0, 700, 180], [0, 0, 1]]] * 3)
    loc = np.array([[2.0, 1.5, 20.0], [-1.0, 1.65, 10.0], [0.0, -0.5, 30.0]])
    # planes: y = 1.5 (level, 1.5 m below) for label 0, y = 1.65 + 0.01 z for label 1
    n1 = np.array([0.0, -1.0, 0.01]) / np.hypot(1.0, 0.01)
    planes = np.array([[0.0, -1.0, 0.0, 1.5], [*n1, 1.65 / np.hypot(1.0, 0.01)], [np.nan] * 4])
    nominal, plane = relative_depth_errors(loc, K, planes, np.array([True, True, False]))
    np.testing.assert_allclose(nominal[:2], [22 / 20 - 1, 0.0], atol=1e-12)
    assert np.isposinf(nominal[2])  # above the camera: the ray misses the ground
    # label 0 lies on its plane; label 1's ray y = 0.165 z meets y = 1.65 + 0.01 z at
    # z = 1.65 / 0.155
    np.testing.assert_allclose(plane[:2], [0.0, abs(1.65 / 0.155 / 10 - 1)], atol=1e-12)
    assert np.isnan(plane[2])


def test_binned_medians_hand_worked() -> None:
    z = np.array([5.0, 9.99, 10.0, 15.0, 25.0, 60.0, 79.0, 80.0])
    err = np.array([0.1, 0.3, 0.2, np.inf, 0.5, 0.4, 0.6, 9.0])
    keep = np.array([True, True, True, True, False, True, True, True])
    out = binned_medians(z, err, keep)
    # [0, 10): 0.1, 0.3 -> mean of the middle two; [10, 20): 0.2, inf -> inf; [20, 30): the
    # one car is not kept; z = 80 is outside [50, 80)
    assert [n for n, _ in out] == [2, 2, 0, 0, 0, 2]
    assert [m is None for _, m in out] == [False, False, True, True, True, False]
    assert out[0][1] == pytest.approx(0.2) and out[5][1] == pytest.approx(0.5)
    assert out[1][1] == np.inf
    with pytest.raises(ValueError, match='NaN'):
        binned_medians(z, np.where(keep, np.nan, 0.0), keep)
    with pytest.raises(ValueError, match=r'\(L,\)'):
        binned_medians(z, err[:-1], keep)


def test_hand_made_frames_with_calib_dir(tmp_path: Path) -> None:
    # 4 cars exactly on the plane y = 1.5 + 0.01 z (a pitched ground) and one van (ignored)
    labels, calib = tmp_path / 'label_2', tmp_path / 'calib'
    labels.mkdir()
    calib.mkdir()
    cars = [(-3.0, 12.0), (2.0, 25.0), (4.0, 8.0), (-1.0, 40.0)]
    lines = [
        f'Car 0.00 0 0.0 0 0 10 10 1.5 1.6 3.9 {x} {1.5 + 0.01 * z} {z} 0.1' for x, z in cars
    ] + ['Van 0.00 0 0.0 0 0 10 10 2.0 1.8 4.5 1.0 1.6 30.0 0.2']
    (labels / '000042.txt').write_text('\n'.join(lines) + '\n')
    (calib / '000042.txt').write_text((TRAIN / 'calib' / '000008.txt').read_text())
    data = collect(labels, None, calib)
    assert len(data['loc']) == 4 and data['has_plane'].all()
    table = oracle_table(**data)
    rows = {(r['lo'], r['hi']): r for r in table['bins']}
    # every car lies on its leave-one-out plane: zero error
    assert rows[(10, 20)]['plane'] == pytest.approx(0, abs=1e-9)
    assert rows[(40, 50)]['plane'] == pytest.approx(0, abs=1e-9)
    # fixed pose, hand-worked: z_hat = 1.65 z / y
    y = 1.5 + 0.01 * 25.0
    assert rows[(20, 30)]['nominal'] == pytest.approx(abs(1.65 / y - 1), rel=1e-9)
    assert rows[(50, 80)]['n'] == 0 and rows[(50, 80)]['nominal'] is None


# -------------------------------------------------------------------------- command line
@requires_kitti_labels('all 7481 label files (the prior table counts their 28742 cars)')
def test_reproduces_the_prior_table_on_all_kitti_labels() -> None:
    result = oracle_table(**collect(KITTI_LABELS, None, None))
    assert result['n_cars'] == 28742
    assert len(result['bins']) == len(PRIOR_TABLE)
    for row, (lo, hi, n, nominal, plane) in zip(result['bins'], PRIOR_TABLE):
        assert (row['lo'], row['hi'], row['n']) == (lo, hi, n)
        assert abs(row['nominal'] - nominal) < 0.005, row
        assert abs(row['plane'] - plane) < 0.005, row


def _run_tool(data: Path) -> subprocess.CompletedProcess:
    """The command line with ``--json`` and ``MOGDE_DATA=data``."""
    env = dict(os.environ, MOGDE_DATA=str(data))
    return subprocess.run(
        [sys.executable, str(TOOL), '--json'], env=env, capture_output=True, text=True, timeout=300
    )


def test_default_label_dir_comes_from_the_resolver(tmp_path: Path) -> None:
    # MOGDE_DATA holding kitti_labels/ with the embedded label files (a copy)
    labels = tmp_path / 'kitti_labels'
    labels.mkdir()
    for p in sorted((TRAIN / 'label_2').glob('*.txt'))[:6]:
        (labels / p.name).write_text(p.read_text())
    done = _run_tool(tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    n_cars = sum(len(car_bottom_centres(read_label_file(p))) for p in labels.glob('*.txt'))
    assert json.loads(done.stdout)['n_cars'] == n_cars
    # nothing found and no --label-dir: a usage error that says where it looked
    (tmp_path / 'empty').mkdir()
    done = _run_tool(tmp_path / 'empty')
    assert done.returncode == 2
    assert '--label-dir: not given' in done.stderr and 'kitti_labels: not found' in done.stderr


def test_bad_label_file_names_the_file(tmp_path: Path) -> None:
    (tmp_path / '000001.txt').write_text('Car 0.0 0 0.0 1 2 3\n')
    with pytest.raises(KittiFormatError, match='000001.txt'):
        collect(tmp_path, None, None)
    with pytest.raises(FileNotFoundError, match='not a directory'):
        collect(tmp_path / 'missing', None, None)


def test_bad_member_of_an_archive_names_the_archive(tmp_path: Path) -> None:
    src = tmp_path / 'src' / 'training' / 'label_2'
    src.mkdir(parents=True)
    (src / '000007.txt').write_text('Car 0.00 0 0.0 0 0 10 10 1.5 1.6 3.9 1.0 1.7 x 0.1\n')
    archive_dir = tmp_path / 'labels'
    archive_dir.mkdir()
    with tarfile.open(archive_dir / 'labels.tar.gz', 'w:gz') as tar:
        tar.add(tmp_path / 'src' / 'training', arcname='training')
    with pytest.raises(KittiFormatError, match=r'labels\.tar\.gz:training/label_2/000007\.txt'):
        collect(archive_dir, None, None)
