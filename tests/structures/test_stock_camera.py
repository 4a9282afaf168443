"""The network-input camera derived from the records of mmdet3d's stock transforms.

References: hand-worked matrices (resize u' = s (u + 0.5) - 0.5, flip u' = W - 1 - u with the
scene and the camera offset mirrored, AffineResize's own centre / width recipe), the MoGDE
twin of each stock chain run on the same draw (its tracked ``input_cam2img``), and mmdet3d's
own ``centers_2d`` (the converter's projected 3D centres, moved by mmdet3d's transforms).
"""

from __future__ import annotations

import copy
import random

import numpy as np
import pytest
from mmdet3d.utils import register_all_modules
from mmengine.hub import get_config

import mogde_plugin  # noqa: F401  (registers the transforms)
from mogde_plugin.structures.camera import network_input_cam2img

register_all_modules(init_default_scope=True)

F, CX, CY = 700.0, 600.0, 180.0
T_OFF = np.array([0.06, -0.002, 0.003])  # camera offset t of P = [K | K t]
K0 = np.array([[F, 0.0, CX], [0.0, F, CY], [0.0, 0.0, 1.0]])
P0 = np.concatenate([K0, (K0 @ T_OFF)[:, None]], axis=1)  # (3, 4)
ORI = (376, 1242)  # (H, W) of the loaded image
GARBAGE = np.array([[1.0, 0.0, 5.0, 0.0], [0.0, 1.0, 5.0, 0.0], [0.0, 0.0, 1.0, 0.0]])


def P_of(fx: float, fy: float, cx: float, cy: float, t: np.ndarray) -> np.ndarray:
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return np.concatenate([K, (K @ t)[:, None]], axis=1)


def meta(**kw) -> dict:
    return dict(img_path='000008.png', sample_idx=8, ori_shape=ORI, **kw)


# ------------------------------------------------------------------- hand-worked records
def test_resize_then_flip_from_ori_cam2img_hand_worked():
    m = meta(
        ori_cam2img=P0.tolist(),
        cam2img=GARBAGE,  # rewritten in place by the stock transforms: never read
        img_shape=(188, 621),
        scale_factor=(0.5, 0.5),
        flip=True,
        pcd_horizontal_flip=True,
    )
    # resize: f 350, c = 0.5 (c + 0.5) - 0.5 = (299.75, 89.75); flip at W = 621:
    # c_x = 620 - 299.75 = 320.25; the scene and t mirrored: t_x -> -t_x
    expected = P_of(350.0, 350.0, 320.25, 89.75, T_OFF * [-1.0, 1.0, 1.0])
    np.testing.assert_allclose(network_input_cam2img(m), expected, rtol=0, atol=1e-12)


def test_loaded_camera_from_lidar2img_when_cam2img_was_rewritten():
    c, s = np.cos(0.3), np.sin(0.3)
    lidar2cam = np.array(
        [[0.0, -1.0, 0.0, 0.1], [c, 0.0, -s, -0.2], [s, 0.0, c, 0.3], [0, 0, 0, 1]]
    )
    P44 = np.vstack([P0, [0.0, 0.0, 0.0, 1.0]])
    m = meta(
        cam2img=GARBAGE,
        lidar2img=(P44 @ lidar2cam).tolist(),
        lidar2cam=lidar2cam.tolist(),
        img_shape=ORI,
        flip=True,
        pcd_horizontal_flip=True,
    )
    P = network_input_cam2img(m)
    assert P.shape == (4, 4)
    expected = P_of(F, F, ORI[1] - 1 - CX, CY, T_OFF * [-1.0, 1.0, 1.0])
    np.testing.assert_allclose(P[:3], expected, rtol=0, atol=1e-9)


def test_crop_offset_hand_worked():
    m = meta(ori_cam2img=P0, cam2img=GARBAGE, img_shape=(300, 1000), img_crop_offset=[30, 50])
    np.testing.assert_allclose(
        network_input_cam2img(m), P_of(F, F, CX - 30, CY - 50, T_OFF), rtol=0, atol=1e-12
    )


def _stock_trans_mat(center, width, out_w, out_h) -> np.ndarray:
    """AffineResize's matrix written out: scale out_w / width, centre -> output centre."""
    s = out_w / width
    T = [[s, 0.0, out_w / 2 - s * center[0]], [0.0, s, out_h / 2 - s * center[1]], [0, 0, 1]]
    return np.asarray(T, dtype=np.float32)


