"""Pose-aware transforms on real KITTI frames, through mmdet3d's KittiDataset.

The frames are kitti_mini's when it is found (four of them with a planes file), else the
embedded frames of demo/data/kitti (no planes: the transforms then start from the nominal
ground, as ``LoadGroundPose`` documents, and so do the references). The case of an info whose
ground pose came from a planes file uses the values of 000008's planes file, typed here.

References are independent of the code under test: the 3D boxes come straight from the label
files (KITTI devkit corner formula), the camera from the calibration files, every expected
pixel map (flip, resize, AffineResize, camera rotation) is written out here from its
definition, and image content is checked by sampling the images.
"""

from __future__ import annotations

import copy
import math
import pickle
import random
import warnings
from pathlib import Path
from typing import Dict, List

import cv2
import numpy as np
import pytest
from data_helpers import KITTI_MINI, KITTI_ROOT
from mmcv.transforms import Compose
from mmdet3d.datasets import KittiDataset
from mmdet3d.registry import TRANSFORMS
from mmdet3d.utils import register_all_modules

import mogde_plugin.datasets.transforms as mt
from mogde_plugin.datasets.kitti_io import (
    read_calib_file,
    read_image_size,
    read_label_file,
    read_plane_file,
)

register_all_modules(init_default_scope=True)

KITTI = KITTI_ROOT / 'training'
CLASSES = KittiDataset.METAINFO['classes']
PLANE_FRAMES = sorted(p.stem for p in (KITTI / 'planes').glob('*.txt'))
#: frames with several objects (used by the per-instance checks): in kitti_mini with planes
FRAMES = (
    ['000006', '000008', '000009', '000217']
    if KITTI_MINI
    else ['000008', '000032', '000036', '000107']
)
#: frames without a planes file in either set (nominal-pose fallback)
NO_PLANE_FRAMES = ['000021', '000038']
#: the ground without a planes file: zero pitch and roll, camera 1.65 m above it (KITTI sign)
NOMINAL_PLANE = np.array([0.0, -1.0, 0.0, 1.65])
#: kitti_mini's training/planes/000008.txt, line 4 (a third-party LiDAR ground plane, a b c d),
#: typed here so that the planes-file case also runs on the embedded copy of frame 000008
PLANE_000008 = np.array([3.892676e-02, -9.991437e-01, -1.401704e-02, 1.760554])

LOAD = [
    dict(type='LoadImageFromFileMono3D'),
    dict(
        type='LoadAnnotations3D',
        with_bbox=True,
        with_label=True,
        with_attr_label=False,
        with_bbox_3d=True,
        with_label_3d=True,
        with_bbox_depth=True,
    ),
]


# ----------------------------------------------------------------------------- references
def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rot_y(a: float) -> np.ndarray:
    """KITTI devkit's rotation about y by rotation_y."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def pose_of_plane(plane: np.ndarray) -> Dict[str, float]:
    """docs/conventions.md: n = -(a, b, c)/|.| with n_y > 0, EL = n . X on the plane."""
    abc = np.asarray(plane[:3], dtype=np.float64)
    s = 1.0 if -abc[1] > 0 else -1.0
    n = -s * abc / np.linalg.norm(abc)
    height = s * plane[3] / np.linalg.norm(abc)
    pitch = math.degrees(math.atan2(n[2], n[1]))
    roll = math.degrees(math.atan2(-n[0], math.hypot(n[1], n[2])))
    return dict(pitch=pitch, roll=roll, height=float(height))


def normal_of_pose(pitch_deg: float, roll_deg: float) -> np.ndarray:
    return (rot_x(math.radians(pitch_deg)) @ rot_z(math.radians(roll_deg)))[:, 1]


def kitti_corners(box: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a KITTI box (x, y, z bottom centre, l, h, w, ry), devkit formula."""
    x, y, z, l, h, w, ry = box[:7]
    xc = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
    yc = np.array([0, 0, 0, 0, -h, -h, -h, -h])
    zc = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
    return (rot_y(ry) @ np.stack([xc, yc, zc])).T + np.array([x, y, z])


def project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) and depth (N,) of points (N, 3) through a 3x4 / 4x4 P."""
    p = np.concatenate([X, np.ones((len(X), 1))], axis=1) @ np.asarray(P)[:3].T
    return p[:, :2] / p[:, 2:3], p[:, 2]


def corner_box(P: np.ndarray, box: np.ndarray) -> np.ndarray:
    uv, _ = project(P, kitti_corners(box))
    return np.concatenate([uv.min(0), uv.max(0)])


def gravity(box: np.ndarray) -> np.ndarray:
    return np.array([box[0], box[1] - box[4] / 2, box[2]])


def warp(Hm: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = np.concatenate([uv, np.ones((len(uv), 1))], axis=1) @ Hm.T
    return p[:, :2] / p[:, 2:3]


def bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample an (H, W, C) image at float pixels (N, 2) (pixel centres at integers)."""
    img = img.astype(np.float64)
    u, v = uv[:, 0], uv[:, 1]
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = (u - u0)[:, None], (v - v0)[:, None]
    return (
        img[v0, u0] * (1 - a) * (1 - b)
        + img[v0, u0 + 1] * a * (1 - b)
        + img[v0 + 1, u0] * (1 - a) * b
        + img[v0 + 1, u0 + 1] * a * b
    )


def interior_grid(width: int, height: int, margin: int = 4, step: int = 3) -> np.ndarray:
    us, vs = np.meshgrid(
        np.arange(margin, width - margin, step), np.arange(margin, height - margin, step)
    )
    return np.stack([us.ravel(), vs.ravel()], 1).astype(np.float64)


