"""The synthetic KITTI-layout generator against independent references.

References: a brute-force ray cast of every pixel against the labelled boxes (corners from
mmdet3d's ``CameraInstance3DBoxes``), projections through mmdet3d's ``points_cam2img``, the
package's converter (RANSAC ground fit of the written scan) and hand-worked polygons.
"""

from __future__ import annotations

import itertools
import math
import pickle
import tarfile

import numpy as np
import pytest
import torch
from data_helpers import EMBEDDED, KITTI_ROOT
from mmdet3d.structures import CameraInstance3DBoxes, points_cam2img

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.datasets.kitti_io import (
    KittiFormatError,
    KittiMissingFileError,
    read_calib_file,
    read_label_collection,
    read_label_file,
    read_plane_file,
)
from mogde_plugin.datasets.synthetic_kitti import kitti_label_line, write_synthetic_kitti
from mogde_plugin.datasets.synthetic_render import render_frame
from mogde_plugin.datasets.synthetic_scene import (
    SyntheticKittiConfig,
    clip_polygon,
    scaled_projection,
)
from mogde_plugin.geometry.pose import plane_to_pose

SIZE = (320, 96)
CALIB = KITTI_ROOT / 'training' / 'calib' / '000008.txt'
LABELS = EMBEDDED / 'training' / 'label_2'


def _projection(size=SIZE) -> np.ndarray:
    return scaled_projection(read_calib_file(CALIB)['P2'], (1242, 375), size)


def _obj(kind, x, z, ry=0.0, dims=(1.5, 1.7, 4.0)):
    return dict(
        type=kind,
        location=np.array([x, 1.65, z]),
        dimensions=np.array(dims, dtype=np.float64),
        rotation_y=ry,
    )


def _mm_corners(label) -> np.ndarray:
    """``(8, 3)`` corners of a label by mmdet3d (bottom-centre origin; dims l, h, w)."""
    h, w, length = label['dimensions']
    box = torch.tensor([[*label['location'], length, h, w, label['rotation_y']]])
    return (
        CameraInstance3DBoxes(box.double()).corners[0].numpy().astype(np.float64)
    )  # float32 inside


def _box_edges(corners: np.ndarray) -> np.ndarray:
    """``(3, 3)``: the three edges at corner 0, the only mutually orthogonal triple of the
    vectors from corner 0 to the seven others."""
    vecs = corners[1:] - corners[0]
    unit = vecs / np.linalg.norm(vecs, axis=1, keepdims=True)
    for triple in itertools.combinations(range(7), 3):
        u = unit[list(triple)]
        if np.abs(u @ u.T - np.eye(3)).max() < 1e-6:
            return vecs[list(triple)]
    raise AssertionError('no three orthogonal edges: not a box')


def _ray_cast(labels, P: np.ndarray, size) -> np.ndarray:
    """``(H, W)`` index of the nearest labelled box hit by each pixel's ray (-1: none)."""
    W, H = size
    K = P[:, :3]
    centre = -np.linalg.solve(K, P[:, 3])
    us, vs = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    d = np.stack([us, vs, np.ones_like(us)], -1) @ np.linalg.inv(K).T
    best = np.full((H, W), np.inf)
    index = np.full((H, W), -1)
    for k, label in enumerate(labels):
        c = _mm_corners(label)
        g = c.mean(0)
        edges = _box_edges(c)
        half = np.linalg.norm(edges, axis=1) / 2
        axes = edges / (2 * half[:, None])
        o = (centre - g) @ axes.T
        dd = d @ axes.T
        with np.errstate(divide='ignore', invalid='ignore'):
            t1 = (-half - o) / dd
            t2 = (half - o) / dd
        t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (t_near <= t_far) & (t_far > 0) & (t_near < best)
        best[hit] = t_near[hit]
        index[hit] = k
    return index


