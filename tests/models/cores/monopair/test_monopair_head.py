"""The MonoPair-style head on a real batch: two KITTI frames through the kitti-mini config's
own pipelines (random augmentations off), the model built through the registry.

Checked:

- ``loss``: every term finite, every branch gets a gradient, a few Adam steps lower the total;
- ``predict``: ``CameraInstance3DBoxes`` with scores and labels per image;
- maps that hold the encoded ground truth (the coder's targets written into the branch
  outputs) decode, with and without the pair adjustment, to the ground-truth boxes
  (3D IoU > 0.99 by the package's exact rotated-box overlap), and the adjustment uses pairs;
- batched decoding (pairs and least squares over the whole batch at once) equals decoding
  each image alone;
- a batch without ``input_cam2img`` fails with a message naming the image.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.config import Config
from mmengine.optim import build_optim_wrapper
from mmengine.registry import init_default_scope
from mmengine.runner import Runner

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.evaluation.rotated_iou import box3d_overlap
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
CONFIG = (
    REPO / 'projects/MonoPair/configs/monopair_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
)
FRAMES = ('000038', '000021')  # 11 and 6 labelled cars; in kitti_mini and the embedded frames
LOSS_NAMES = {
    'loss_cls',
    'loss_offset_2d',
    'loss_size_2d',
    'loss_offset_3d',
    'loss_depth',
    'loss_size_3d',
    'loss_heading',
    'loss_pair_cls',
    'loss_pair_offset',
}


@pytest.fixture(scope='module')
def cfg(tmp_path_factory) -> Config:
    """The kitti-mini config on the two frames (train = val), random augmentations off."""
    root = tmp_path_factory.mktemp('kitti_two_frames')
    (root / 'training').mkdir()
    (root / 'ImageSets').mkdir()
    for sub in ('image_2', 'calib', 'label_2'):
        (root / 'training' / sub).symlink_to(KITTI_ROOT / 'training' / sub)
    for split in ('train', 'val'):
        (root / 'ImageSets' / f'{split}.txt').write_text(''.join(f + '\n' for f in FRAMES))
    create_kitti_infos(root, root, splits=['train', 'val'], progress=False)
    cfg = Config.fromfile(str(CONFIG))  # imports mogde_plugin (custom_imports)
    init_default_scope('mmdet3d')
    for key in ('train_dataloader', 'val_dataloader'):
        loader = cfg[key]
        loader.dataset.data_root = str(root) + '/'
        loader.dataset.ann_file = 'kitti_infos_train.pkl'
        loader.batch_size = 2
        loader.num_workers = 0
        loader.persistent_workers = False
        loader.sampler = dict(type='DefaultSampler', shuffle=False)
    cfg.train_dataloader.dataset.pipeline = [
        p
        for p in cfg.train_dataloader.dataset.pipeline
        if p['type'] not in cfg.ground_pose_augmentations
    ]
    return cfg


@pytest.fixture(autouse=True)
def one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _model(cfg: Config) -> torch.nn.Module:
    from mmdet3d.registry import MODELS

    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    model.init_weights()
    return model


@pytest.fixture(scope='module')
def batch(cfg: Config) -> dict:
    batch = next(iter(Runner.build_dataloader(cfg.train_dataloader, seed=0)))
    assert len(batch['data_samples']) == len(FRAMES)
    return batch


@pytest.fixture(scope='module')
def training_run(cfg: Config, batch: dict) -> dict:
    """Six Adam steps on the fixed batch; losses per step and the first step's gradients."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = _model(cfg)
        model.train()
        optim = build_optim_wrapper(
            model, dict(type='OptimWrapper', optimizer=dict(type='Adam', lr=1e-3))
        )
        steps, first_grads = [], None
        for _ in range(6):
            data = model.data_preprocessor(batch, True)
            losses = model(**data, mode='loss')
            total, log_vars = model.parse_losses(losses)
            optim.backward(total)
            if first_grads is None:
                first_grads = {
                    n: (p.grad.abs().sum().item() if p.grad is not None else 0.0)
                    for n, p in model.bbox_head.named_parameters()
                }
            steps.append(dict(total=float(total.detach()), terms=dict(log_vars)))
            optim.step()
            optim.zero_grad()
        return dict(model=model, steps=steps, first_grads=first_grads)
    finally:
        torch.set_num_threads(old)


def test_loss_terms_are_named_and_finite(training_run: dict) -> None:
    for i, step in enumerate(training_run['steps']):
        terms = {k: v for k, v in step['terms'].items() if k != 'loss'}
        assert set(terms) == LOSS_NAMES, set(terms) ^ LOSS_NAMES
        bad = {k: v for k, v in terms.items() if not math.isfinite(v)}
        assert not bad, f'step {i}: {bad}'


def test_every_branch_gets_a_gradient(training_run: dict) -> None:
    grads = training_run['first_grads']
    assert grads and all(g > 0 for g in grads.values()), {n: g for n, g in grads.items() if not g}


def test_total_loss_falls(training_run: dict) -> None:
    totals = [s['total'] for s in training_run['steps']]
    assert np.mean(totals[-2:]) < 0.8 * np.mean(totals[:2]), totals