def content_error(src: np.ndarray, dst: np.ndarray, pix_map: np.ndarray) -> np.ndarray:
    """|dst(q) - src(map^-1 q)| (bilinear) over dst pixels q whose source lies inside src.

    ``pix_map`` (3x3) maps source pixels to destination pixels: the warped image shows at q
    what the source shows at map^-1 q, i.e. ``dst(map p) = src(p)``.
    """
    h, w = src.shape[:2]
    q = interior_grid(dst.shape[1], dst.shape[0])
    p = warp(np.linalg.inv(pix_map), q)
    inside = (p[:, 0] > 0) & (p[:, 0] < w - 1) & (p[:, 1] > 0) & (p[:, 1] < h - 1)
    assert inside.sum() > 1000
    out = dst[q[inside, 1].astype(int), q[inside, 0].astype(int)].astype(np.float64)
    return np.abs(out - bilinear(src, p[inside]))


def shifted(pix_map: np.ndarray, du: float) -> np.ndarray:
    """The same map followed by a horizontal shift of du pixels (a wrong map, for controls)."""
    return np.array([[1.0, 0, du], [0, 1, 0], [0, 0, 1]]) @ pix_map


def plane_residual(plane: np.ndarray, X: np.ndarray) -> np.ndarray:
    plane = np.asarray(plane, dtype=np.float64)
    return (X @ plane[:3] + plane[3]) / np.linalg.norm(plane[:3])


# ----------------------------------------------------------------------------- data
def frame_reference(frame: str) -> dict:
    """The frame read straight from the KITTI files."""
    calib = read_calib_file(KITTI / 'calib' / f'{frame}.txt')
    P2 = np.eye(4)
    P2[:3] = calib['P2']
    boxes, bboxes, labels = [], [], []
    for obj in read_label_file(KITTI / 'label_2' / f'{frame}.txt'):
        if obj['type'] == 'DontCare':
            continue
        h, w, l = obj['dimensions']
        boxes.append([*obj['location'], l, h, w, obj['rotation_y']])
        bboxes.append(obj['bbox'])
        labels.append(CLASSES.index(obj['type']))
    plane_file = KITTI / 'planes' / f'{frame}.txt'
    plane = read_plane_file(plane_file) if plane_file.is_file() else None
    ground = plane if plane is not None else NOMINAL_PLANE
    height, width = read_image_size(KITTI / 'image_2' / f'{frame}.png')
    img = cv2.imread(str(KITTI / 'image_2' / f'{frame}.png'))
    return dict(
        P2=P2,
        boxes=np.array(boxes),
        bboxes=np.array(bboxes),
        labels=np.array(labels),
        plane=plane,
        ground=ground,
        width=width,
        height=height,
        img=img,
        calib=calib,
    )


def build_info(frame: str) -> dict:
    """An mmdet3d v2 KITTI info (fov_image_based layout) with a ground_pose from the plane."""
    ref = frame_reference(frame)
    calib = ref['calib']
    R0 = np.eye(4)
    R0[:3, :3] = calib['R0_rect']
    Tr = np.eye(4)
    Tr[:3] = calib['Tr_velo_to_cam']
    lidar2cam = R0 @ Tr
    instances = []
    for i, (box, bbox, label) in enumerate(zip(ref['boxes'], ref['bboxes'], ref['labels'])):
        uv, depth = project(ref['P2'], gravity(box)[None])
        instances.append(
            dict(
                bbox=[float(v) for v in bbox],
                bbox_label=int(label),
                bbox_3d=[float(v) for v in box],
                bbox_label_3d=int(label),
                depth=float(depth[0]),
                center_2d=[float(v) for v in uv[0]],
                truncated=0.0,
                occluded=0,
                alpha=0.0,
                score=0.0,
                index=i,
                group_id=i,
                difficulty=0,
            )
        )
    info = dict(
        sample_idx=int(frame),
        images=dict(
            CAM2=dict(
                img_path=f'{frame}.png',
                height=ref['height'],
                width=ref['width'],
                cam2img=ref['P2'].tolist(),
                lidar2cam=lidar2cam.tolist(),
                lidar2img=(ref['P2'] @ lidar2cam).tolist(),
            )
        ),
        lidar_points=dict(num_pts_feats=4, lidar_path=f'{frame}.bin'),
        instances=instances,
        cam_instances=dict(CAM2=copy.deepcopy(instances)),
    )
    if ref['plane'] is not None:
        info['ground_pose'] = dict(
            **pose_of_plane(ref['plane']), plane=ref['plane'].tolist(), source='planes'
        )
    return info


@pytest.fixture(scope='module')
def ann_file(tmp_path_factory) -> str:
    frames = sorted(set(FRAMES + NO_PLANE_FRAMES + PLANE_FRAMES))
    data = dict(
        metainfo=dict(categories={c: i for i, c in enumerate(CLASSES)}, dataset='kitti'),
        data_list=[build_info(f) for f in frames],
    )
    path = tmp_path_factory.mktemp('infos') / 'kitti_mini_infos.pkl'
    with open(path, 'wb') as f:
        pickle.dump(data, f)
    return str(path)


def make_dataset(ann_file: str, pipeline: List[dict], test_mode: bool = False) -> KittiDataset:
    return KittiDataset(
        data_root=str(KITTI),
        ann_file=ann_file,
        data_prefix=dict(img='image_2'),
        pipeline=pipeline,
        modality=dict(use_lidar=False, use_camera=True),
        load_type='fov_image_based',
        box_type_3d='Camera',
        test_mode=test_mode,
    )


@pytest.fixture(scope='module')
def dataset(ann_file) -> KittiDataset:
    return make_dataset(ann_file, [])


