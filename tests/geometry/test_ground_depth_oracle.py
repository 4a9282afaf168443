"""tools/analysis/ground_depth_oracle.py on real KITTI labels (DESIGN.md section 7)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from mogde_plugin.datasets.kitti_io import KittiFormatError, read_label_file

REPO = Path(__file__).resolve().parents[2]
KITTI_LABELS = Path('/work/shared/kitti_labels')
KITTI_MINI = Path('/work/shared/kitti_mini/training')

_spec = importlib.util.spec_from_file_location(
    'ground_depth_oracle', REPO / 'tools/analysis/ground_depth_oracle.py'
)
oracle = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(oracle)

# DESIGN.md section 7 (an independent measurement): (lo, hi, cars, fixed pose, per-frame plane)
DESIGN_TABLE = [
    (0, 10, 3781, 0.046, 0.025),
    (10, 20, 6707, 0.073, 0.021),
    (20, 30, 6660, 0.103, 0.028),
    (30, 40, 5033, 0.145, 0.032),
    (40, 50, 3249, 0.167, 0.040),
    (50, 80, 3109, 0.199, 0.052),
]


def test_reproduces_design_table_on_all_kitti_labels(capsys: pytest.CaptureFixture) -> None:
    assert oracle.main(['--label-dir', str(KITTI_LABELS), '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    assert result['n_cars'] == 28742
    assert len(result['bins']) == len(DESIGN_TABLE)
    for row, (lo, hi, n, nominal, plane) in zip(result['bins'], DESIGN_TABLE):
        assert (row['lo'], row['hi'], row['n']) == (lo, hi, n)
        assert abs(row['nominal'] - nominal) < 0.005, row
        assert abs(row['plane'] - plane) < 0.005, row


def test_leave_one_out_equals_separate_fits_on_real_frames() -> None:
    frames = [
        oracle.car_bottom_centres(read_label_file(p))
        for p in sorted((KITTI_MINI / 'label_2').glob('*.txt'))
    ]
    frames = [f for f in frames if len(f)]
    planes, ok = oracle.leave_one_out_planes(frames)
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
    assert k == len(planes) and ok.sum() > 50


def test_collinear_others_get_no_plane() -> None:
    # label 3's others lie on one line in (x, z): no plane for it, the rest are fitted
    loc = np.array([[0, 1.6, 10], [0, 1.7, 20], [0, 1.8, 30], [3, 1.5, 15.0]])
    planes, ok = oracle.leave_one_out_planes([loc])
    assert ok.tolist() == [True, True, True, False] and np.isnan(planes[3]).all()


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
    (calib / '000042.txt').write_text((KITTI_MINI / 'calib/000000.txt').read_text())
    data = oracle.collect(labels, None, calib)
    assert len(data['loc']) == 4 and data['has_plane'].all()
    table = oracle.oracle_table(data)
    rows = {(r['lo'], r['hi']): r for r in table['bins']}
    # every car lies on its leave-one-out plane: zero error
    assert rows[(10, 20)]['plane'] == pytest.approx(0, abs=1e-9)
    assert rows[(40, 50)]['plane'] == pytest.approx(0, abs=1e-9)
    # fixed pose, hand-worked: z_hat = 1.65 z / y
    y = 1.5 + 0.01 * 25.0
    assert rows[(20, 30)]['nominal'] == pytest.approx(abs(1.65 / y - 1), rel=1e-9)
    assert rows[(50, 80)]['n'] == 0 and rows[(50, 80)]['nominal'] is None


def test_bad_label_file_names_the_file(tmp_path: Path) -> None:
    (tmp_path / '000001.txt').write_text('Car 0.0 0 0.0 1 2 3\n')
    with pytest.raises(KittiFormatError, match='000001.txt'):
        oracle.collect(tmp_path, None, None)
    with pytest.raises(FileNotFoundError, match='not a directory'):
        oracle.collect(tmp_path / 'missing', None, None)


def test_bad_member_of_an_archive_names_the_archive(tmp_path: Path) -> None:
    import tarfile

    src = tmp_path / 'src' / 'training' / 'label_2'
    src.mkdir(parents=True)
    (src / '000007.txt').write_text('Car 0.00 0 0.0 0 0 10 10 1.5 1.6 3.9 1.0 1.7 x 0.1\n')
    archive_dir = tmp_path / 'labels'
    archive_dir.mkdir()
    with tarfile.open(archive_dir / 'labels.tar.gz', 'w:gz') as tar:
        tar.add(tmp_path / 'src' / 'training', arcname='training')
    with pytest.raises(KittiFormatError, match=r'labels\.tar\.gz:training/label_2/000007\.txt'):
        oracle.collect(archive_dir, None, None)
