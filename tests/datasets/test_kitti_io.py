"""KITTI readers on real KITTI files and on broken copies (errors name file and line).

The real files are kitti_mini's when it is found, else the embedded frames' (a subset of it);
planes, LiDAR and the frame table exist in kitti_mini only.
"""

from __future__ import annotations

import csv
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
from data_helpers import EMBEDDED, KITTI_MINI, KITTI_ROOT, requires_kitti_mini

from mogde_plugin.datasets.kitti_io import (
    KittiFormatError,
    KittiMissingFileError,
    read_calib_file,
    read_image_size,
    read_imageset_file,
    read_label_file,
    read_plane_file,
    read_velodyne,
)

TRAIN = KITTI_ROOT / 'training'


def _frame_table() -> dict[str, dict[str, str]]:
    with open(KITTI_MINI / 'frame_info.tsv') as f:
        return {row['frame']: row for row in csv.DictReader(f, delimiter='\t')}


def _manifest_sizes() -> dict[tuple[str, str], int]:
    with open(KITTI_MINI / 'MANIFEST.tsv') as f:
        return {
            (r['frame'], r['modality']): int(r['bytes']) for r in csv.DictReader(f, delimiter='\t')
        }


# ----------------------------------------------------------------------------- real files


def test_calib_real_file_values_and_structure() -> None:
    calib = read_calib_file(TRAIN / 'calib' / '000008.txt')
    assert set(calib) == {'P0', 'P1', 'P2', 'P3', 'R0_rect', 'Tr_velo_to_cam', 'Tr_imu_to_velo'}
    # values typed from the file (line 3, 'P2: 7.215377000000e+02 0 6.095593000000e+02 ...')
    assert calib['P2'].shape == (3, 4)
    assert calib['P2'][0, 0] == 721.5377 and calib['P2'][0, 2] == 609.5593
    assert calib['P2'][1, 2] == 172.854 and calib['P2'][0, 3] == 44.85728
    assert calib['R0_rect'].shape == (3, 3) and calib['R0_rect'][0, 1] == 0.00983776
    assert calib['Tr_velo_to_cam'][2, 3] == -0.2717806
    # R0_rect and the rotation part of Tr_velo_to_cam are rotations (to the files' 7 digits)
    for rot in (calib['R0_rect'], calib['Tr_velo_to_cam'][:, :3]):
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-5)
        assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-5)


def test_label_real_file_typed_values() -> None:
    objs = read_label_file(TRAIN / 'label_2' / '000008.txt')
    assert len(objs) == 10 and [o['type'] for o in objs].count('DontCare') == 4
    first = objs[
        0
    ]  # 'Car 0.88 3 -0.69 0.00 192.37 402.31 374.00 1.60 1.57 3.23 -2.70 1.74 3.68 -1.29'
    assert first['type'] == 'Car' and first['truncated'] == 0.88 and first['occluded'] == 3
    assert first['alpha'] == -0.69 and first['rotation_y'] == -1.29 and first['line'] == 1
    np.testing.assert_array_equal(first['bbox'], [0.0, 192.37, 402.31, 374.0])
    np.testing.assert_array_equal(first['dimensions'], [1.60, 1.57, 3.23])  # h, w, l
    np.testing.assert_array_equal(first['location'], [-2.70, 1.74, 3.68])
    assert 'score' not in first


#: objects of each embedded label file, counted by hand from its first column:
#: (not DontCare, Car, Pedestrian); the rest are a Cyclist and a Van (000021), four Vans
#: (000032), a Van (000038) and a Misc (000107)
EMBEDDED_COUNTS = {
    '000008': (6, 6, 0),
    '000021': (8, 6, 0),
    '000032': (10, 6, 0),
    '000036': (7, 7, 0),
    '000038': (12, 11, 0),
    '000107': (8, 7, 0),
}


def test_label_counts_match_hand_counts_embedded() -> None:
    assert sorted(p.stem for p in (EMBEDDED / 'training' / 'label_2').glob('*.txt')) == sorted(
        EMBEDDED_COUNTS
    )
    for frame, (n_objects, n_car, n_ped) in EMBEDDED_COUNTS.items():
        types = [
            o['type'] for o in read_label_file(EMBEDDED / 'training' / 'label_2' / f'{frame}.txt')
        ]
        assert len([t for t in types if t != 'DontCare']) == n_objects, frame
        assert types.count('Car') == n_car, frame
        assert types.count('Pedestrian') == n_ped, frame


@requires_kitti_mini('its frame_info.tsv (the object counts of its 34 frames)')
def test_label_counts_match_frame_table() -> None:
    table = _frame_table()
    for frame, row in table.items():
        objs = read_label_file(TRAIN / 'label_2' / f'{frame}.txt')
        types = [o['type'] for o in objs]
        assert len([t for t in types if t != 'DontCare']) == int(row['n_objects']), frame
        assert types.count('Car') == int(row['n_car']), frame
        assert types.count('Pedestrian') == int(row['n_ped']), frame