def index_of(ds: KittiDataset, frame: str) -> int:
    # (mmengine overwrites sample_idx with the dataset index)
    for i in range(len(ds)):
        if Path(ds.get_data_info(i)['img_path']).stem == frame:
            return i
    raise KeyError(frame)


def run(ds: KittiDataset, frame: str, transforms: List[dict], tag: bool = True) -> dict:
    """Load a frame through the dataset and run the transforms (no packing).

    With ``tag`` the instances are numbered in ``gt_labels_3d`` (0..N-1, label-file order
    without DontCare) so survivors can be matched to the label file after drops.
    """
    info = copy.deepcopy(ds.get_data_info(index_of(ds, frame)))
    info['box_type_3d'], info['box_mode_3d'] = ds.box_type_3d, ds.box_mode_3d
    results = Compose(LOAD)(info)
    if tag:
        results['gt_labels_3d'] = np.arange(len(results['gt_labels_3d']))
    return Compose(transforms)(results)


def boxes_of(results: dict) -> np.ndarray:
    return results['gt_bboxes_3d'].tensor.numpy().astype(np.float64)


def assert_consistent(results: dict, atol: float = 1e-2) -> None:
    """centres_2d / depths = projection of the gravity centres through input_cam2img."""
    P = results['input_cam2img']
    boxes = boxes_of(results)
    n = len(boxes)
    for key in ('gt_bboxes', 'gt_bboxes_labels', 'centers_2d', 'depths', 'gt_labels_3d'):
        assert len(results[key]) == n, key
    if n == 0:
        return
    uv, depth = project(P, np.stack([gravity(b) for b in boxes]))
    np.testing.assert_allclose(results['centers_2d'], uv, atol=atol)
    np.testing.assert_allclose(results['depths'], depth, atol=1e-4)


# ----------------------------------------------------------------------------- LoadGroundPose
def test_ground_pose_survives_kitti_dataset(tmp_path):
    """An info whose ground pose came from the planes file of 000008: KittiDataset passes it
    through to LoadGroundPose and the packed metas unchanged."""
    ref = frame_reference('000008')
    if ref['plane'] is not None:  # kitti_mini: the file itself
        np.testing.assert_array_equal(ref['plane'], PLANE_000008)
    ref['plane'] = PLANE_000008
    info = build_info('000008')
    info['ground_pose'] = dict(
        **pose_of_plane(PLANE_000008), plane=PLANE_000008.tolist(), source='planes'
    )
    ann_file = str(tmp_path / 'infos_000008.pkl')
    metainfo = dict(categories={c: i for i, c in enumerate(CLASSES)}, dataset='kitti')
    with open(ann_file, 'wb') as f:
        pickle.dump(dict(metainfo=metainfo, data_list=[info]), f)
    ds = make_dataset(ann_file, [])
    results = run(ds, '000008', [dict(type='LoadGroundPose', strict=True)])
    gp = results['ground_pose']
    expected = pose_of_plane(ref['plane'])
    assert gp['source'] == 'planes'
    for key in ('pitch', 'roll', 'height'):
        assert gp[key] == pytest.approx(expected[key], abs=1e-9)
    n = np.asarray(gp['plane'][:3])
    assert n[1] < 0 and np.linalg.norm(n) == pytest.approx(1.0)
    np.testing.assert_allclose(
        np.asarray(gp['plane']) * np.linalg.norm(ref['plane'][:3]), ref['plane'], atol=1e-9
    )
    np.testing.assert_array_equal(results['input_cam2img'], ref['P2'])
    # and through prepare_data with packing
    ds = make_dataset(
        ann_file,
        LOAD
        + [
            dict(type='LoadGroundPose'),
            dict(type='MoGDEPack3DDetInputs', keys=['img', 'gt_labels_3d']),
        ],
    )
    meta = ds[index_of(ds, '000008')]['data_samples'].metainfo
    assert meta['ground_pose']['pitch'] == pytest.approx(expected['pitch'])
    np.testing.assert_array_equal(meta['input_cam2img'], ref['P2'])
    np.testing.assert_array_equal(meta['img_warp'], np.eye(3))


def test_ground_pose_fallback_and_strict(dataset):
    transform = TRANSFORMS.build(dict(type='LoadGroundPose'))
    with pytest.warns(UserWarning, match='nominal'):
        results = run(dataset, NO_PLANE_FRAMES[0], [transform])
    assert results['ground_pose'] == dict(
        pitch=0.0, roll=0.0, height=1.65, plane=[0.0, -1.0, 0.0, 1.65], source='nominal'
    )
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # the second fallback is counted, not warned
        run(dataset, NO_PLANE_FRAMES[1], [transform])
    assert transform.num_fallbacks == 2
    with pytest.raises(KeyError, match=f'no ground_pose .*{NO_PLANE_FRAMES[0]}.png'):
        run(dataset, NO_PLANE_FRAMES[0], [dict(type='LoadGroundPose', strict=True)])


def test_ground_pose_inconsistent_plane_is_an_error(dataset):
    info = copy.deepcopy(dataset.get_data_info(index_of(dataset, FRAMES[1])))
    # the stored ground pose (kitti_mini's plane of the frame), else the nominal one
    info.setdefault(
        'ground_pose',
        dict(pitch=0.0, roll=0.0, height=1.65, plane=NOMINAL_PLANE.tolist(), source='nominal'),
    )
    info['ground_pose']['pitch'] += 0.5
    results = Compose(LOAD)(info)
    with pytest.raises(ValueError, match='inconsistent'):
        TRANSFORMS.build(dict(type='LoadGroundPose'))(results)
    info['ground_pose']['height'] = float('nan')
    with pytest.raises(ValueError, match='finite'):
        TRANSFORMS.build(dict(type='LoadGroundPose'))(Compose(LOAD)(info))