def _boundary(index: np.ndarray) -> np.ndarray:
    """Pixels next to (8-neighbourhood) a pixel of another index."""
    pad = np.pad(index, 1, mode='edge')
    out = np.zeros(index.shape, bool)
    H, W = index.shape
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            out |= pad[dy : dy + H, dx : dx + W] != index
    return out


def test_clip_polygon_hand_square():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    half = clip_polygon(square, np.array([1.0, 0.0]), -0.25)  # x >= 0.25
    x, y = half[:, 0], half[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
    assert area == pytest.approx(0.75)
    assert half[:, 0].min() == pytest.approx(0.25)
    assert len(clip_polygon(square, np.array([1.0, 0.0]), -2.0)) == 0  # x >= 2: nothing
    np.testing.assert_allclose(clip_polygon(square, np.array([0.0, 1.0]), 5.0), square)


def test_scaled_projection_follows_the_pixel_centre_convention():
    P = read_calib_file(CALIB)['P2']
    X = np.array([2.0, 1.0, 15.0, 1.0])
    u, v, w = P @ X
    us, vs, ws = scaled_projection(P, (1242, 375), (621, 250)) @ X
    sx, sy = 621 / 1242, 250 / 375
    assert us / ws == pytest.approx(sx * (u / w + 0.5) - 0.5)
    assert vs / ws == pytest.approx(sy * (v / w + 0.5) - 0.5)


@pytest.mark.parametrize('pitch, roll', [(0.0, 0.0), (2.5, -1.5)])
def test_render_matches_a_ray_cast_of_the_labels(pitch, roll):
    """Which object each pixel shows (occlusion, truncation at the border) equals a brute-force
    ray cast of the written labels, except on the 1-pixel rim where rasterisation decides."""
    objects = [
        _obj('Car', 0.0, 9.0, 0.3),
        _obj('Car', 0.4, 16.0, -0.4),  # behind the first: partly hidden
        _obj('Van', -7.5, 6.0, 1.4, (2.2, 1.9, 5.0)),  # cut by the left image border
        _obj('Pedestrian', 3.5, 12.0, 0.0, (1.8, 0.6, 0.8)),
        _obj('Car', 0.0, -5.0),  # behind the camera: no label
        _obj('DontCare', 0.0, 30.0),
    ]
    P = _projection()
    config = SyntheticKittiConfig(size=SIZE, noise=0.0)
    image, labels, instance = render_frame(
        objects, P, pitch, roll, 1.65, np.random.default_rng(0), config
    )
    assert image.shape == (SIZE[1], SIZE[0], 3) and image.dtype == np.uint8
    assert sorted(lb['type'] for lb in labels) == ['Car', 'Car', 'Pedestrian', 'Van']
    reference = _ray_cast(labels, P, SIZE)
    rim = _boundary(reference)
    assert np.array_equal(instance[~rim], reference[~rim])
    assert (instance != reference).mean() < 0.01
    # the visible-pixel count of each label is the reference's count up to its rim
    for k, label in enumerate(labels):
        ref = int((reference == k).sum())
        assert abs(label['visible_pixels'] - ref) <= int((rim & (reference == k)).sum()) + 2


def test_occlusion_and_truncation_fields():
    near, far = _obj('Car', 0.0, 8.0, math.pi / 2), _obj('Car', 0.0, 14.0, math.pi / 2)
    edge = _obj('Car', -9.0, 8.0, 0.0)
    P = _projection()
    config = SyntheticKittiConfig(size=SIZE, noise=0.0)
    _, labels, _ = render_frame(
        [far, near, edge], P, 0.0, 0.0, 1.65, np.random.default_rng(1), config
    )
    centred = sorted(
        (lb for lb in labels if abs(lb['location'][0]) < 1), key=lambda lb: lb['location'][2]
    )
    front, back = centred
    assert front['occluded'] == 0 and front['occluded_share'] == 0.0
    # the far car (same width, same axis, nearly twice as far) is hidden behind the near one
    # except for its roof strip: a large share is hidden
    assert back['occluded'] == 2 and back['occluded_share'] > 0.5
    cut = next(lb for lb in labels if lb['location'][0] < -5)
    corners = _mm_corners(cut)
    uv = points_cam2img(torch.from_numpy(corners), torch.from_numpy(P)).numpy()
    x1, y1 = uv.min(0)
    x2, y2 = uv.max(0)
    W, H = SIZE
    inside = (min(x2, W - 1) - max(x1, 0)) * (min(y2, H - 1) - max(y1, 0))
    assert x1 < 0  # really cut by the border
    assert cut['truncated'] == pytest.approx(1 - inside / ((x2 - x1) * (y2 - y1)), abs=1e-4)
    np.testing.assert_allclose(cut['bbox'], [max(x1, 0), max(y1, 0), x2, y2], atol=1e-3)


def test_real_layout_labels_bound_the_rendered_pixels():
    """A real label file rendered under a pose: every label's projected box (mmdet3d corners
    through P) holds all of its object's pixels, and is the label's 2D box clipped to the image."""
    objects = read_label_file(LABELS / '000008.txt')
    P = _projection()
    _, labels, instance = render_frame(
        objects, P, -1.8, 2.2, 1.62, np.random.default_rng(3), SyntheticKittiConfig(size=SIZE)
    )
    assert labels
    W, H = SIZE
    for k, label in enumerate(labels):
        uv = points_cam2img(torch.from_numpy(_mm_corners(label)), torch.from_numpy(P)).numpy()
        rows, cols = np.nonzero(instance == k)
        assert len(rows) == label['visible_pixels'] > 0
        if (np.c_[_mm_corners(label), np.ones(8)] @ P[2]).min() > 0.1:  # all corners in front
            lo, hi = uv.min(0), uv.max(0)
            assert cols.min() >= lo[0] - 1 and cols.max() <= hi[0] + 1
            assert rows.min() >= lo[1] - 1 and rows.max() <= hi[1] + 1
            clipped = [max(lo[0], 0), max(lo[1], 0), min(hi[0], W - 1), min(hi[1], H - 1)]
            np.testing.assert_allclose(label['bbox'], clipped, atol=1e-3)
        # the label is KITTI's: alpha = ry - atan2(x, z), bottom centre on the camera's ground
        x, _, z = label['location']
        alpha = (label['rotation_y'] - math.atan2(x, z) + math.pi) % (2 * math.pi) - math.pi
        assert label['alpha'] == pytest.approx(alpha)
    # the line written for a label parses back to the same object (2 decimals)
    back = read_label_file_from_text(kitti_label_line(labels[0]))
    np.testing.assert_allclose(back['location'], labels[0]['location'], atol=0.005)
    np.testing.assert_allclose(back['bbox'], labels[0]['bbox'], atol=0.005)


def read_label_file_from_text(line: str) -> dict:
    from mogde_plugin.datasets.kitti_io import parse_label_lines

    (obj,) = parse_label_lines([line], 'written.txt')
    return obj


def _write(out, sigma, **kw):
    return write_synthetic_kitti(
        out,
        4,
        seed=5,
        first=kw.pop('first', 0),
        val_fraction=0.5,
        pose_sigma=sigma,
        size=SIZE,
        label_dir=LABELS,
        calib_file=CALIB,
        progress=False,
        **kw,
    )


def test_write_convert_round_trip_and_determinism(tmp_path):
    """A tiny data set: the package converter reads it unchanged and its LiDAR ground fit of
    the written scan recovers every frame's drawn pose; the same seed gives the same bytes;
    another pose sigma renders the same layouts under proportionally scaled angles."""
    meta = _write(tmp_path / 'a', 2.0)
    root = tmp_path / 'a'
    assert meta['splits'] == dict(train=2, val=2, trainval=4)
    create_kitti_infos(root, root, progress=False)
    infos = pickle.loads((root / 'kitti_infos_trainval.pkl').read_bytes())['data_list']
    assert len(infos) == 4
    for info, frame in zip(infos, meta['frames']):
        pose = info['ground_pose']
        assert pose['source'] == 'lidar'
        assert pose['pitch'] == pytest.approx(frame['pitch'], abs=1e-4)
        assert pose['roll'] == pytest.approx(frame['roll'], abs=1e-4)
        assert pose['height'] == pytest.approx(frame['height'], abs=1e-5)
        pitch, roll, height = (
            float(v)
            for v in plane_to_pose(
                read_plane_file(root / 'training' / 'planes' / f'{frame["id"]}.txt')
            )
        )
        assert math.degrees(pitch) == pytest.approx(frame['pitch'], abs=1e-4)
        assert math.degrees(roll) == pytest.approx(frame['roll'], abs=1e-4)
        assert height == pytest.approx(frame['height'], abs=1e-5)
        labels = read_label_file(root / 'training' / 'label_2' / f'{frame["id"]}.txt')
        assert len(labels) == frame['num_objects'] == len(info['instances'])
    again = _write(tmp_path / 'b', 2.0)
    assert again['frames'] == meta['frames']
    for f in meta['frames']:
        name = f'training/image_2/{f["id"]}.png'
        assert (root / name).read_bytes() == (tmp_path / 'b' / name).read_bytes()
    half = _write(tmp_path / 'c', 1.0)
    for f2, f1 in zip(meta['frames'], half['frames']):
        assert f2['source'] == f1['source']
        assert f2['pitch'] == pytest.approx(2 * f1['pitch'])
        assert f2['roll'] == pytest.approx(2 * f1['roll'])
    other = _write(tmp_path / 'd', 2.0, first=4)
    assert [f['id'] for f in other['frames']] == ['000004', '000005', '000006', '000007']


def test_read_label_collection_folder_and_archive(tmp_path):
    files = sorted(LABELS.glob('*.txt'))
    archive = tmp_path / 'labels.tar.gz'
    with tarfile.open(archive, 'w:gz') as tar:
        for f in files:
            tar.add(f, arcname=f'training/label_2/{f.name}')
    for source in (LABELS, LABELS.parent.parent, archive, tmp_path):
        got = read_label_collection(source)
        assert list(got) == [f.stem for f in files]
        for f in files:
            want = read_label_file(f)
            assert [o['type'] for o in got[f.stem]] == [o['type'] for o in want]
            for a, b in zip(got[f.stem], want):
                np.testing.assert_array_equal(a['location'], b['location'])


def test_bad_inputs_name_the_problem(tmp_path):
    with pytest.raises(KittiMissingFileError, match='nowhere'):
        read_label_collection(tmp_path / 'nowhere')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(KittiMissingFileError, match='empty'):
        read_label_collection(tmp_path / 'empty')
    bad = tmp_path / 'bad.txt'
    bad.write_text('Car 0 0 0 1 2 3 4 1.5 1.6 3.9 1 1.6\n')
    archive = tmp_path / 'bad.tar.gz'
    with tarfile.open(archive, 'w:gz') as tar:
        tar.add(bad, arcname='000001.txt')
    with pytest.raises(KittiFormatError, match=r'bad\.tar\.gz:000001\.txt, line 1'):
        read_label_collection(archive)
    with pytest.raises(ValueError, match='pose_sigma'):
        SyntheticKittiConfig(pose_sigma=-1.0)
    with pytest.raises(ValueError, match='pose_dist'):
        SyntheticKittiConfig(pose_dist='cauchy')
    with pytest.raises(ValueError, match='num'):
        write_synthetic_kitti(tmp_path / 'o', 0, label_dir=LABELS, calib_file=CALIB)
    with pytest.raises(KittiMissingFileError, match='calib'):
        write_synthetic_kitti(
            tmp_path / 'o', 1, label_dir=LABELS, calib_file=tmp_path / 'calib.txt'
        )
