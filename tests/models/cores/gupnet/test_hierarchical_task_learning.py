"""Hierarchical task learning: the weights against hand computations, and the hook in a real
mmengine training of the GUPNet kitti-mini model (weights logged, statistics resumed)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT
from mmengine.config import Config
from mmengine.runner import Runner

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.models.cores.gupnet import (
    GUPNET_TASK_GRAPH,
    MoGDEHierarchicalTaskLearningHook,
    htl_weights,
    loss_drop,
)
from mogde_plugin.utils.data_paths import repo_root

TASKS = ('heatmap', 'size2d', 'offset2d', 'offset3d', 'size3d', 'heading', 'depth')
CHILDREN = ('offset3d', 'size3d', 'heading', 'depth')


def _window(**columns) -> np.ndarray:
    """A (K, 7) window: the named columns given, the others constant 1."""
    k = len(next(iter(columns.values())))
    return np.stack([np.asarray(columns.get(t, [1.0] * k), dtype=float) for t in TASKS], 1)


def test_loss_drop_by_hand() -> None:
    # lag-2 drops of [10, 8, 6, 5, 4.5]: 10 - 6, 8 - 5, 6 - 4.5 -> mean (4 + 3 + 1.5) / 3
    assert loss_drop(np.array([[10.0], [8.0], [6.0], [5.0], [4.5]]))[0] == pytest.approx(8.5 / 3)
    with pytest.raises(ValueError, match='window'):
        loss_drop(np.zeros((2, 3)))


def test_weights_before_the_window_is_full() -> None:
    w, init = htl_weights(_window(size2d=[3.0, 2.0]), TASKS, 2, 140, None)
    assert init is None
    assert {t: w[t] for t in ('heatmap', 'size2d', 'offset2d')} == dict.fromkeys(
        ('heatmap', 'size2d', 'offset2d'), 1.0
    )
    assert all(w[t] == 0.0 for t in CHILDREN)


def test_weights_by_hand() -> None:
    first = _window(
        size2d=[10, 8, 6, 5, 4.5],  # drop 8.5 / 3
        offset2d=[2, 1.8, 1.5, 1.4, 1.2],  # drop 0.4
        size3d=[5, 4, 3, 2, 1],  # drop 2
    )
    w, init = htl_weights(first, TASKS, 4, 140, None)
    # first full window: it is its own reference, c = 1 - 1 = 0 for the three; t = 0
    assert init.tolist() == pytest.approx([0.0, 8.5 / 3, 0.4, 0.0, 2.0, 0.0, 0.0])
    assert all(w[t] == 0.0 for t in CHILDREN)
    later = _window(
        size2d=[4.5, 4.4, 4.2, 4.1, 4.0],  # drop 0.8 / 3: c = 1 - 0.094118 = 0.905882
        offset2d=[1.2, 1.2, 1.1, 1.1, 1.1],  # drop 0.2 / 3: c = 1 - 0.166667 = 0.833333
        size3d=[1, 1, 1, 1, 0.7],  # drop 0.1: c = 1 - 0.05 = 0.95
    )
    w, init2 = htl_weights(later, TASKS, 50, 140, init)
    assert init2 is init
    # t = (50 - 5) / (140 - 5) = 1/3
    # offset3d, size3d, heading: (1/3)^(1 - 0.905882 * 0.833333) = (1/3)^0.245098 = 0.763939
    # depth: (1/3)^(1 - 0.905882 * 0.833333 * 0.95) = (1/3)^0.282843 = 0.732908
    for task in ('offset3d', 'size3d', 'heading'):
        assert w[task] == pytest.approx(0.763939, abs=1e-6)
    assert w['depth'] == pytest.approx(0.732908, abs=1e-6)
    assert w['heatmap'] == w['size2d'] == w['offset2d'] == 1.0
    # after T every weight is 1
    w, _ = htl_weights(later, TASKS, 140, 140, init)
    assert all(v == 1.0 for v in w.values())


def test_parents_without_progress_release_the_child() -> None:
    # first window with rising 2D losses: no drop to measure against (c = 1): weight t^0 = 1
    flat = _window(size2d=[1, 1.1, 1.2, 1.3, 1.4], offset2d=[1, 1, 1, 1, 1])
    w, _ = htl_weights(flat, TASKS, 4, 140, None)
    assert w['offset3d'] == 1.0


def test_faster_parents_are_clipped() -> None:
    # both 2D parents drop 3x faster than in their first window: ratio 3 -> clipped to 1, c = 0,
    # weight t^1 (not t^(1 - 4), which would exceed 1)
    init = np.array([0.0, 0.1, 0.1, 0.0, 0.0, 0.0, 0.0])
    fast = _window(size2d=[1.6, 1.3, 1.0, 0.7, 0.4], offset2d=[1.6, 1.3, 1.0, 0.7, 0.4])
    w, _ = htl_weights(fast, TASKS, 50, 140, init)
    assert w['offset3d'] == pytest.approx(1 / 3)
    w, _ = htl_weights(fast, TASKS, 4, 140, init)
    assert w['offset3d'] == 0.0


def test_missing_task_column() -> None:
    with pytest.raises(KeyError, match='depth'):
        htl_weights(np.zeros((5, 6)), TASKS[:-1], 5, 140, None)


# ---------------------------------------------------------------------- the hook in a run
CONFIG = (
    repo_root() / 'projects/GUPNet/configs/gupnet_dla34_dlaneck-nodcn_bn_1xb2-2e_kitti-mini-cpu.py'
)
RANDOM_STEPS = ('RandomCameraPose', 'MoGDERandomFlip3D', 'RandomCropScale')
EPOCHS, K = 5, 3


@pytest.fixture(scope='module')
def data_root(tmp_path_factory) -> Path:
    frames = (KITTI_ROOT / 'ImageSets' / 'train.txt').read_text().split()[:2]
    root = tmp_path_factory.mktemp('kitti_two_frames_htl')
    (root / 'training').mkdir()
    (root / 'ImageSets').mkdir()
    for sub in ('image_2', 'calib', 'label_2'):
        (root / 'training' / sub).symlink_to(KITTI_ROOT / 'training' / sub)
    (root / 'ImageSets' / 'train.txt').write_text(''.join(f + '\n' for f in frames))
    create_kitti_infos(root, root, splits=['train'], progress=False)
    return root


def _runner(root: Path, work_dir: Path, epochs: int, resume_from: Path | None = None) -> Runner:
    cfg = Config.fromfile(str(CONFIG))
    loader = cfg.train_dataloader
    loader.dataset.data_root = str(root) + '/'
    loader.dataset.ann_file = 'kitti_infos_train.pkl'
    loader.sampler = dict(type='DefaultSampler', shuffle=False)
    loader.dataset.pipeline = [p for p in loader.dataset.pipeline if p['type'] not in RANDOM_STEPS]
    cfg.train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=epochs, val_interval=100)
    cfg.param_scheduler = []
    for key in (
        'val_dataloader',
        'val_evaluator',
        'val_cfg',
        'test_dataloader',
        'test_evaluator',
        'test_cfg',
    ):
        cfg[key] = None
    cfg.custom_hooks = [dict(type='MoGDEHierarchicalTaskLearningHook', stat_epochs=K)]
    cfg.work_dir = str(work_dir)
    cfg.randomness = dict(seed=0)
    if resume_from is not None:
        cfg.resume = True
        cfg.load_from = str(resume_from)
    return Runner.from_cfg(cfg)


def _hook(runner: Runner) -> MoGDEHierarchicalTaskLearningHook:
    (hook,) = [h for h in runner.hooks if isinstance(h, MoGDEHierarchicalTaskLearningHook)]
    return hook


@pytest.fixture(scope='module')
def trained(data_root: Path, tmp_path_factory) -> dict:
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        work_dir = tmp_path_factory.mktemp('htl_run')
        runner = _runner(data_root, work_dir, EPOCHS)
        runner.train()
        hub = runner.message_hub
        logged = {
            t: hub.get_scalar(f'train/htl_weight_{t}').data[0].tolist() for t in GUPNET_TASK_GRAPH
        }
        raw = np.stack([hub.get_scalar(f'train/raw_{t}').data[0] for t in TASKS], 1)
        hook = _hook(runner)
        return dict(
            work_dir=work_dir,
            logged=logged,
            raw=raw,
            history=[list(r) for r in hook.history],
            init_drop=list(hook.init_drop),
        )
    finally:
        torch.set_num_threads(old)


def test_hook_logs_weights_every_iteration(trained: dict) -> None:
    logged = trained['logged']
    # one iteration per epoch (2 frames, batch 2)
    assert all(len(v) == EPOCHS for v in logged.values())
    for task in ('heatmap', 'size2d', 'offset2d'):
        assert logged[task] == [1.0] * EPOCHS
    # the window (the untrained pass + one loss per epoch) is full from epoch K - 1 on,
    # and t = clip((epoch - K) / (EPOCHS - K), 0, 1) is 0 up to epoch K
    for task in CHILDREN:
        assert logged[task][: K - 1] == [0.0] * (K - 1)


def test_hook_weights_follow_the_logged_losses(trained: dict) -> None:
    raw, logged = trained['raw'], trained['logged']
    # the hook's epoch means are the logged raw losses (one iteration per epoch)
    assert np.allclose(trained['history'], raw[-K:])
    # last epoch (index 4): window = losses of epochs 1..3; one lag-2 drop L1 - L3
    init = np.asarray(trained['init_drop'])
    drop = raw[1] - raw[3]
    col = {t: k for k, t in enumerate(TASKS)}
    t = (4 - K) / (EPOCHS - K)

    def c(task: str) -> float:
        j = col[task]
        return 1.0 - min(max(drop[j] / init[j], 0.0), 1.0) if init[j] > 1e-12 else 1.0

    for task in CHILDREN:
        prod = math.prod(c(p) for p in GUPNET_TASK_GRAPH[task])
        assert logged[task][4] == pytest.approx(t ** (1.0 - prod), abs=1e-9), task


def test_hook_statistics_survive_resume(trained: dict, data_root: Path, tmp_path) -> None:
    ckpt = trained['work_dir'] / f'epoch_{EPOCHS}.pth'
    assert ckpt.is_file()
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        runner = _runner(data_root, tmp_path, EPOCHS + 1, resume_from=ckpt)
        runner.train()
    finally:
        torch.set_num_threads(old)
    hook = _hook(runner)
    # no untrained pass: the saved window went on by one epoch
    assert np.allclose(hook.history[:-1], trained['history'][1:])
    assert hook.init_drop == pytest.approx(trained['init_drop'])