# ----------------------------------------------------------------------------- flip
@pytest.mark.parametrize('frame', FRAMES)
def test_flip_follows_image_content(dataset, frame):
    ref = frame_reference(frame)
    W = ref['width']
    results = run(
        dataset,
        frame,
        [
            dict(type='LoadGroundPose'),
            dict(type='MoGDERandomFlip3D', flip_ratio_bev_horizontal=1.0),
        ],
    )
    # image: mmcv.imflip, column j -> W - 1 - j
    np.testing.assert_array_equal(results['img'][:, ::-1], ref['img'])
    P = results['input_cam2img']
    assert P[0, 0] > 0 and P[0, 2] == pytest.approx(W - 1 - ref['P2'][0, 2])
    np.testing.assert_allclose(np.asarray(results['cam2img']), P)  # pixel_exact
    boxes = boxes_of(results)
    for k, box in enumerate(boxes):
        orig = ref['boxes'][results['gt_labels_3d'][k]]
        # projected corner box of the original, mirrored in the image
        b0 = corner_box(ref['P2'], orig)
        np.testing.assert_allclose(
            corner_box(P, box), [W - 1 - b0[2], b0[1], W - 1 - b0[0], b0[3]], atol=1e-3
        )
        c0, _ = project(ref['P2'], gravity(orig)[None])
        np.testing.assert_allclose(
            results['centers_2d'][k], [W - 1 - c0[0, 0], c0[0, 1]], atol=1e-3
        )
        x1, y1, x2, y2 = ref['bboxes'][results['gt_labels_3d'][k]]
        np.testing.assert_allclose(
            results['gt_bboxes'][k], [W - 1 - x2, y1, W - 1 - x1, y2], atol=1e-3
        )
    assert_consistent(results, atol=1e-3)
    # ground: roll flips, pitch and height stay, bottom centres keep their plane residual
    gp0 = pose_of_plane(ref['ground'])
    gp = results['ground_pose']
    assert gp['roll'] == pytest.approx(-gp0['roll'], abs=1e-9)
    assert gp['pitch'] == pytest.approx(gp0['pitch'], abs=1e-9)
    assert gp['height'] == pytest.approx(gp0['height'], abs=1e-9)
    res0 = plane_residual(ref['ground'], ref['boxes'][results['gt_labels_3d'], :3])
    np.testing.assert_allclose(plane_residual(gp['plane'], boxes[:, :3]), res0, atol=1e-5)


def test_stock_flip_is_inconsistent_with_p2_offset(dataset):
    """Why pixel_exact exists: the stock flip keeps P2's 4th column."""
    frame = '000008'
    ref = frame_reference(frame)
    W = ref['width']
    stock = run(dataset, frame, [dict(type='RandomFlip3D', flip_ratio_bev_horizontal=1.0)])
    same = run(
        dataset,
        frame,
        [dict(type='MoGDERandomFlip3D', flip_ratio_bev_horizontal=1.0, pixel_exact=False)],
    )
    # pixel_exact=False reproduces the stock outputs exactly
    for key in ('centers_2d', 'gt_bboxes', 'depths'):
        np.testing.assert_array_equal(same[key], stock[key])
    np.testing.assert_array_equal(np.asarray(same['cam2img']), np.asarray(stock['cam2img']))
    np.testing.assert_array_equal(boxes_of(same), boxes_of(stock))
    P = np.asarray(stock['cam2img'], dtype=np.float64)
    uv, z = project(P, np.stack([gravity(b) for b in boxes_of(stock)]))
    p4 = ref['P2'][:3, 3]
    # stock: centres W - u; projection through the stock cam2img is off by (2 p4x - W p4z) / z
    offset = (2 * p4[0] - W * p4[2]) / z
    np.testing.assert_allclose(uv[:, 0] - stock['centers_2d'][:, 0], offset, atol=1e-3)
    assert np.abs(offset).max() > 2.0  # several pixels for the near cars of this frame
    # input_cam2img follows the image even with pixel_exact=False; centres are 1 px off
    uv_in, _ = project(same['input_cam2img'], np.stack([gravity(b) for b in boxes_of(same)]))
    np.testing.assert_allclose(uv_in[:, 0], same['centers_2d'][:, 0] - 1, atol=1e-3)


# ----------------------------------------------------------------------------- AffineResize
def affine_reference(center: np.ndarray, size: np.ndarray, out_w: int, out_h: int) -> np.ndarray:
    """SMOKE's warp: the centre goes to the output centre, width size[0] to out_w."""
    s = out_w / float(size[0])
    return np.array(
        [[s, 0, out_w / 2 - s * center[0]], [0, s, out_h / 2 - s * center[1]], [0, 0, 1]]
    )


def embed(T: np.ndarray) -> np.ndarray:
    E = np.eye(4)
    E[:3, :3] = T
    return E


