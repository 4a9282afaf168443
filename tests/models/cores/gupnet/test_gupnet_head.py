"""MoGDEGUPNetHead: RoI inputs against a hand-computed crop; loss and predict on real frames.

- The RoI input of a box is (a) its 7x7 RoIAlign crop, equal to bilinear samples at the bin
  centres computed here by hand, (b) the ray directions ``((u - c_x - t_x) / f, (v - c_y -
  t_y) / f)`` at the same points, (c) the class one-hot.
- On a real two-frame batch built from the GUPNet kitti-mini config (320x96, its own
  pipelines without the random steps), the baseline and the +MoGDE model give the seven
  finite task losses; each RoI branch and each dense branch gets a gradient; the depth loss
  alone reaches the 2D size branch through h2d with ``train_roi_source='predicted'`` and
  does not with ``'gt'``; loss weights scale the terms and ``raw_<task>`` keeps the
  unweighted values.
- ``predict`` gives ``CameraInstance3DBoxes`` whose gravity centres, projected by mmdet3d's
  ``points_cam2img``, are the peak + 3D offset of the RoI stage, at its depth, with GUPNet's
  scores ``heatmap x exp(-sigma)``, sigma the depth's standard deviation (m), for the
  baseline and for the +MoGDE model (whose head reads the features the ground depth was
  fused into); and a hand-worked score.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT
from mmdet.models.utils.gaussian_target import get_local_maximum, get_topk_from_heatmap
from mmdet3d.registry import MODELS
from mmdet3d.structures import CameraInstance3DBoxes, points_cam2img
from mmengine.config import Config
from mmengine.registry import init_default_scope
from mmengine.runner import Runner

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.models.cores.gupnet import GUPNET_TASKS, MoGDEGUPNetHead
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
CONFIGS = REPO / 'projects/GUPNet/configs'
BASELINE = CONFIGS / 'gupnet_dla34_dlaneck-nodcn_bn_1xb2-2e_kitti-mini-cpu.py'
MOGDE = CONFIGS / 'mogde-gupnet_dla34_dlaneck-nodcn_bn_1xb2-2e_kitti-mini-cpu.py'
RANDOM_STEPS = ('RandomCameraPose', 'MoGDERandomFlip3D', 'RandomCropScale')


def _bilinear(img: np.ndarray, x: float, y: float) -> float:
    """Bilinear sample of ``img[y, x]`` at real-valued indices (zero outside)."""
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    total = 0.0
    for dy in (0, 1):
        for dx in (0, 1):
            xi, yi = x0 + dx, y0 + dy
            if 0 <= yi < img.shape[0] and 0 <= xi < img.shape[1]:
                total += (1 - abs(x - xi)) * (1 - abs(y - yi)) * img[yi, xi]
    return total


def test_roi_inputs_match_a_hand_crop() -> None:
    head = MoGDEGUPNetHead(in_channels=2, feat_channels=8)
    gen = torch.Generator().manual_seed(0)
    feat = torch.randn(2, 2, 10, 12, generator=gen, dtype=torch.float64)
    # a 3.5 x 3.5-cell box in image 1: bins of 0.5 cells, one sample at each bin centre
    box = torch.tensor([[2.0, 3.0, 5.5, 6.5]], dtype=torch.float64)
    P = torch.tensor(
        [[[700.0, 0.0, 20.0, 35.0], [0.0, 700.0, 14.0, 7.0], [0.0, 0.0, 1.0, 0.0]]],
        dtype=torch.float64,
    )
    out = head.roi_inputs(feat, torch.tensor([1]), box, torch.tensor([2]), P)
    assert out.shape == (1, 2 + 2 + 3, 7, 7)
    img = feat[1].numpy()
    for i in range(7):
        for j in range(7):
            # continuous cell coordinate of the bin centre; cell k's value sits at k + 0.5
            x = 2.0 + (j + 0.5) * 0.5
            y = 3.0 + (i + 0.5) * 0.5
            for c in range(2):
                assert float(out[0, c, i, j]) == pytest.approx(
                    _bilinear(img[c], x - 0.5, y - 0.5), abs=1e-6
                )
            # the ray at input pixel (4x, 4y) (stride 4) at depth 1
            assert float(out[0, 2, i, j]) == pytest.approx((4 * x - 20 - 35) / 700, abs=1e-9)
            assert float(out[0, 3, i, j]) == pytest.approx((4 * y - 14 - 7) / 700, abs=1e-9)
    assert out[0, 4:, :, :].sum(dim=(1, 2)).tolist() == [0.0, 0.0, 49.0]


@pytest.fixture(scope='module')
def data_root(tmp_path_factory) -> Path:
    """Two labelled frames of the KITTI root (kitti_mini, else the embedded ones), infos written."""
    frames = (KITTI_ROOT / 'ImageSets' / 'train.txt').read_text().split()[:2]
    root = tmp_path_factory.mktemp('kitti_two_frames_gupnet')
    (root / 'training').mkdir()
    (root / 'ImageSets').mkdir()
    for sub in ('image_2', 'calib', 'label_2'):
        (root / 'training' / sub).symlink_to(KITTI_ROOT / 'training' / sub)
    for split in ('train', 'val'):
        (root / 'ImageSets' / f'{split}.txt').write_text(''.join(f + '\n' for f in frames))
    create_kitti_infos(root, root, splits=['train', 'val'], progress=False)
    return root


def _cfg(path: Path, root: Path) -> Config:
    cfg = Config.fromfile(str(path))
    init_default_scope('mmdet3d')
    for key in ('train_dataloader', 'val_dataloader'):
        loader = cfg[key]
        loader.dataset.data_root = str(root) + '/'
        loader.dataset.ann_file = 'kitti_infos_train.pkl'
        loader.batch_size = 2
        loader.sampler = dict(type='DefaultSampler', shuffle=False)
    cfg.train_dataloader.dataset.pipeline = [
        p for p in cfg.train_dataloader.dataset.pipeline if p['type'] not in RANDOM_STEPS
    ]
    return cfg


@pytest.fixture()
def one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _model(cfg: Config, **head):
    torch.manual_seed(0)
    cfg.model.bbox_head.update(head)
    model = MODELS.build(cfg.model)
    model.init_weights()
    return model


def _batch(cfg: Config, key: str) -> dict:
    return next(iter(Runner.build_dataloader(cfg[key], seed=0)))


def _grads(module: torch.nn.Module) -> dict[str, float]:
    return {
        name: 0.0 if p.grad is None else float(p.grad.abs().sum())
        for name, p in module.named_parameters()
    }


@pytest.mark.parametrize('config', [BASELINE, MOGDE], ids=['baseline', 'mogde'])
def test_loss_on_real_batch(data_root: Path, config: Path, one_thread) -> None:
    cfg = _cfg(config, data_root)
    model = _model(cfg)
    model.train()
    data = model.data_preprocessor(_batch(cfg, 'train_dataloader'), True)
    losses = model(**data, mode='loss')
    head_terms = {k for k in losses if k.startswith('loss_') and k[5:] in GUPNET_TASKS}
    assert head_terms == {f'loss_{t}' for t in GUPNET_TASKS}
    assert all(torch.isfinite(losses[k]) and losses[k] > 0 for k in head_terms), losses
    total, _ = model.parse_losses(losses)
    total.backward()
    head = model.bbox_head
    for branch in ('heatmap', 'offset_2d', 'size_2d', 'depth', 'offset_3d', 'size_3d', 'heading'):
        grads = _grads(getattr(head, branch))
        assert all(g > 0 for g in grads.values()), (branch, grads)


@pytest.mark.parametrize('source, reaches', [('predicted', True), ('gt', False)])
def test_depth_loss_reaches_2d_size_through_h2d(
    data_root: Path, source: str, reaches: bool, one_thread
) -> None:
    cfg = _cfg(BASELINE, data_root)
    model = _model(cfg, train_roi_source=source)
    # 2D sizes of 5 cells (20 px): above the 1 px clamp of h2d, where the gradient passes
    torch.nn.init.constant_(model.bbox_head.size_2d[-1].bias, 5.0)
    model.train()
    data = model.data_preprocessor(_batch(cfg, 'train_dataloader'), True)
    model(**data, mode='loss')['loss_depth'].backward()
    size_grad = sum(_grads(model.bbox_head.size_2d).values())
    assert (size_grad > 0) == reaches, size_grad


def test_task_weights_scale_the_terms(data_root: Path, one_thread) -> None:
    cfg = _cfg(BASELINE, data_root)
    model = _model(cfg)
    model.train()
    data = model.data_preprocessor(_batch(cfg, 'train_dataloader'), True)
    with torch.no_grad():
        plain = model(**data, mode='loss')
        model.bbox_head.task_weights = dict(depth=0.0, heading=0.25)
        weighted = model(**data, mode='loss')
    assert float(weighted['loss_depth']) == 0.0
    assert float(weighted['loss_heading']) == pytest.approx(0.25 * float(plain['loss_heading']))
    assert float(weighted['loss_size2d']) == pytest.approx(float(plain['loss_size2d']))
    for task in GUPNET_TASKS:
        assert float(weighted[f'raw_{task}']) == pytest.approx(float(plain[f'loss_{task}']))
    _, log_vars = model.parse_losses(weighted)
    summed = sum(float(weighted[f'loss_{t}']) for t in GUPNET_TASKS)
    assert float(log_vars['loss']) == pytest.approx(summed, rel=1e-6)  # raw_* not summed
    model.bbox_head.task_weights = dict(dpeth=1.0)
    with pytest.raises(KeyError, match='dpeth'):
        model(**data, mode='loss')


@pytest.mark.parametrize('config', [BASELINE, MOGDE], ids=['baseline', 'mogde'])
def test_predict_on_real_batch(data_root: Path, config: Path, one_thread) -> None:
    cfg = _cfg(config, data_root)
    cfg.model.test_cfg = dict(topk=6, score_thr=0.0)
    if config == MOGDE:
        # a fusion that starts as the identity would make the fused check the baseline's
        cfg.model.fusion.zero_init_output = False
    model = _model(cfg)
    # 2D boxes of 5 cells: an untrained head's 1 px boxes give a depth sigma of hundreds of
    # metres, whose score exp(-sigma) is 0 in float32
    torch.nn.init.constant_(model.bbox_head.size_2d[-1].bias, 5.0)
    model.eval()
    batch = _batch(cfg, 'val_dataloader')
    data = model.data_preprocessor(batch, False)
    with torch.no_grad():
        samples = model(**data, mode='predict')
        if config == MOGDE:  # the head reads the fused features: GDE and fusion run first
            feats, gde_out = model.extract_feat_and_ground(data['inputs'], data['data_samples'])
            assert gde_out is not None and torch.isfinite(gde_out['ground_depth']).all()
            # not the plain features: re-deriving from those would not match the predictions
            level = model.fusion_level
            assert not torch.allclose(feats[level], model.extract_feat(data['inputs'])[level])
        else:
            feats = model.extract_feat(data['inputs'])
        heatmap, offset_2d, size_2d, feat = model.bbox_head(feats)
    assert len(samples) == 2
    for i, sample in enumerate(samples):
        pred = sample.pred_instances_3d
        assert isinstance(pred.bboxes_3d, CameraInstance3DBoxes)
        assert len(pred.bboxes_3d) == 6 and pred.scores_3d.shape == (6,)
        assert torch.isfinite(pred.bboxes_3d.tensor).all()
        assert pred.labels_3d.min() >= 0 and pred.labels_3d.max() < 3
        # the same peaks, then mmdet3d's own projection of each decoded gravity centre must
        # land on peak + 3D offset (input pixels), its depth be the RoI depth, its score the
        # peak times exp(-sigma), sigma = sqrt(Var depth) in metres
        heat = get_local_maximum(torch.sigmoid(heatmap[i : i + 1]).clamp(1e-4, 1 - 1e-4))
        peak, _, labels, ys, xs = get_topk_from_heatmap(heat, k=6)
        ys, xs = ys[0].long(), xs[0].long()
        cells = torch.stack([xs, ys], 1).float()
        centre = cells + offset_2d[i, :, ys, xs].T
        size = size_2d[i, :, ys, xs].T
        P = torch.as_tensor(np.asarray(sample.metainfo['input_cam2img']), dtype=torch.float32)
        with torch.no_grad():
            roi = model.bbox_head.roi_forward(
                feat[i : i + 1],
                torch.zeros(6, dtype=torch.long),
                torch.cat([centre - size / 2, centre + size / 2], 1),
                labels[0],
                P[:3].expand(6, 3, 4),
            )
        assert torch.equal(pred.labels_3d, labels[0])
        uv = points_cam2img(pred.bboxes_3d.gravity_center, P)
        assert torch.allclose(uv, (cells + roi['offset_3d']) * 4, atol=1e-2)
        assert torch.allclose(pred.bboxes_3d.gravity_center[:, 2], roi['depth'], rtol=1e-5)
        expected = peak[0] * torch.exp(-torch.sqrt(torch.exp(roi['depth_log_var'])))
        assert torch.allclose(pred.scores_3d, expected, rtol=1e-5)


def test_score_is_gupnets_hand_worked() -> None:
    """One peak of heat 0.8 (logit ln 4) whose depth has log-variance 2 ln 0.5, i.e. sigma =
    0.5 m: GUPNet's score is 0.8 exp(-0.5) = 0.8 x 0.60653066 = 0.48522453."""
    head = MoGDEGUPNetHead(in_channels=2, feat_channels=8, test_cfg=dict(topk=1, score_thr=0.0))
    heatmap = torch.full((1, 3, 4, 5), -9.0)
    heatmap[0, 2, 1, 3] = math.log(4.0)
    zeros = torch.zeros(1, 2, 4, 5)

    def fixed_roi(feat, batch_idx, boxes, labels, cam2img):
        return dict(
            depth=torch.tensor([20.0]),
            depth_log_var=torch.tensor([2 * math.log(0.5)]),
            offset_3d=torch.tensor([[0.5, 0.5]]),
            size_offset=torch.zeros(1, 3),
            h3d_log_var=torch.zeros(1),
            heading=torch.zeros(1, 24),
        )

    head.roi_forward = fixed_roi
    P = [[700.0, 0.0, 10.0, 0.0], [0.0, 700.0, 8.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    meta = dict(input_cam2img=P, box_type_3d=CameraInstance3DBoxes)
    (res,) = head.predict_by_feat(heatmap, zeros, zeros, torch.zeros(1, 2, 4, 5), [meta])
    assert res.labels_3d.tolist() == [2]
    assert res.scores_3d.tolist() == pytest.approx([0.48522453], abs=1e-7)
    assert head.bbox_coder.decode_score(
        torch.tensor([0.8]), torch.tensor([2 * math.log(0.5)])
    ).item() == pytest.approx(0.48522453, abs=1e-7)


def test_predict_reads_the_camera_of_a_stock_affine_resize() -> None:
    """Metas of mmdet3d's stock AffineResize (no ``input_cam2img``, ``trans_mat`` to the
    stride-4 output): the head derives the input camera with its own stride as the down
    ratio. Unaugmented 1242x375 -> 1280x384: s = 1280 / 1242 and the centre maps to the
    output centre, so K' = diag(s, s, 1) K + the shift (640 - s 621, 192 - s 187.5)."""
    head = MoGDEGUPNetHead(in_channels=2, feat_channels=8, test_cfg=dict(topk=1, score_thr=0.0))
    heatmap = torch.full((1, 3, 4, 5), -9.0)
    heatmap[0, 2, 1, 3] = math.log(4.0)
    zeros = torch.zeros(1, 2, 4, 5)
    seen = []

    def fixed_roi(feat, batch_idx, boxes, labels, cam2img):
        seen.append(cam2img)
        return dict(
            depth=torch.tensor([20.0]),
            depth_log_var=torch.zeros(1),
            offset_3d=torch.tensor([[0.5, 0.5]]),
            size_offset=torch.zeros(1, 3),
            h3d_log_var=torch.zeros(1),
            heading=torch.zeros(1, 24),
        )

    head.roi_forward = fixed_roi
    f, cx, cy = 721.5377, 609.5593, 172.854
    P0 = [[f, 0.0, cx, 0.0], [0.0, f, cy, 0.0], [0.0, 0.0, 1.0, 0.0]]
    so = 320 / 1242  # trans_mat: to the 320x96 output
    trans_mat = [[so, 0.0, 160 - so * 621.0], [0.0, so, 48 - so * 187.5], [0.0, 0.0, 1.0]]
    meta = dict(
        cam2img=P0,
        ori_shape=(375, 1242),
        img_shape=(384, 1280, 3),
        trans_mat=trans_mat,
        affine_aug=False,
        box_type_3d=CameraInstance3DBoxes,
    )
    head.predict_by_feat(heatmap, zeros, zeros, torch.zeros(1, 2, 4, 5), [meta])
    s = 1280 / 1242
    want = torch.tensor(
        [[s * f, 0.0, s * cx + 640 - s * 621.0], [0.0, s * f, s * cy + 192 - s * 187.5]]
    )
    torch.testing.assert_close(seen[0][0, :2, :3].double(), want.double(), atol=1e-3, rtol=0)
