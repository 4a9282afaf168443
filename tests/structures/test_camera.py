"""The network-input camera reader, the projection split and the image name.

References: hand-made metas and matrices written out here (``[K | K t]`` built from K and t),
and, on a real KITTI frame, mmdet3d's own projected box centres (``points_cam2img`` in the
converter, then mmdet3d's flip and AffineResize of ``centers_2d``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from mmdet3d.utils import register_all_modules

import mogde_plugin  # noqa: F401  (registers the transforms)
from mogde_plugin.structures.camera import (
    compose_projection,
    image_name,
    network_input_cam2img,
    network_input_intrinsics,
    network_input_projection,
    pixel_move_records,
    split_projection,
    write_cam2img,
)

register_all_modules(init_default_scope=True)

K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
T = np.array([0.06, -0.0003, 0.0027])
#: ``[K | K t]`` written out: p4 = K t
P34 = np.concatenate([K, (K @ T)[:, None]], axis=1)
P44 = np.vstack([P34, [0.0, 0.0, 0.0, 1.0]])
OTHER = P34 * np.array([[0.5], [0.5], [1.0]])  # a different, valid camera
NAME = 'training/image_2/000008.png'


def meta(**kwargs) -> dict:
    return dict(img_path=NAME, sample_idx=8, **kwargs)


# ------------------------------------------------------------------------------- the rule
def test_input_cam2img_wins_over_cam2img_and_transform_records():
    m = meta(input_cam2img=OTHER, cam2img=P34, trans_mat=np.eye(3), flip=True, scale_factor=2.0)
    np.testing.assert_array_equal(network_input_cam2img(m), OTHER)


def test_cam2img_is_accepted_when_no_transform_moved_pixels():
    untouched = meta(
        cam2img=P44.tolist(),
        img_shape=(375, 1242),
        ori_shape=(375, 1242),
        scale_factor=1.0,
        flip=False,
        crop_offset=(0, 0),
        img_crop_offset=[0, 0],
        img_warp=np.eye(3),
    )
    P = network_input_cam2img(untouched)
    assert P.dtype == np.float64 and P.shape == (4, 4)
    np.testing.assert_array_equal(P, P44)
    P[0, 0] = 1.0  # a copy: the meta is not changed
    assert untouched['cam2img'][0][0] == K[0, 0]
    np.testing.assert_array_equal(network_input_cam2img(dict(cam2img=K)), K)  # nothing else


@pytest.mark.parametrize(
    'record, named',
    [
        (dict(trans_mat=np.eye(3)), 'trans_mat (AffineResize)'),
        (dict(scale_factor=(0.5, 0.5)), 'scale_factor (Resize3D)'),
        (dict(scale_factor=np.array([1.0, 1.0, 1.0, 1.2])), 'scale_factor (Resize3D)'),
        (dict(flip=True), 'flip (RandomFlip3D)'),
        (
            dict(img_shape=(384, 1280), ori_shape=(375, 1242)),
            'img_shape (384, 1280) != ori_shape (375, 1242)',
        ),
        (dict(crop_offset=(0, 12)), 'crop_offset (RandomCrop)'),
        (dict(img_crop_offset=[30, 0]), 'img_crop_offset (RandomCrop3D)'),
        (dict(img_warp=np.diag([2.0, 2.0, 1.0])), 'img_warp'),
    ],
)
def test_each_transform_record_refuses_cam2img_naming_it(record, named):
    with pytest.raises(KeyError) as err:
        network_input_cam2img(meta(cam2img=P34, **record), index=3)
    text = str(err.value)
    assert named in text
    assert "'input_cam2img'" in text
    assert NAME in text and 'batch index 3' in text


def test_every_record_is_named():
    moved = meta(cam2img=P34, trans_mat=np.eye(3), flip=True, crop_offset=(0, 0))
    assert pixel_move_records(moved) == ['trans_mat (AffineResize)', 'flip (RandomFlip3D)']
    with pytest.raises(KeyError, match=r'trans_mat \(AffineResize\); flip \(RandomFlip3D\)'):
        network_input_cam2img(moved)


def test_no_camera_at_all_is_a_key_error_naming_the_image():
    with pytest.raises(KeyError, match=r"000008\.png.*neither 'input_cam2img' nor 'cam2img'"):
        network_input_cam2img(meta())


@pytest.mark.parametrize('key', ['input_cam2img', 'cam2img'])
@pytest.mark.parametrize(
    'matrix, what',
    [
        (np.ones((2, 3)), 'shape'),
        (np.ones(9), 'shape'),
        (np.where(np.eye(3, 4) > 0, np.nan, P34), 'not finite'),
        (P34 * np.array([[-1.0], [1.0], [1.0]]), 'focal'),
        (np.diag([700.0, 0.0, 1.0]), 'focal'),
        (np.vstack([K[:2], [0.0, 0.01, 1.0]]), 'last row'),
        (np.vstack([P34, [0.0, 0.0, 1.0, 1.0]]), 'last row'),
        ([['a', 'b', 'c']] * 3, 'numeric'),
    ],
)
def test_malformed_matrices_are_value_errors_naming_the_key(key, matrix, what):
    with pytest.raises(ValueError) as err:
        network_input_cam2img(meta(**{key: matrix}))
    text = str(err.value)
    assert f"'{key}'" in text and what in text and NAME in text


def test_batched_intrinsics_and_projections():
    metas = [meta(input_cam2img=K), meta(input_cam2img=P34), dict(cam2img=P44.tolist())]
    Ks = network_input_intrinsics(metas, dtype=torch.float64)
    assert Ks.shape == (3, 3, 3) and Ks.dtype == torch.float64
    for k in Ks:
        np.testing.assert_array_equal(k.numpy(), K)
    Ps = network_input_projection(metas, dtype=torch.float64)
    assert Ps.shape == (3, 3, 4)
    np.testing.assert_array_equal(Ps[0].numpy(), np.concatenate([K, np.zeros((3, 1))], 1))
    np.testing.assert_array_equal(Ps[1].numpy(), P34)
    np.testing.assert_array_equal(Ps[2].numpy(), P34)
    assert network_input_intrinsics(metas).dtype == torch.float32
    assert network_input_intrinsics([]).shape == (0, 3, 3)
    assert network_input_projection([]).shape == (0, 3, 4)
    with pytest.raises(KeyError, match=r'batch index 1.*trans_mat'):
        network_input_intrinsics([meta(input_cam2img=K), meta(cam2img=K, trans_mat=np.eye(3))])


# ---------------------------------------------------------------------- split / compose
@pytest.mark.parametrize('P, t', [(K, np.zeros(3)), (P34, T), (P44, T)])
def test_split_and_compose_projection(P, t):
    K_out, t_out = split_projection(P)
    np.testing.assert_allclose(K_out, K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(t_out, t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(compose_projection(K, t, P.shape), P, rtol=0, atol=1e-9)


def test_split_and_compose_refuse_what_they_cannot_hold():
    with pytest.raises(ValueError, match='3x3, 3x4 or 4x4'):
        split_projection(np.eye(2))
    with pytest.raises(ValueError, match='singular'):
        split_projection(np.zeros((3, 4)))
    with pytest.raises(ValueError, match='camera offset'):
        compose_projection(K, T, (3, 3))


def test_write_cam2img_in_place():
    nested = P34.tolist()
    results = dict(cam2img=nested, images=dict(CAM2=dict(cam2img=nested)))
    write_cam2img(results, OTHER)
    assert results['cam2img'] is nested
    np.testing.assert_array_equal(np.asarray(results['images']['CAM2']['cam2img']), OTHER)
    array = P44.copy()
    write_cam2img(dict(cam2img=array), 2 * P44)
    np.testing.assert_array_equal(array, 2 * P44)
    with pytest.raises(ValueError, match=r'shape.*000008\.png'):
        write_cam2img(meta(cam2img=P34.tolist()), P44)


def test_image_name():
    assert image_name(meta()) == "image 'training/image_2/000008.png' (sample_idx 8)"
    assert image_name(meta(), 2) == (
        "image 'training/image_2/000008.png' (sample_idx 8, batch index 2)"
    )
    assert image_name(dict(img_path=Path('a/b.png')), 0) == "image 'a/b.png' (batch index 0)"
    assert image_name(dict(sample_idx=5)) == 'image with sample_idx 5'
    assert image_name({}, 4) == 'image at batch index 4'
    assert image_name({}) == 'an image without img_path / sample_idx'


# --------------------------------------------------------------------------- real frame
PIPELINE_LOAD = [
    dict(type='LoadImageFromFileMono3D'),
    dict(
        type='LoadAnnotations3D',
        with_bbox=True,
        with_label=True,
        with_bbox_3d=True,
        with_label_3d=True,
        with_bbox_depth=True,
    ),
]
MOGDE_AUG = [
    dict(type='LoadGroundPose'),
    dict(
        type='MoGDERandomFlip3D',
        flip_ratio_bev_horizontal=1.0,
        sync_2d=True,
    ),
    dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4),
]


def projected_centres(P: np.ndarray, results: dict) -> np.ndarray:
    X = results['gt_bboxes_3d'].gravity_center.double().numpy()
    p = np.concatenate([X, np.ones((len(X), 1))], axis=1) @ P[:3].T
    return p[:, :2] / p[:, 2:3]


def test_real_frame_flip_and_affine_resize_project_onto_mmdet3d_centres(kitti_dataset):
    ds = kitti_dataset(PIPELINE_LOAD + MOGDE_AUG)
    checked = 0
    for i in range(len(ds)):
        results = ds.get_data_info(i)
        results = ds.pipeline(results)
        assert results['flip'] and 'trans_mat' in results
        if not len(results['centers_2d']):
            continue
        P = network_input_cam2img(results)
        np.testing.assert_array_equal(P, results['input_cam2img'])
        np.testing.assert_allclose(
            projected_centres(P, results), results['centers_2d'], rtol=0, atol=2e-3
        )
        checked += len(results['centers_2d'])
    assert checked >= 10


def test_real_frame_loaded_image_reads_cam2img_and_stock_resize_is_refused(kitti_dataset):
    loaded = kitti_dataset(PIPELINE_LOAD)
    results = loaded.pipeline(loaded.get_data_info(0))
    P = network_input_cam2img(results)
    np.testing.assert_allclose(
        projected_centres(P, results), results['centers_2d'], rtol=0, atol=2e-3
    )
    stock = kitti_dataset(
        PIPELINE_LOAD + [dict(type='AffineResize', img_scale=(1280, 384), down_ratio=4)]
    )
    results = stock.pipeline(stock.get_data_info(0))
    with pytest.raises(KeyError, match=r'\.png.*trans_mat \(AffineResize\).*input_cam2img'):
        network_input_cam2img(results)