@pytest.mark.parametrize('shift', [False, True])
@pytest.mark.parametrize('frame', FRAMES)
def test_affine_resize(dataset, frame, shift):
    ref = frame_reference(frame)
    random.seed(int(frame) + 7)  # RandomShiftScale draws from python's random
    pipeline = [dict(type='LoadGroundPose')]
    if shift:
        pipeline.append(dict(type='RandomShiftScale', shift_scale=(0.2, 0.4), aug_prob=1.0))
    pipeline.append(dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4))
    results = run(dataset, frame, pipeline)
    if shift:
        center, size = results['center'], results['size']
    else:
        center = np.array([ref['width'] / 2, ref['height'] / 2])
        size = np.array([ref['width'], ref['height']])
    T = affine_reference(center, size, 1280, 384)
    assert results['img'].shape[:2] == (384, 1280)
    np.testing.assert_allclose(results['input_cam2img'], embed(T) @ ref['P2'], rtol=1e-6, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(results['cam2img']), ref['P2'])  # SMOKE: unchanged
    np.testing.assert_allclose(results['trans_mat'], np.diag([0.25, 0.25, 1]) @ T, atol=1e-4)
    np.testing.assert_allclose(results['img_warp'], T, atol=1e-4)
    P = results['input_cam2img']
    for k, box in enumerate(boxes_of(results)):
        orig = ref['boxes'][results['gt_labels_3d'][k]]
        b0 = corner_box(ref['P2'], orig).reshape(2, 2)
        np.testing.assert_allclose(corner_box(P, box), warp(T, b0).ravel(), atol=2e-3)
        c0, _ = project(ref['P2'], gravity(orig)[None])
        np.testing.assert_allclose(results['centers_2d'][k], warp(T, c0)[0], atol=2e-3)
    assert_consistent(results)
    # instances whose centre leaves the 1280x384 input are dropped everywhere (stock rule)
    c_all, _ = project(ref['P2'], np.stack([gravity(b) for b in ref['boxes']]))
    c_all = warp(T, c_all)
    kept = (c_all[:, 0] > 0) & (c_all[:, 0] < 1280) & (c_all[:, 1] > 0) & (c_all[:, 1] < 384)
    np.testing.assert_array_equal(results['gt_labels_3d'], np.flatnonzero(kept))
    # image content: out(T p) = in(p)
    err = content_error(ref['img'], results['img'], T)
    assert err.mean() < 0.5 and err.max() <= 8  # cv2: 1/32 px coordinates, fixed point
    assert content_error(ref['img'], results['img'], shifted(T, 0.5)).mean() > 4 * err.mean()
    # the ground does not change
    gp0 = pose_of_plane(ref['ground'])
    assert results['ground_pose']['pitch'] == pytest.approx(gp0['pitch'])
    res0 = plane_residual(ref['ground'], ref['boxes'][results['gt_labels_3d'], :3])
    res = plane_residual(results['ground_pose']['plane'], boxes_of(results)[:, :3])
    np.testing.assert_allclose(res, res0, atol=1e-5)


def test_affine_resize_matches_stock(dataset):
    random.seed(3)
    a = run(
        dataset,
        FRAMES[3],
        [
            dict(type='RandomShiftScale', shift_scale=(0.2, 0.4), aug_prob=1.0),
            dict(type='AffineResize', img_scale=(1280, 384), down_ratio=4),
        ],
    )
    random.seed(3)
    b = run(
        dataset,
        FRAMES[3],
        [
            dict(type='RandomShiftScale', shift_scale=(0.2, 0.4), aug_prob=1.0),
            dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4),
        ],
    )
    np.testing.assert_array_equal(a['img'], b['img'])
    for key in ('centers_2d', 'gt_bboxes', 'depths', 'trans_mat', 'gt_labels_3d'):
        np.testing.assert_array_equal(a[key], b[key])
    np.testing.assert_array_equal(boxes_of(a), boxes_of(b))


# ----------------------------------------------------------------------------- resize
def scale_reference(sx: float, sy: float) -> np.ndarray:
    """cv2.resize maps pixel centres u' = s (u + 0.5) - 0.5."""
    return np.array([[sx, 0, (sx - 1) / 2], [0, sy, (sy - 1) / 2], [0, 0, 1]])


@pytest.mark.parametrize(
    'cfg',
    [
        dict(type='MoGDEResize3D', scale=(640, 192), keep_ratio=False),
        dict(
            type='MoGDERandomResize3D', scale=(1280, 384), ratio_range=(0.4, 1.2), keep_ratio=True
        ),
    ],
)
def test_resize(dataset, cfg):
    frame = FRAMES[3]
    ref = frame_reference(frame)
    np.random.seed(5)
    results = run(dataset, frame, [dict(type='LoadGroundPose'), cfg])
    h1, w1 = results['img'].shape[:2]
    T = scale_reference(w1 / ref['width'], h1 / ref['height'])
    np.testing.assert_allclose(results['input_cam2img'], embed(T) @ ref['P2'], rtol=1e-9)
    np.testing.assert_allclose(np.asarray(results['cam2img']), results['input_cam2img'], rtol=1e-6)
    P = results['input_cam2img']
    for k, box in enumerate(boxes_of(results)):
        orig = ref['boxes'][results['gt_labels_3d'][k]]
        b0 = corner_box(ref['P2'], orig).reshape(2, 2)
        np.testing.assert_allclose(corner_box(P, box), warp(T, b0).ravel(), atol=1e-3)
        x1, y1, x2, y2 = ref['bboxes'][results['gt_labels_3d'][k]]
        expect = warp(T, np.array([[x1, y1], [x2, y2]])).ravel()
        expect[[0, 2]] = expect[[0, 2]].clip(0, w1 - 1)
        expect[[1, 3]] = expect[[1, 3]].clip(0, h1 - 1)
        np.testing.assert_allclose(results['gt_bboxes'][k], expect, atol=1e-3)
    assert_consistent(results, atol=1e-3)
    # cv2 bilinear resize = sampling the source at T^-1 q (pixel-centre convention)
    err = content_error(ref['img'], results['img'], T)
    assert err.mean() < 0.5 and err.max() <= 8  # cv2: 1/32 px coordinates, fixed point
    no_half = np.diag([T[0, 0], T[1, 1], 1.0])  # u' = s u, what the stock cam2img assumes
    assert content_error(ref['img'], results['img'], no_half).mean() > 4 * err.mean()


