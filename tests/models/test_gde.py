"""Tests of the GDE neck (MoGDEGroundDepthEstimator) against independent references.

References: an explicit float64 ray cast onto the ground plane of a camera built from the
conventions' R_x(pitch) R_z(roll) (no geometry-library code), the paper's eq. (4) at zero pose,
and a hand-worked pixel.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS

import mogde_plugin.models  # noqa: F401  (registers the head and the loss)
from mogde_plugin.models.dense_heads import MoGDECameraPoseHead
from mogde_plugin.models.necks.gde import MoGDEGroundDepthEstimator

B_KITTI = 0.54


def rot_ref(pitch: float, roll: float) -> np.ndarray:
    """A = R_x(pitch) R_z(roll), written out from docs/conventions.md (radians)."""
    cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]], dtype=np.float64)
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]], dtype=np.float64)
    return rx @ rz


def ray_cast_disparity(
    K: np.ndarray,
    pitch: float,
    roll: float,
    height: float,
    h: int,
    w: int,
    stride: int,
    baseline: float,
    b: float,
) -> np.ndarray:
    """Disparity-encoded ground depth by casting each cell-centre ray in the ground frame.

    The ray ``d = K^-1 (u, v, 1)`` is expressed in the ground-aligned frame (``d0 = A^T d``),
    where the ground is ``y0 = EL``; the hit is ``t d`` with ``t = EL / d0_y`` and its depth
    ``z = t d_z``. Encoding: ``f_y^2 B EL / (z (f_y EL + b))`` (``= f_y B / z`` for b = 0),
    0 where the ray does not go down.
    """
    A = rot_ref(pitch, roll)
    Kinv = np.linalg.inv(K)
    fy = K[1, 1]
    out = np.zeros((h, w), dtype=np.float64)
    for i in range(h):
        for j in range(w):
            u = stride * j + (stride - 1) / 2.0
            v = stride * i + (stride - 1) / 2.0
            d = Kinv @ np.array([u, v, 1.0])
            d0 = A.T @ d
            if d0[1] <= 0:
                continue
            z = (height / d0[1]) * d[2]
            out[i, j] = fy * fy * baseline * height / (z * (fy * height + b))
    return out


def random_K(rng: np.random.Generator, W: int, H: int) -> np.ndarray:
    fx = rng.uniform(150, 260)
    return np.array(
        [
            [fx, 0.0, W / 2 + rng.uniform(-8, 8)],
            [0.0, fx * rng.uniform(0.9, 1.1), H / 2 + rng.uniform(-8, 8)],
            [0.0, 0.0, 1.0],
        ]
    )


def make_metas(Ks, poses=None, shape=(48, 80), names=True) -> list[dict]:
    metas = []
    for i, K in enumerate(Ks):
        m = dict(input_cam2img=np.asarray(K).tolist(), batch_input_shape=shape, img_shape=shape)
        if names:
            m['img_path'] = f'training/image_2/{i:06d}.png'
        if poses is not None:
            p, r, e = poses[i]
            m['ground_pose'] = dict(pitch=p, roll=r, height=e, plane=[0, -1, 0, e], source='lidar')
        metas.append(m)
    return metas


def small_head(**kw) -> dict:
    cfg = dict(
        type='MoGDECameraPoseHead',
        in_channels=4,
        feat_channels=8,
        pre_pool=1,
        conv_strides=(2, 2),
        reduce_channels=4,
        pool_size=(3, 5),
        fc_channels=16,
        norm_cfg=dict(type='GN', num_groups=2),
    )
    cfg.update(kw)
    return cfg


@pytest.mark.parametrize('b', [0.0, 37.5])
def test_gt_map_equals_ray_cast(b: float) -> None:
    rng = np.random.default_rng(7)
    h, w, s = 12, 20, 4
    Ks = [random_K(rng, w * s, h * s) for _ in range(3)]
    poses = [(rng.uniform(-8, 8), rng.uniform(-8, 8), rng.uniform(1.4, 1.9)) for _ in range(3)]
    gde = MoGDEGroundDepthEstimator(pose_head=None, pose_source='gt', height_source='gt', b=b)
    out = gde(torch.zeros(3, 4, h, w), make_metas(Ks, poses))
    assert out['ground_depth'].shape == (3, 1, h, w)
    assert out['ground_depth'].dtype == torch.float32
    for k in range(3):
        pr, rr = math.radians(poses[k][0]), math.radians(poses[k][1])
        ref = ray_cast_disparity(Ks[k], pr, rr, poses[k][2], h, w, s, B_KITTI, b)
        assert (ref > 0).any() and (ref == 0).any()  # the horizon crosses the map
        # the fusion input is the disparity over f_y
        got = out['ground_depth'][k, 0].double().numpy() * Ks[k][1, 1]
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5 * ref.max())
        np.testing.assert_allclose(out['rotation'][k].double().numpy(), rot_ref(pr, rr), atol=1e-6)
        assert out['pitch'][k].item() == pytest.approx(poses[k][0], abs=1e-4)
        assert out['roll'][k].item() == pytest.approx(poses[k][1], abs=1e-4)
        assert out['cam_height'][k].item() == pytest.approx(poses[k][2], abs=1e-6)


def test_ground_from_features_is_tensors_only() -> None:
    """The tensor method (what the ONNX export traces) with the pose as tensors equals the ray
    cast; a 'gt' source without the pose is an error."""
    rng = np.random.default_rng(13)
    h, w, s = 12, 20, 4
    K = random_K(rng, w * s, h * s)
    gde = MoGDEGroundDepthEstimator(pose_head=None, pose_source='gt', height_source='gt')
    pitch, roll, height = math.radians(3.0), math.radians(-2.0), 1.7
    pose = {k: torch.tensor([v]) for k, v in dict(pitch=pitch, roll=roll, height=height).items()}
    out = gde.ground_from_features(torch.zeros(1, 4, h, w), torch.tensor(K[None]).float(), pose)
    ref = ray_cast_disparity(K, pitch, roll, height, h, w, s, B_KITTI, 0.0)
    got = out['ground_depth'][0, 0].double().numpy() * K[1, 1]
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5 * ref.max())
    assert out['pitch'].item() == pytest.approx(3.0, abs=1e-5)
    assert out['cam_height'].item() == pytest.approx(1.7)
    with pytest.raises(ValueError, match='gt_pose'):
        gde.ground_from_features(torch.zeros(1, 4, h, w), torch.tensor(K[None]).float())


def test_cell_centre_convention_hand_worked() -> None:
    # K: f = 100, c = (20, 10); stride 4, zero pose, EL = 1.65, b = 0.
    # Cell (row 3, col 2) is centred at (u, v) = (4*2 + 1.5, 4*3 + 1.5) = (9.5, 13.5):
    # eq. (4): d = f_y B (v - c_y) / (f_y EL) = 100 * 0.54 * 3.5 / 165 = 189 / 165 pixels,
    # and the map holds d / f_y = 1.89 / 165.
    # Cell (row 2, *) is centred at v = 9.5 < c_y = 10: above the horizon, d = 0.
    K = [[100.0, 0.0, 20.0], [0.0, 100.0, 10.0], [0.0, 0.0, 1.0]]
    gde = MoGDEGroundDepthEstimator(pose_head=None, pose_source='nominal', stride=4)
    out = gde(torch.zeros(1, 4, 6, 10), make_metas([K], shape=(24, 40)))
    d = out['ground_depth'][0, 0]
    assert d[3, 2].item() == pytest.approx(1.89 / 165.0, rel=1e-6)
    assert d[3, 7].item() == pytest.approx(1.89 / 165.0, rel=1e-6)  # zero roll: row-constant
    assert torch.all(d[2] == 0) and torch.all(d[:2] == 0)
    # Row 5 (v = 21.5): 0.54 * 11.5 / 165.
    assert d[5, 0].item() == pytest.approx(6.21 / 165.0, rel=1e-6)


def test_nominal_matches_paper_eq4_and_ignores_gt() -> None:
    rng = np.random.default_rng(3)
    h, w, s, b = 10, 16, 4, 12.0
    K = random_K(rng, w * s, h * s)
    gde = MoGDEGroundDepthEstimator(pose_head=None, pose_source='nominal', b=b, cam_height=1.7)
    metas = make_metas([K], [(4.0, -3.0, 1.5)], shape=(h * s, w * s))
    out = gde(torch.zeros(1, 4, h, w), metas)
    v = np.arange(h) * s + (s - 1) / 2
    fy, cy = K[1, 1], K[1, 2]
    ref = np.maximum(fy * B_KITTI * (v - cy) / (fy * 1.7 + b), 0.0)  # paper eq. (4), pixels
    got = out['ground_depth'][0, 0].double().numpy() * fy
    np.testing.assert_allclose(got, np.repeat(ref[:, None], w, axis=1), rtol=1e-5, atol=1e-6)
    assert out['pitch'].item() == 0 and out['roll'].item() == 0
    assert out['cam_height'].item() == pytest.approx(1.7)
    assert gde.pose_results(out) == [
        dict(pitch=0.0, roll=0.0, height=pytest.approx(1.7), source='nominal')
    ]


def test_gt_switch_with_head_trains_head_but_map_uses_gt() -> None:
    rng = np.random.default_rng(5)
    K = random_K(rng, 80, 48)
    poses = [(2.0, -1.0, 1.65)]
    gde = MoGDEGroundDepthEstimator(pose_head=small_head(), pose_source='gt')
    with torch.no_grad():
        gde.pose_head.out.bias.copy_(torch.tensor([0.05, -0.02, 0.0, -0.1]))
    out = gde(torch.randn(1, 4, 12, 20), make_metas([K], poses))
    ref = ray_cast_disparity(K, math.radians(2.0), math.radians(-1.0), 1.65, 12, 20, 4, 0.54, 0.0)
    got = out['ground_depth'][0, 0].double().numpy() * K[1, 1]
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5 * ref.max())
    assert abs(math.degrees(out['head_out']['pitch'].item()) - 2.0) > 1.0  # head differs
    losses = gde.loss(out, make_metas([K], poses))
    assert losses['loss_pose'].item() > 0
    losses['loss_pose'].backward()
    assert gde.pose_head.out.bias.grad.abs().sum() > 0


def test_predicted_pose_gradient_reaches_head_and_detach() -> None:
    rng = np.random.default_rng(11)
    metas = make_metas([random_K(rng, 80, 48) for _ in range(2)])
    feats = torch.randn(2, 4, 12, 20)
    torch.manual_seed(0)
    gde = MoGDEGroundDepthEstimator(pose_head=small_head())
    with torch.no_grad():  # move off the zero init so that every layer gets a gradient
        gde.pose_head.out.weight.normal_(0, 0.01)
    gde(feats, metas)['ground_depth'].sum().backward()
    head = gde.pose_head
    assert head.out.weight.grad.abs().sum() > 0
    assert head.out.bias.grad[[1, 3]].abs().min() > 0  # roll (slope) and pitch (vp row)
    assert head.tower[0].conv.weight.grad.abs().sum() > 0

    gde_d = MoGDEGroundDepthEstimator(pose_head=small_head(), detach_pose=True)
    out = gde_d(feats, metas)
    assert not out['ground_depth'].requires_grad
    assert out['head_out']['rotation_raw'].requires_grad  # the pose loss still trains the head


def test_registry_build_from_config() -> None:
    cfg = dict(
        type='MoGDEGroundDepthEstimator',
        pose_head=dict(type='MoGDECameraPoseHead', in_channels=64),
        stride=4,
        pose_source='predicted',
        baseline=0.54,
        b=0.0,
        cam_height=1.65,
    )
    gde = MODELS.build(cfg)
    assert isinstance(gde, MoGDEGroundDepthEstimator)
    assert isinstance(gde.pose_head, MoGDECameraPoseHead)
    with pytest.raises(ValueError, match='pose_source'):
        MODELS.build(dict(type='MoGDEGroundDepthEstimator', pose_source='oracle'))
    with pytest.raises(ValueError, match='predict_height'):
        MODELS.build(dict(type='MoGDEGroundDepthEstimator', height_source='predicted'))
    with pytest.raises(ValueError, match='needs a pose_head'):
        MODELS.build(dict(type='MoGDEGroundDepthEstimator', pose_head=None))


def test_predicted_height_source() -> None:
    gde = MoGDEGroundDepthEstimator(
        pose_head=small_head(predict_height=True, nominal_height=1.6), height_source='predicted'
    )
    rng = np.random.default_rng(2)
    metas = make_metas([random_K(rng, 80, 48)], [(0.0, 0.0, 1.8)])
    out = gde(torch.randn(1, 4, 12, 20), metas)
    assert out['cam_height'].item() == pytest.approx(1.6)
    losses = gde.loss(out, metas)
    # weight 0.1 times |1.6 - 1.8|
    assert losses['loss_height'].item() == pytest.approx(0.1 * 0.2, rel=1e-5)


def test_stride_mismatch_raises() -> None:
    gde = MoGDEGroundDepthEstimator(pose_head=None, pose_source='nominal', stride=4)
    metas = make_metas([np.diag([100.0, 100.0, 1.0])], shape=(48, 80))
    with pytest.raises(ValueError, match='stride 4'):
        gde(torch.zeros(1, 4, 6, 10), metas)  # 48x80 at stride 8
    gde(torch.zeros(1, 4, 12, 20), metas)
    odd = make_metas([np.diag([100.0, 100.0, 1.0])], shape=(50, 82))  # ceil(50 / 4) = 13
    assert gde(torch.zeros(1, 4, 13, 21), odd)['ground_depth'].shape == (1, 1, 13, 21)


def test_bad_metas_raise_naming_the_image() -> None:
    gde = MoGDEGroundDepthEstimator(pose_head=small_head())
    K = [[200.0, 0.0, 40.0], [0.0, 200.0, 24.0], [0.0, 0.0, 1.0]]
    feats = torch.randn(2, 4, 12, 20)

    bad = make_metas([K, K], [(0.0, 0.0, 1.65)] * 2)
    bad[1]['input_cam2img'][1][1] = float('nan')
    with pytest.raises(ValueError, match=r'000001\.png.*not finite'):
        gde(feats, bad)

    bad = make_metas([K, K], [(0.0, 0.0, 1.65)] * 2)
    bad[1]['input_cam2img'][2] = [0.0, 0.1, 1.0]
    with pytest.raises(ValueError, match=r'000001\.png.*last row'):
        gde(feats, bad)

    bad = make_metas([K, K], [(0.0, 0.0, 1.65)] * 2)
    del bad[0]['input_cam2img']
    bad[0]['cam2img'] = K
    bad[0]['scale_factor'] = (0.5, 0.5)  # a resize ran: cam2img is not the input's camera
    with pytest.raises(KeyError, match=r'000000\.png.*input_cam2img'):
        gde(feats, bad)

    metas = make_metas([K, K], [(0.0, 0.0, 1.65), (float('inf'), 0.0, 1.65)])
    out = gde(feats, metas)  # the predicted path needs no ground truth
    with pytest.raises(ValueError, match=r'000001\.png.*pitch is not finite'):
        gde.loss(out, metas)

    metas = make_metas([K, K], [(0.0, 0.0, 1.65)] * 2)
    del metas[1]['ground_pose']
    with pytest.raises(KeyError, match=r'000001\.png.*ground_pose'):
        gde.loss(gde(feats, metas), metas)
    gde_gt = MoGDEGroundDepthEstimator(pose_head=None, pose_source='gt')
    with pytest.raises(KeyError, match=r'000001\.png.*ground_pose'):
        gde_gt(feats, metas)

    no_name = make_metas([K], names=False)
    no_name[0]['sample_idx'] = 4242
    no_name[0]['input_cam2img'][0][0] = -1.0
    with pytest.raises(ValueError, match='4242.*focal'):
        gde(feats[:1], no_name)


def test_cam2img_of_an_unmoved_image_and_4x4_accepted() -> None:
    K4 = [[200.0, 0.0, 40.0, 1.0], [0.0, 200.0, 24.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]]
    metas = [dict(cam2img=K4, batch_input_shape=(48, 80))]  # no transform recorded
    gde = MoGDEGroundDepthEstimator(pose_head=None, pose_source='nominal')
    out = gde(torch.zeros(1, 4, 12, 20), metas)
    np.testing.assert_allclose(out['cam2img'][0].numpy(), np.asarray(K4)[:3, :3])


def test_predicted_pose_is_clamped_loss_is_not() -> None:
    gde = MoGDEGroundDepthEstimator(pose_head=small_head())
    with torch.no_grad():  # vp row -tan(40 deg) in the canonical camera: pitch 40 degrees
        gde.pose_head.out.bias.copy_(torch.tensor([0.0, 0.0, 0.0, -math.tan(math.radians(40))]))
    rng = np.random.default_rng(1)
    metas = make_metas([random_K(rng, 80, 48)], [(40.0, 0.0, 1.65)])
    out = gde(torch.randn(1, 4, 12, 20), metas)
    assert out['pitch'].item() == pytest.approx(30.0, abs=1e-4)
    assert math.degrees(out['head_out']['pitch_raw'].item()) == pytest.approx(40.0, abs=1e-3)
    assert gde.loss(out, metas)['loss_pose'].item() < 1e-5  # the raw pose is right


def test_non_finite_prediction_raises_naming_images() -> None:
    gde = MoGDEGroundDepthEstimator(pose_head=small_head())
    feats = torch.randn(2, 4, 12, 20)
    feats[1] = float('nan')
    rng = np.random.default_rng(1)
    with pytest.raises(FloatingPointError, match=r'000001\.png'):
        gde(feats, make_metas([random_K(rng, 80, 48) for _ in range(2)]))


def test_ignore_pose_sources_weights_the_loss() -> None:
    rng = np.random.default_rng(9)
    Ks = [random_K(rng, 80, 48) for _ in range(2)]
    metas = make_metas(Ks, [(3.0, 1.0, 1.65), (0.0, 0.0, 1.65)])
    metas[1]['ground_pose']['source'] = 'nominal'
    feats = torch.randn(2, 4, 12, 20)
    gde = MoGDEGroundDepthEstimator(pose_head=small_head(), ignore_pose_sources=('nominal',))
    full = MoGDEGroundDepthEstimator(pose_head=small_head())
    full.load_state_dict(gde.state_dict())
    l_ign = gde.loss(gde(feats, metas), metas)['loss_pose'].item()
    l_one = full.loss(full(feats[:1], metas[:1]), metas[:1])['loss_pose'].item()
    assert l_ign == pytest.approx(l_one, rel=1e-6)  # image 1 does not count, not even in the mean


def test_low_precision_features_keep_float32_geometry() -> None:
    # f_y^2 of a KITTI camera (5.2e5) overflows float16: the map must be computed in float32.
    K = [[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]]
    metas = make_metas([K], shape=(384, 1280))
    ref = MoGDEGroundDepthEstimator(pose_head=None, pose_source='nominal')(
        torch.zeros(1, 4, 96, 320), metas
    )['ground_depth']
    gde = MoGDEGroundDepthEstimator(pose_head=small_head()).to(torch.bfloat16)
    out = gde(torch.randn(1, 4, 96, 320, dtype=torch.bfloat16), metas)
    assert out['ground_depth'].dtype == torch.float32 and out['pitch'].dtype == torch.float32
    assert torch.isfinite(out['ground_depth']).all()
    torch.testing.assert_close(out['ground_depth'], ref)  # zero-initialised head: nominal pose
    v = 4 * 95 + 1.5  # bottom row, eq. (4) with b = 0, over f_y: B (v - c_y) / (f_y EL)
    assert ref[0, 0, 95, 0].item() == pytest.approx(0.54 * (v - 172.9) / (721.5 * 1.65), rel=1e-5)


@pytest.mark.parametrize('pose', [(0.0, 0.0), (2.0, -1.5)])
def test_fusion_input_is_the_same_at_two_input_resolutions(pose: tuple) -> None:
    """One KITTI camera and pose seen at 1280 x 384 and resized to 320 x 96 (half-pixel
    convention: f' = f / 4, c' = (c + 0.5) / 4 - 0.5), stride 4 both: 96 x 320 and 24 x 80 maps.

    Reference, derived by hand: the coarse cell (i, j) is centred at (4 j + 1.5, 4 i + 1.5) of the
    small image; its ray K'^-1 (u, v, 1) is cast onto the ground plane of the pose (same ray
    cast as above) and the map must hold B / z of that ground point (b = 0), which does not
    involve the image size. The fine map, 4 x 4 average-pooled where all 16 cells are on the
    ground, must give the same values (the coarse centre is the mean of the fine centres and
    B / z is linear in the pixel), whereas the pixel disparities differ by a factor of 4."""
    fx, fy, cx, cy = 721.54 * 1280 / 1242, 721.54 * 384 / 375, 640.0, 178.0
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    K4 = np.array([[fx / 4, 0, (cx + 0.5) / 4 - 0.5], [0, fy / 4, (cy + 0.5) / 4 - 0.5], [0, 0, 1]])
    gde = MoGDEGroundDepthEstimator(pose_head=None, pose_source='gt', height_source='gt')
    poses = [(pose[0], pose[1], 1.65)]
    fine = gde(torch.zeros(1, 4, 96, 320), make_metas([K], poses, shape=(384, 1280)))
    coarse = gde(torch.zeros(1, 4, 24, 80), make_metas([K4], poses, shape=(96, 320)))
    p, r = math.radians(pose[0]), math.radians(pose[1])
    ref = ray_cast_disparity(K4, p, r, 1.65, 24, 80, 4, B_KITTI, 0.0) / K4[1, 1]  # = B / z
    got = coarse['ground_depth'][0, 0].double().numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-7)
    f = fine['ground_depth'].double()
    on_ground = F.max_pool2d(-f, 4)[0, 0] < 0
    assert on_ground.sum() > 400
    pooled = F.avg_pool2d(f, 4)[0, 0]
    np.testing.assert_allclose(got[on_ground.numpy()], pooled[on_ground].numpy(), rtol=1e-5)
    assert 0.54 / 8 < float(pooled.max()) < 0.54 / 4  # the nearest ground is 4-8 m away


# ------------------------------------------------------------------ defaults, stock metas
def test_default_pose_head_only_where_the_map_uses_a_predicted_pose() -> None:
    assert isinstance(MoGDEGroundDepthEstimator().pose_head, MoGDECameraPoseHead)
    for source in ('nominal', 'gt'):
        gde = MoGDEGroundDepthEstimator(pose_source=source)
        assert gde.pose_head is None
        assert gde.needs_ground_pose(training=True) == (source == 'gt')
        assert gde.needs_ground_pose(training=False) == (source == 'gt')
    with_head = MoGDEGroundDepthEstimator(pose_head=small_head(), pose_source='nominal')
    assert with_head.needs_ground_pose(training=True)  # the head's pose loss
    assert not with_head.needs_ground_pose(training=False)
    assert not MoGDEGroundDepthEstimator().needs_ground_pose(training=False)


def test_in_channels_sets_the_pose_head_channels() -> None:
    gde = MoGDEGroundDepthEstimator(in_channels=256)
    assert gde.pose_head.in_channels == 256
    head = small_head()
    assert MoGDEGroundDepthEstimator(pose_head=head, in_channels=4).pose_head is not None
    with pytest.raises(ValueError, match='in_channels 4 != in_channels 8'):
        MoGDEGroundDepthEstimator(pose_head=head, in_channels=8)


def test_stock_affine_resize_metas_use_the_stride_as_down_ratio() -> None:
    """A stock AffineResize to 80x48 (output grid 20x12 at stride 4), written out by hand."""
    K0 = np.array([[200.0, 0.0, 40.0], [0.0, 200.0, 24.0], [0.0, 0.0, 1.0]])
    s = 0.5  # a 160x96 image warped to 80x48: trans_mat maps it to the 20x12 grid, scale s / 4
    trans_mat = np.array([[s / 4, 0.0, 0.0], [0.0, s / 4, 0.0], [0.0, 0.0, 1.0]], np.float32)
    meta = dict(
        cam2img=K0.tolist(),
        ori_shape=(96, 160),
        img_shape=(48, 80),
        trans_mat=trans_mat,
        affine_aug=False,
        batch_input_shape=(48, 80),
    )
    # the image affine: scale 0.5 about the centres (80, 48) -> (40, 24), i.e. diag(0.5, 0.5, 1)
    K = np.array([[100.0, 0.0, 20.0], [0.0, 100.0, 12.0], [0.0, 0.0, 1.0]])
    gde = MoGDEGroundDepthEstimator(pose_head=None, pose_source='nominal', stride=4)
    out = gde(torch.zeros(1, 4, 12, 20), [meta])
    np.testing.assert_allclose(out['cam2img'][0].double().numpy(), K, rtol=0, atol=1e-9)
    gde8 = MoGDEGroundDepthEstimator(pose_head=None, pose_source='nominal', stride=8)
    with pytest.raises(ValueError, match='down_ratio 8 does not match trans_mat'):
        gde8(torch.zeros(1, 4, 6, 10), [meta])