@requires_kitti_mini('the LiDAR scan of 000003, its size in MANIFEST.tsv and planes/000000.txt')
def test_velodyne_and_plane_real_files() -> None:
    sizes = _manifest_sizes()
    pts = read_velodyne(TRAIN / 'velodyne' / '000003.bin')
    assert pts.dtype == np.float32 and pts.shape == (sizes[('000003', 'velodyne')] // 16, 4)
    # 'planes/000000.txt' reads '-7.051729e-03 -9.997791e-01 -1.980151e-02 1.680367e+00'
    np.testing.assert_array_equal(
        read_plane_file(TRAIN / 'planes' / '000000.txt'),
        [-7.051729e-03, -9.997791e-01, -1.980151e-02, 1.680367],
    )


def test_image_size_real_files() -> None:
    paths = sorted((TRAIN / 'image_2').glob('*.png'))
    assert len(paths) >= 6
    for path in paths:
        assert read_image_size(path) == cv2.imread(str(path)).shape[:2]


def test_image_size_non_png_via_pillow(tmp_path: Path) -> None:
    img = np.zeros((37, 53, 3), np.uint8)
    cv2.imwrite(str(tmp_path / 'a.jpg'), img)
    assert read_image_size(tmp_path / 'a.jpg') == (37, 53)


def test_imageset_real_file() -> None:
    ids = read_imageset_file(EMBEDDED / 'ImageSets' / 'val.txt')
    assert ids == ['000008', '000021', '000032', '000036', '000038', '000107']


@requires_kitti_mini('its own ImageSets/val.txt (10 frames; the embedded split is tested above)')
def test_imageset_real_file_kitti_mini() -> None:
    ids = read_imageset_file(KITTI_MINI / 'ImageSets' / 'val.txt')
    assert len(ids) == 10 and ids[0] == '000002' and ids[-1] == '001497'


def test_label_with_score_and_empty_file(tmp_path: Path) -> None:
    path = tmp_path / 'det.txt'
    path.write_text('Car -1 -1 0.5 10 20 30 40 1.5 1.6 3.9 1.0 1.7 20.0 0.1 0.93\n\n')
    (obj,) = read_label_file(path)
    assert obj['score'] == 0.93 and obj['location'][2] == 20.0
    (tmp_path / 'empty.txt').write_text('')
    assert read_label_file(tmp_path / 'empty.txt') == []


# ----------------------------------------------------------------------------- errors


def _copy_lines(src: Path, dst: Path, line: int, new_text: str) -> Path:
    lines = src.read_text().splitlines()
    lines[line - 1] = new_text
    dst.write_text('\n'.join(lines) + '\n')
    return dst


def _check(exc: pytest.ExceptionInfo, path: Path, line: int | None, words: str) -> None:
    msg = str(exc.value)
    assert str(path) in msg
    if line is not None:
        assert f'line {line}' in msg and exc.value.line == line
    assert words in msg


@pytest.mark.parametrize(
    ('line', 'text', 'words'),
    [
        (3, 'P2: 1 2 3 4 5 6 7 8 9 10 11', 'P2 needs 12 values, got 11'),
        (5, 'R0_rect: 1 0 0 0 1 0 0 0 one', "'one' is not a number"),
        (6, 'Tr_velo_to_cam: 1 0 0 0 0 1 0 0 0 0 1 nan', 'not finite'),
        (2, 'P1 7 0 6 0 0 7 1 0 0 0 1 0', 'expected "KEY: v1 v2 ..."'),
        (4, 'P2: 1 0 0 0 0 1 0 0 0 0 1 0', "key 'P2' appears twice"),
    ],
)
def test_calib_errors(tmp_path: Path, line: int, text: str, words: str) -> None:
    path = _copy_lines(TRAIN / 'calib' / '000008.txt', tmp_path / 'c.txt', line, text)
    with pytest.raises(KittiFormatError) as exc:
        read_calib_file(path)
    _check(exc, path, line, words)


def test_calib_missing_key(tmp_path: Path) -> None:
    lines = (TRAIN / 'calib' / '000008.txt').read_text().splitlines()
    path = tmp_path / 'c.txt'
    path.write_text('\n'.join(ln for ln in lines if not ln.startswith('Tr_imu')) + '\n')
    with pytest.raises(KittiFormatError) as exc:
        read_calib_file(path)
    _check(exc, path, None, 'missing key(s) Tr_imu_to_velo')
    assert set(read_calib_file(path, required=('P2', 'R0_rect'))) >= {'P2', 'R0_rect'}


@pytest.mark.parametrize(
    ('line', 'text', 'words'),
    [
        (2, 'Car 0.00 1 2.04 334.85 178.94 624.50 372.04 1.57 1.50 3.68 -1.17 1.65 7.86', 'got 14'),
        (
            3,
            'Car 0.34 3 -1.84 937.29 197.39 1241.00 374.00 1.39 1.44 3.08 3.81 x 6.15 -1.31',
            "'x'",
        ),
        (
            1,
            'Car 0.88 1.5 -0.69 0.00 192.37 402.31 374.00 1.60 1.57 3.23 -2.70 1.74 3.68 -1.29',
            'occluded must be an integer',
        ),
        (
            4,
            'Car 0.00 1 -1.33 597.59 176.18 720.90 261.14 1.47 nan 3.66 1.07 1.55 14.44 -1.25',
            'not finite',
        ),
        (
            5,
            'Car 0.00 0 1.74 792.25 168.83 741.18 208.43 1.70 1.63 4.08 7.24 1.55 33.20 1.95',
            'x2 < x1',
        ),
        (
            6,
            'Car 0.00 0 -1.65 884.52 178.31 956.41 240.18 1.59 0 2.47 8.48 1.75 19.96 -1.25',
            'non-positive dimension',
        ),
        (7, '3.0 -1 -1 -10 800.38 163.67 825.45 184.07 -1 -1 -1 -1000 -1000 -1000 -10', 'type'),
    ],
)
def test_label_errors(tmp_path: Path, line: int, text: str, words: str) -> None:
    path = _copy_lines(TRAIN / 'label_2' / '000008.txt', tmp_path / 'l.txt', line, text)
    with pytest.raises(KittiFormatError) as exc:
        read_label_file(path)
    _check(exc, path, line, words)


def test_velodyne_errors(tmp_path: Path) -> None:
    path = tmp_path / 'v.bin'
    np.arange(10, dtype=np.float32).tofile(path)  # 2.5 points
    with pytest.raises(KittiFormatError) as exc:
        read_velodyne(path)
    _check(exc, path, None, 'not a multiple of 16')
    pts = np.ones((5, 4), np.float32)
    pts[3, 1] = np.inf
    pts.tofile(path)
    with pytest.raises(KittiFormatError) as exc:
        read_velodyne(path)
    _check(exc, path, None, 'first: point 3')


@pytest.mark.parametrize(
    ('text', 'line', 'words'),
    [
        ('# Matrix\nWIDTH 4\nHEIGHT 1\n0 -1 0\n', 4, 'expected 4 values'),
        ('# Matrix\nWIDTH 3\nHEIGHT 1\n0 -1 0 1.6\n', 2, 'expected "WIDTH 4"'),
        ('# Matrix\nWIDTH 4\nHEIGHT 1\n0 -1 0 1.6\n0 -1 0 1.7\n', 5, 'more than one'),
        ('# Matrix\nWIDTH 4\nHEIGHT 1\n0 0 0 1.6\n', 4, 'normal (a, b, c) is zero'),
        ('# Matrix\nWIDTH 4\nHEIGHT 1\n', None, 'no data line'),
    ],
)
def test_plane_errors(tmp_path: Path, text: str, line: int | None, words: str) -> None:
    path = tmp_path / 'p.txt'
    path.write_text(text)
    with pytest.raises(KittiFormatError) as exc:
        read_plane_file(path)
    _check(exc, path, line, words)


def test_image_errors(tmp_path: Path) -> None:
    png = (TRAIN / 'image_2' / '000008.png').read_bytes()
    path = tmp_path / 'cut.png'
    path.write_bytes(png[:12])
    with pytest.raises(KittiFormatError) as exc:
        read_image_size(path)
    _check(exc, path, None, 'truncated PNG')
    path = tmp_path / 'text.png'
    path.write_text('not an image')
    with pytest.raises(KittiFormatError) as exc:
        read_image_size(path)
    _check(exc, path, None, 'not a readable image')


def test_imageset_errors(tmp_path: Path) -> None:
    path = tmp_path / 'train.txt'
    path.write_text('000001\n000002\n0000x3\n')
    with pytest.raises(KittiFormatError) as exc:
        read_imageset_file(path)
    _check(exc, path, 3, "'0000x3'")
    path.write_text('000001\n\n000001\n')
    with pytest.raises(KittiFormatError) as exc:
        read_imageset_file(path)
    _check(exc, path, 3, 'first on line 1')


def test_missing_files_and_non_ascii(tmp_path: Path) -> None:
    readers = [read_calib_file, read_label_file, read_velodyne, read_plane_file, read_image_size]
    for reader in readers:
        missing = tmp_path / 'nope' / f'{reader.__name__}.txt'
        with pytest.raises(KittiMissingFileError) as exc:
            reader(missing)
        assert isinstance(exc.value, FileNotFoundError) and str(missing) in str(exc.value)
    path = tmp_path / 'l.txt'
    path.write_bytes(b'Car 0 0 0 1 2 3 4 1 1 1 0 1 5 0\nCar\xe9 0 0\n')
    with pytest.raises(KittiFormatError) as exc:
        read_label_file(path)
    _check(exc, path, 2, 'non-ASCII')


def test_errors_survive_pickling(tmp_path: Path) -> None:
    err = pickle.loads(pickle.dumps(KittiFormatError(tmp_path / 'a.txt', 'bad value', 7)))
    assert isinstance(err, ValueError) and err.line == 7 and 'a.txt, line 7: bad value' in str(err)
    miss = pickle.loads(pickle.dumps(KittiMissingFileError(tmp_path / 'b.png', 'image')))
    assert isinstance(miss, FileNotFoundError) and miss.filename == str(tmp_path / 'b.png')
    assert 'image not found' in str(miss)