# ----------------------------------------------------------------------------- camera pose
def rotation_reference(gp: dict, dp: float, dr: float) -> np.ndarray:
    """R = A(p + dp, r + dr) A(p, r)^T with A = R_x(pitch) R_z(roll) (conventions)."""
    A0 = rot_x(math.radians(gp['pitch'])) @ rot_z(math.radians(gp['roll']))
    A1 = rot_x(math.radians(gp['pitch'] + dp)) @ rot_z(math.radians(gp['roll'] + dr))
    return A1 @ A0.T


def angle_of(R: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))


@pytest.mark.parametrize('frame', FRAMES)
def test_random_camera_pose(dataset, frame):
    ref = frame_reference(frame)
    P2 = ref['P2']
    K, t = P2[:3, :3], np.linalg.solve(P2[:3, :3], P2[:3, 3])
    width, height = ref['width'], ref['height']

    # replace the hand-labelled 2D boxes by the projected corner boxes (independent reference)
    def set_corner_boxes(results: dict) -> dict:
        results['gt_bboxes'] = (
            np.stack([corner_box(P2, ref['boxes'][i]) for i in results['gt_labels_3d']])
            .clip([0, 0, 0, 0], [width - 1, height - 1, width - 1, height - 1])
            .astype(np.float32)
        )
        return results

    info = copy.deepcopy(dataset.get_data_info(index_of(dataset, frame)))
    info['box_type_3d'], info['box_mode_3d'] = dataset.box_type_3d, dataset.box_mode_3d
    results = Compose(LOAD)(info)
    results['gt_labels_3d'] = np.arange(len(results['gt_labels_3d']))
    results = set_corner_boxes(TRANSFORMS.build(dict(type='LoadGroundPose'))(results))
    transform = TRANSFORMS.build(dict(type='RandomCameraPose', pitch=3.0, roll=3.0, seed=11))
    results = transform(results)

    dp, dr = results['cam_pose_delta']
    assert (dp, dr) != (0.0, 0.0)
    gp0 = pose_of_plane(ref['ground'])
    R = rotation_reference(gp0, dp, dr)
    np.testing.assert_allclose(results['cam_rotation'], R, atol=1e-12)
    H = K @ R @ np.linalg.inv(K)
    np.testing.assert_allclose(results['img_warp'], H, atol=1e-9)
    np.testing.assert_array_equal(results['input_cam2img'], P2)
    # ground pose: exactly the drawn deltas; plane rotated about the camera centre -t
    gp = results['ground_pose']
    assert gp['pitch'] == pytest.approx(gp0['pitch'] + dp, abs=1e-9)
    assert gp['roll'] == pytest.approx(gp0['roll'] + dr, abs=1e-9)
    n0, n1 = normal_of_pose(gp0['pitch'], gp0['roll']), normal_of_pose(gp['pitch'], gp['roll'])
    np.testing.assert_allclose(n1, R @ n0, atol=1e-12)
    # image content: warped(H p) = original(p)
    err = content_error(ref['img'], results['img'], H)
    assert err.mean() < 0.5 and err.max() <= 8  # cv2: 1/32 px coordinates, fixed point
    assert content_error(ref['img'], results['img'], np.eye(3)).mean() > 4 * err.mean()
    assert content_error(ref['img'], results['img'], shifted(H, 0.5)).mean() > 4 * err.mean()
    # instances
    P = results['input_cam2img']
    boxes = boxes_of(results)
    tags = results['gt_labels_3d']
    assert len(tags) >= 1
    theta = angle_of(R)
    for k, box in enumerate(boxes):
        orig = ref['boxes'][tags[k]]
        exact = (R @ (kitti_corners(orig) + t).T).T - t  # the exactly rotated corners
        g_exact = R @ (gravity(orig) + t) - t
        np.testing.assert_allclose(gravity(box), g_exact, atol=1e-4)
        c0, _ = project(P2, gravity(orig)[None])
        np.testing.assert_allclose(results['centers_2d'][k], warp(H, c0)[0], atol=1e-2)
        # the yaw-only box differs from the exact one by the dropped tilt: a rotation Q
        O_exact = R @ rot_y(orig[6])
        Q = O_exact @ rot_y(box[6]).T
        assert angle_of(Q) <= theta + theta**2  # the dropped tilt: the rotation angle, to 2nd order
        rho = 0.5 * np.linalg.norm(orig[3:6])
        delta = 2 * math.sin(angle_of(Q) / 2) * rho + 1e-4
        assert np.abs(kitti_corners(box) - exact).max() <= delta
        # 2D box ('box3d' mode, reference = corner box): the projected corner box of the new
        # box, and within the projected tilt bound of the exactly rotated corner box
        uv_new, z_new = project(P, kitti_corners(box))
        mine = np.concatenate([uv_new.min(0), uv_new.max(0)])
        mine = mine.clip([0, 0, 0, 0], [width - 1, height - 1, width - 1, height - 1])
        np.testing.assert_allclose(results['gt_bboxes'][k], mine, atol=2e-2)
        uv_ex = warp(H, project(P2, kitti_corners(orig))[0])
        ex = np.concatenate([uv_ex.min(0), uv_ex.max(0)]).clip(
            [0, 0, 0, 0], [width - 1, height - 1, width - 1, height - 1]
        )
        px = delta * (K[0, 0] + np.abs(uv_new - K[:2, 2]).max()) / (z_new.min() - delta)
        assert np.abs(results['gt_bboxes'][k] - ex).max() <= px + 2e-2
        # ground: the exactly rotated bottom centre keeps its residual; the stored (upright)
        # box's bottom centre is g' + h/2 e_y instead of g' + h/2 R e_y, which changes the
        # residual (KITTI sign: EL - n . X) by -h/2 (n'_y - n_y) (n' = R n, n' . R e_y = n_y)
        r0 = plane_residual(ref['ground'], orig[None, :3])[0]
        b_exact = R @ (orig[:3] + t) - t
        assert plane_residual(gp['plane'], b_exact[None])[0] == pytest.approx(r0, abs=1e-6)
        r1 = plane_residual(gp['plane'], box[None, :3])[0]
        assert r1 - r0 == pytest.approx(-orig[4] / 2 * (n1[1] - n0[1]), abs=2e-5)
    assert_consistent(results)
    assert np.all(results['gt_bboxes'][:, 2] > results['gt_bboxes'][:, 0])