@pytest.mark.parametrize('flip', [False, True])
def test_affine_resize_from_trans_mat_and_down_ratio_hand_worked(flip):
    ori = (375, 1242)
    centre, width = (621.0 + 40.0, 187.5 - 20.0), 1242 * 0.8  # a shifted and scaled draw
    trans_mat = _stock_trans_mat(centre, width, 1280 // 4, 384 // 4)
    m = dict(
        cam2img=GARBAGE if flip else P0,
        ori_cam2img=P0,
        ori_shape=ori,
        img_shape=(384, 1280, 3),
        trans_mat=trans_mat,
        affine_aug=True,
        flip=flip,
        pcd_horizontal_flip=flip,
    )
    s = 1280 / width
    T = np.array([[s, 0.0, 640 - s * centre[0]], [0.0, s, 192 - s * centre[1]], [0, 0, 1]])
    cx, t = (ori[1] - 1 - CX, T_OFF * [-1.0, 1.0, 1.0]) if flip else (CX, T_OFF)
    K = T @ np.array([[F, 0.0, cx], [0.0, F, CY], [0.0, 0.0, 1.0]])
    expected = np.concatenate([K, (K @ t)[:, None]], axis=1)
    # trans_mat is float32, as AffineResize stores it
    np.testing.assert_allclose(network_input_cam2img(m, down_ratio=4), expected, atol=2e-3)
    with pytest.raises(KeyError, match=r"trans_mat \(AffineResize\).*'down_ratio'.*input_cam2img"):
        network_input_cam2img(m)


def test_down_ratio_is_checked_against_an_unaugmented_trans_mat():
    trans_mat = _stock_trans_mat((621.0, 187.5), 1242, 1280 // 4, 384 // 4)
    m = meta(cam2img=P0, img_shape=(384, 1280), trans_mat=trans_mat, affine_aug=False)
    m['ori_shape'] = (375, 1242)
    network_input_cam2img(m, down_ratio=4)
    with pytest.raises(ValueError, match=r'000008\.png.*down_ratio 2 does not match trans_mat'):
        network_input_cam2img(m, down_ratio=2)


@pytest.mark.parametrize(
    'records, reason',
    [
        (dict(flip=True), 'pcd_horizontal_flip is not True'),
        (dict(flip=False, pcd_horizontal_flip=True), 'the image was not'),
        (dict(flip=True, pcd_horizontal_flip=True, flip_direction='vertical'), 'not horizontal'),
        (dict(pcd_vertical_flip=True), 'no image counterpart'),
        (dict(img_shape=(384, 1248)), 'without a record'),
        (dict(img_crop_offset=[10, 0], trans_mat=np.eye(3)), 'not recorded'),
        (dict(trans_mat=[np.eye(3), np.eye(3)]), 'a list'),
        (dict(scale_factor=(0.5, 0.5), img_shape=(188, 621)), "'ori_cam2img'"),
    ],
)
def test_what_the_records_cannot_determine_is_a_key_error(records, reason):
    m = meta(cam2img=P0, img_shape=ORI)
    if 'scale_factor' not in records:
        m['ori_cam2img'] = P0
    m.update(records)
    with pytest.raises(KeyError) as err:
        network_input_cam2img(m, 3, down_ratio=4)
    text = str(err.value)
    assert reason in text and '000008.png' in text and 'batch index 3' in text
    assert "'input_cam2img'" in text


def test_input_cam2img_still_wins_and_cam2img_of_an_unmoved_image():
    moved = meta(input_cam2img=P0, cam2img=GARBAGE, flip=True, img_shape=ORI)
    np.testing.assert_array_equal(network_input_cam2img(moved), P0)
    np.testing.assert_array_equal(network_input_cam2img(meta(cam2img=P0, img_shape=ORI)), P0)


# ---------------------------------------------------------- real frames, real mmdet3d chains
SMOKE = 'mmdet3d::smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py'
PGD = 'mmdet3d::pgd/pgd_r101-caffe_fpn_head-gn_4xb3-4x_kitti-mono3d.py'
#: each stock geometric transform and its MoGDE twin
TWINS = {
    'RandomFlip3D': 'MoGDERandomFlip3D',
    'AffineResize': 'MoGDEAffineResize',
    'mmdet.Resize': 'MoGDEResize3D',
    'Resize3D': 'MoGDEResize3D',
}
#: mmdet3d's centers_2d minus the exact projection: 0, or, after a stock flip (u' = W - u),
#: 1 px times the scale of a later AffineResize; within this tolerance (px)
CENTRE_ATOL = 2e-3


def _pipeline(config: str, name: str, flip: float, shift: float) -> list:
    pipeline = copy.deepcopy(get_config(config)[name])
    for t in pipeline:
        if t['type'] == 'RandomFlip3D':
            t['flip_ratio_bev_horizontal'] = flip
        if t['type'] == 'RandomShiftScale':
            t['aug_prob'] = shift
    return pipeline


def _waymo_style(flip: float) -> list:
    """A stock chain with Resize3D (it also scales cam2img and centers_2d) before the flip."""
    pipeline = _pipeline(PGD, 'train_pipeline', flip, 0.0)
    i = next(i for i, t in enumerate(pipeline) if t['type'] == 'mmdet.Resize')
    pipeline[i] = dict(type='Resize3D', scale=(621, 188), keep_ratio=True)
    return pipeline


def _with_stock_ground_pose(pipeline: list) -> list:
    pack = pipeline[-1]
    assert pack['type'] == 'Pack3DDetInputs'
    meta_keys = pack.get('meta_keys', mogde_plugin.datasets.transforms.STOCK_META_KEYS)
    packed = dict(pack, meta_keys=tuple(meta_keys) + ('ground_pose',))
    return pipeline[:-1] + [dict(type='LoadStockGroundPose', strict=True), packed]


def _twin(pipeline: list) -> list:
    out = []
    for t in pipeline[:-1]:  # the twin's results are read before packing
        out.append(dict(t, type=TWINS.get(t['type'], t['type'])))
        if t['type'] == 'LoadImageFromFileMono3D':
            out.append(dict(type='LoadGroundPose', strict=True))
    return out


def _project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    p = np.concatenate([X, np.ones((len(X), 1))], axis=1) @ np.asarray(P)[:3].T
    return p[:, :2] / p[:, 2:3]


CHAINS = [
    pytest.param(
        SMOKE, 'train_pipeline', flip, shift, id=f'smoke-train-flip{flip:g}-shift{shift:g}'
    )
    for flip in (0.0, 1.0)
    for shift in (0.0, 1.0)
] + [
    pytest.param(SMOKE, 'test_pipeline', 0.0, 0.0, id='smoke-test'),
    pytest.param(PGD, 'train_pipeline', 0.0, 0.0, id='pgd-train-flip0'),
    pytest.param(PGD, 'train_pipeline', 1.0, 0.0, id='pgd-train-flip1'),
    pytest.param(PGD, 'test_pipeline', 0.0, 0.0, id='pgd-test'),
    pytest.param(None, 'waymo-style', 1.0, 0.0, id='resize3d-0.5-flip1'),
]


@pytest.mark.parametrize('config, name, flip, shift', CHAINS)
def test_stock_chain_derives_the_twin_camera_and_mmdet3d_centres(
    kitti_dataset, config, name, flip, shift
):
    stock = _waymo_style(flip) if config is None else _pipeline(config, name, flip, shift)
    train = 'LoadAnnotations3D' in [t['type'] for t in stock]
    stock_ds = kitti_dataset(_with_stock_ground_pose(stock) if train else stock)
    twin_ds = kitti_dataset(_twin(stock))
    checked = 0
    for i in range(len(stock_ds)):
        random.seed(i)  # RandomShiftScale draws from random, RandomFlip3D from numpy
        np.random.seed(i)
        packed = stock_ds[i]
        random.seed(i)
        np.random.seed(i)
        twin = twin_ds.pipeline(twin_ds.get_data_info(i))
        metainfo = packed['data_samples'].metainfo
        img = packed['inputs']['img'].permute(1, 2, 0).numpy()
        np.testing.assert_array_equal(img, twin['img'])  # the same draw
        P = network_input_cam2img(metainfo, down_ratio=4)
        np.testing.assert_allclose(P, twin['input_cam2img'], rtol=1e-7, atol=1e-6)
        assert bool(metainfo.get('flip', False)) == (flip == 1.0)
        if not train:
            continue
        # the pose of the image seen: the info's, mirrored (roll -> -roll) by a flip
        loaded = stock_ds.get_data_info(i)['ground_pose']
        pose = metainfo['ground_pose']
        assert pose == pytest.approx(twin['ground_pose'])
        assert (pose['pitch'], pose['roll']) == pytest.approx(
            (loaded['pitch'], -loaded['roll'] if flip else loaded['roll'])
        )
        gt = packed['data_samples'].gt_instances_3d
        if not len(gt.centers_2d):
            continue
        expected = np.zeros(2)
        if flip:
            # stock flip u' = W - u: 1 px right of the pixel-centre mirror, then scaled by the
            # AffineResize that follows (the scale of its trans_mat times down_ratio)
            trans_mat = metainfo.get('trans_mat')
            expected[0] = 1.0 if trans_mat is None else 4 * float(trans_mat[0][0])
        if config is None:
            # Resize3D moves centres by u' = s u, the image by u' = s (u + 0.5) - 0.5: the
            # centres sit (1 - s) / 2 = 0.25 px right and down; the flip after it mirrors u
            expected += [-0.25 if flip else 0.25, 0.25]
        centres_3d = gt.bboxes_3d.gravity_center.double().numpy()
        offset = gt.centers_2d.numpy() - _project(P, centres_3d)
        np.testing.assert_allclose(
            offset, np.broadcast_to(expected, offset.shape), atol=CENTRE_ATOL
        )
        checked += len(offset)
    assert not train or checked >= 10