def test_predict_returns_camera_boxes(training_run: dict, cfg: Config) -> None:
    model = training_run['model']
    model.eval()
    model.bbox_head.test_cfg['score_thr'] = 0.0
    try:
        val = next(iter(Runner.build_dataloader(cfg.val_dataloader, seed=0)))
        with torch.no_grad():
            samples = model.test_step(val)
    finally:
        model.bbox_head.test_cfg['score_thr'] = cfg.model.test_cfg.score_thr
    assert len(samples) == len(FRAMES)
    for sample in samples:
        pred = sample.pred_instances_3d
        assert isinstance(pred.bboxes_3d, CameraInstance3DBoxes)
        n = len(pred.bboxes_3d)
        assert n == cfg.model.test_cfg.topk
        assert pred.scores_3d.shape == (n,) and pred.labels_3d.shape == (n,)
        assert torch.isfinite(pred.bboxes_3d.tensor).all()


def _logit(p: torch.Tensor) -> torch.Tensor:
    p = p.clamp(1e-4, 1 - 1e-4)
    return torch.log(p / (1 - p))


def _ground_truth_maps(head, batch: dict) -> tuple[dict, list[dict], list]:
    """Branch outputs that hold the coder's targets of the batch (log-variances -4)."""
    samples = batch['data_samples']
    metas = [s.metainfo for s in samples]
    h, w = (int(round(s / head.bbox_coder.stride)) for s in metas[0]['pad_shape'][:2])
    t = head.get_targets(
        [s.gt_instances_3d for s in samples], [s.gt_instances for s in samples], (h, w), metas
    )
    B = len(samples)
    uncertain = ('offset_3d', 'depth', 'pair_offset')
    maps = {
        name: torch.full((B, ch, h, w), -4.0 if name in uncertain else 0.0)
        for name, ch in head.branch_channels.items()
    }
    maps['heatmap'] = _logit(t['heatmap'])
    maps['pair_heatmap'] = _logit(t['pair_heatmap'])
    nb = head.bbox_coder.num_heading_bins
    heading = torch.full((len(t['indices']), 2 * nb), -10.0)
    heading[torch.arange(len(t['indices'])), t['heading_bin']] = 10.0
    heading[torch.arange(len(t['indices'])), nb + t['heading_bin']] = t['heading_res'].float()
    values = dict(
        offset_2d=t['offset_2d'],
        size_2d=t['size_2d'],
        size_3d=t['log_size'],
        heading=heading,
    )
    b, idx = t['batch'], t['indices']
    y, x = idx // w, idx % w
    for name, v in values.items():
        maps[name][b, :, y, x] = v.float()
    maps['offset_3d'][b, :2, y, x] = t['offset_3d'].float()
    maps['depth'][b, 0, y, x] = -torch.log(t['depth']).float()
    pb, pidx = t['pair_batch'], t['pair_indices']
    maps['pair_offset'][pb, :3, pidx // w, pidx % w] = t['pair_offset'].float()
    return maps, metas, [s.gt_instances_3d.bboxes_3d for s in samples]


@pytest.mark.parametrize('adjust', [False, True])
def test_ground_truth_maps_decode_to_the_ground_truth(cfg: Config, batch: dict, adjust) -> None:
    head = _model(cfg).bbox_head
    maps, metas, gt_boxes = _ground_truth_maps(head, batch)
    results = head.predict_by_feat(maps, metas, cfg=dict(adjust_locations=adjust))
    for res, gt in zip(results, gt_boxes):
        assert isinstance(res.bboxes_3d, CameraInstance3DBoxes)
        iou = box3d_overlap(res.bboxes_3d.tensor.double(), gt.tensor.double())  # (pred, gt)
        best = iou.max(dim=0).values
        assert (best > 0.99).all(), best
    if adjust:
        cam2img = torch.stack([torch.as_tensor(m['input_cam2img'])[:3] for m in metas]).float()
        out = head.decode_batch(maps, cam2img, dict(head.test_cfg, adjust_locations=True))
        assert out['pair_mask'].any(), 'the adjustment used no pair'


def test_batched_decoding_equals_per_image(training_run: dict, batch: dict) -> None:
    model = training_run['model']
    model.eval()
    head = model.bbox_head
    with torch.no_grad():
        data = model.data_preprocessor(batch, False)
        maps = model._forward(data['inputs'], data['data_samples'])[0]
    metas = [s.metainfo for s in batch['data_samples']]
    cam2img = torch.stack([torch.as_tensor(m['input_cam2img'])[:3] for m in metas]).float()
    cfg = dict(head.test_cfg, score_thr=0.0, pair_score_thr=0.0, adjust_locations=True)
    both = head.decode_batch(maps, cam2img, cfg)
    assert both['pair_mask'].any()
    assert not torch.allclose(both['centers_3d'], both['centers_init'])
    for b in range(len(metas)):
        one = head.decode_batch({k: v[b : b + 1] for k, v in maps.items()}, cam2img[b : b + 1], cfg)
        for key in ('scores', 'labels', 'boxes_3d', 'pair_mask'):
            if key == 'boxes_3d':
                assert torch.allclose(both[key][b], one[key][0], atol=1e-4), key
            else:
                assert torch.equal(both[key][b], one[key][0]), key


def test_missing_input_cam2img_is_a_clear_error(cfg: Config, batch: dict) -> None:
    head = _model(cfg).bbox_head
    maps = {k: torch.zeros(1, c, 24, 80) for k, c in head.branch_channels.items()}
    meta = {k: v for k, v in batch['data_samples'][0].metainfo.items() if k != 'input_cam2img'}
    with pytest.raises(KeyError, match=rf'(?=.*input_cam2img)(?=.*{FRAMES[0]})'):  # any order
        head.predict_by_feat(maps, [meta])