@pytest.mark.parametrize('bbox_mode', ['box3d', 'homography'])
def test_camera_pose_drops_consistently(dataset, bbox_mode):
    """A large roll pushes objects out of the image: every per-instance array loses them."""
    frame = '000008'
    ref = frame_reference(frame)
    kept_any = False
    dropped_any = False
    for seed in range(6):
        results = run(
            dataset,
            frame,
            [
                dict(type='LoadGroundPose'),
                dict(
                    type='RandomCameraPose',
                    pitch=25.0,
                    roll=25.0,
                    dist='uniform',
                    seed=seed,
                    bbox_mode=bbox_mode,
                ),
            ],
        )
        n = len(results['gt_labels_3d'])
        assert_consistent(results)
        dropped_any |= n < len(ref['boxes'])
        kept_any |= n > 0
        bb = results['gt_bboxes']
        assert np.all((bb[:, 2] > bb[:, 0]) & (bb[:, 3] > bb[:, 1]))
        assert np.all(bb[:, [0, 2]] <= ref['width'] - 1) and np.all(bb >= 0)
    assert dropped_any and kept_any


def test_camera_pose_determinism_and_distribution(dataset):
    cfg = dict(type='LoadGroundPose'), dict(type='RandomCameraPose', pitch=2.0, roll=1.0, seed=3)
    a = run(dataset, FRAMES[2], list(cfg))
    b = run(dataset, FRAMES[2], list(cfg))
    np.testing.assert_array_equal(a['img'], b['img'])
    np.testing.assert_array_equal(boxes_of(a), boxes_of(b))
    assert a['cam_pose_delta'] == b['cam_pose_delta']
    c = run(dataset, '000008', list(cfg))
    assert c['cam_pose_delta'] != a['cam_pose_delta']
    other_seed = run(dataset, FRAMES[2], [cfg[0], dict(cfg[1], seed=4)])
    assert other_seed['cam_pose_delta'] != a['cam_pose_delta']
    # the per-image draws: N(0, 2^2) and N(0, 1^2) degrees
    t = TRANSFORMS.build(cfg[1])
    d = np.array([t.draw(f'{i:06d}.png')[1:] for i in range(4000)])
    np.testing.assert_allclose(d.std(axis=0), [2.0, 1.0], rtol=0.05)
    np.testing.assert_allclose(d.mean(axis=0), [0.0, 0.0], atol=0.1)
    u = TRANSFORMS.build(dict(type='RandomCameraPose', pitch=3.0, roll=1.5, dist='uniform', seed=0))
    d = np.array([u.draw(f'{i:06d}.png')[1:] for i in range(4000)])
    assert np.all(np.abs(d) <= [3.0, 1.5])
    np.testing.assert_allclose(d.std(axis=0), np.array([3.0, 1.5]) / math.sqrt(3), rtol=0.05)
    p = TRANSFORMS.build(dict(type='RandomCameraPose', prob=0.3, seed=0))
    applied = np.array([p.draw(f'{i:06d}.png')[0] for i in range(4000)])
    assert applied.mean() == pytest.approx(0.3, abs=0.03)
    with pytest.raises(KeyError, match='img_path'):
        t.draw(None)
    # keyed on the file name only: the same image gets the same draw under any path / split
    assert t.draw(f'/elsewhere/{FRAMES[2]}.png')[1:] == a['cam_pose_delta']


# ----------------------------------------------------------------------------- chains, packing
def test_smoke_chain(dataset):
    """flip -> camera pose -> shift/scale -> AffineResize, against the composed pixel maps."""
    frame = FRAMES[3]
    ref = frame_reference(frame)
    W = ref['width']
    random.seed(1)
    results = run(
        dataset,
        frame,
        [
            dict(type='LoadGroundPose'),
            dict(type='MoGDERandomFlip3D', flip_ratio_bev_horizontal=1.0),
            dict(type='RandomCameraPose', pitch=2.0, roll=2.0, seed=5),
            dict(type='RandomShiftScale', shift_scale=(0.2, 0.4), aug_prob=1.0),
            dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4),
        ],
    )
    F = np.array([[-1.0, 0, W - 1], [0, 1, 0], [0, 0, 1]])
    Mx = np.diag([-1.0, 1, 1])
    K, t = ref['P2'][:3, :3], np.linalg.solve(ref['P2'][:3, :3], ref['P2'][:3, 3])
    Kf = F @ K @ Mx
    gp0 = pose_of_plane(ref['ground'])
    gp_flipped = dict(pitch=gp0['pitch'], roll=-gp0['roll'])
    dp, dr = results['cam_pose_delta']
    R = rotation_reference(gp_flipped, dp, dr)
    H = Kf @ R @ np.linalg.inv(Kf)
    T = affine_reference(results['center'], results['size'], 1280, 384)
    total = T @ H @ F
    np.testing.assert_allclose(results['img_warp'], total, rtol=1e-6, atol=1e-6)
    Pf = np.eye(4)
    Pf[:3, :3], Pf[:3, 3] = Kf, Kf @ (Mx @ t)
    np.testing.assert_allclose(results['input_cam2img'], embed(T) @ Pf, rtol=1e-6, atol=1e-4)
    for k in range(len(results['gt_labels_3d'])):
        c0, _ = project(ref['P2'], gravity(ref['boxes'][results['gt_labels_3d'][k]])[None])
        np.testing.assert_allclose(results['centers_2d'][k], warp(total, c0)[0], atol=2e-2)
    assert_consistent(results)
    # two resamplings (warpPerspective, then warpAffine): bilinear-of-bilinear tolerance
    err = content_error(ref['img'], results['img'], total)
    assert err.mean() < 3.0
    assert content_error(ref['img'], results['img'], shifted(total, 1.0)).mean() > 2 * err.mean()
    gp = results['ground_pose']
    assert gp['pitch'] == pytest.approx(gp0['pitch'] + dp, abs=1e-9)
    assert gp['roll'] == pytest.approx(-gp0['roll'] + dr, abs=1e-9)


SMOKE_TRAIN = LOAD + [
    dict(type='LoadGroundPose'),
    dict(type='MoGDERandomFlip3D', flip_ratio_bev_horizontal=0.5),
    dict(type='RandomCameraPose', pitch=1.0, roll=1.0, prob=0.5),
    dict(type='RandomShiftScale', shift_scale=(0.2, 0.4), aug_prob=0.3),
    dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4),
    dict(type='PhotoMetricDistortion3D'),
    dict(
        type='MoGDEPack3DDetInputs',
        keys=[
            'img',
            'gt_bboxes',
            'gt_bboxes_labels',
            'gt_bboxes_3d',
            'gt_labels_3d',
            'centers_2d',
            'depths',
        ],
    ),
]
GUPNET_TRAIN = LOAD + [
    dict(type='LoadGroundPose'),
    dict(type='MoGDERandomFlip3D', flip_ratio_bev_horizontal=0.5),
    dict(type='RandomCameraPose', pitch=1.0, roll=1.0, prob=0.5),
    dict(type='MoGDERandomResize3D', scale=(1280, 384), ratio_range=(0.6, 1.4), keep_ratio=True),
    dict(
        type='MoGDEPack3DDetInputs',
        keys=[
            'img',
            'gt_bboxes',
            'gt_bboxes_labels',
            'gt_bboxes_3d',
            'gt_labels_3d',
            'centers_2d',
            'depths',
        ],
    ),
]


@pytest.mark.parametrize('pipeline', [SMOKE_TRAIN, GUPNET_TRAIN], ids=['smoke', 'gupnet'])
def test_train_pipelines_pack(ann_file, pipeline):
    ds = make_dataset(ann_file, pipeline)
    np.random.seed(0)
    random.seed(0)
    for frame in FRAMES[:2]:
        sample = ds[index_of(ds, frame)]
        meta = sample['data_samples'].metainfo
        gt = sample['data_samples'].gt_instances_3d
        P = meta['input_cam2img']
        boxes = gt.bboxes_3d.tensor.numpy().astype(np.float64)
        uv, _ = project(P, np.stack([gravity(b) for b in boxes]))
        np.testing.assert_allclose(gt.centers_2d.numpy(), uv, atol=2e-2)
        assert set(mt.MOGDE_META_KEYS) <= set(meta)
        assert sample['inputs']['img'].shape[1:] == meta['img_shape'][:2]


def test_test_pipeline_with_perturbation(ann_file):
    pipeline = [
        dict(type='LoadImageFromFileMono3D'),
        dict(type='LoadGroundPose'),
        dict(type='RandomCameraPose', pitch=2.0, roll=2.0, seed=2022),
        dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4),
        dict(type='MoGDEPack3DDetInputs', keys=['img']),
    ]
    ds = make_dataset(ann_file, pipeline, test_mode=True)
    i = index_of(ds, FRAMES[0])
    m1, m2 = ds[i]['data_samples'].metainfo, ds[i]['data_samples'].metainfo
    assert m1['cam_pose_delta'] == m2['cam_pose_delta'] != (0.0, 0.0)
    np.testing.assert_array_equal(m1['cam_rotation'], m2['cam_rotation'])
    # eval_ann_info is the ORIGINAL ground truth (KittiMetric even rereads the ann file)
    ann = ds[i]['data_samples'].eval_ann_info
    ref = frame_reference(FRAMES[0])
    np.testing.assert_allclose(ann['gt_bboxes_3d'].tensor.numpy(), ref['boxes'], atol=1e-5)


def test_untracked_transforms_are_errors(dataset):
    with pytest.raises(RuntimeError, match='MoGDEAffineResize'):
        run(
            dataset,
            '000008',
            [
                dict(type='LoadGroundPose'),
                dict(type='AffineResize', img_scale=(1280, 384), down_ratio=4),
                dict(type='MoGDEPack3DDetInputs', keys=['img']),
            ],
        )
    with pytest.raises(RuntimeError, match='changed'):
        run(
            dataset,
            '000008',
            [
                dict(type='LoadGroundPose'),
                dict(type='RandomFlip3D', flip_ratio_bev_horizontal=1.0),
                dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4),
            ],
        )
    with pytest.raises(RuntimeError, match='must start on the loaded image'):
        run(
            dataset,
            '000008',
            [
                dict(type='RandomFlip3D', flip_ratio_bev_horizontal=1.0),
                dict(type='LoadGroundPose'),
            ],
        )
    # without LoadGroundPose the bookkeeping starts at the first MoGDE transform
    results = run(
        dataset, '000008', [dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4)]
    )
    assert_consistent(results)
