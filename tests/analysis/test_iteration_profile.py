"""The training-iteration profile: its stages partition a real iteration of a kitti-mini config."""

from __future__ import annotations

from pathlib import Path

import pytest
from data_helpers import EMBEDDED
from mmengine.config import Config

from mogde_plugin.analysis.iteration_profile import format_profile, profile_training
from mogde_plugin.analysis.overfit_run import make_data_root
from mogde_plugin.utils.data_paths import repo_root

CONFIG = (
    repo_root()
    / 'projects/SMOKE/configs/mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
)


def test_stages_partition_a_real_iteration(tmp_path: Path) -> None:
    cfg = Config.fromfile(str(CONFIG))
    cfg.work_dir = str(tmp_path)
    root = make_data_root(['000008', '000021'], EMBEDDED, tmp_path / 'data')  # fresh infos
    cfg.train_dataloader.dataset.data_root = str(root) + '/'
    cfg.train_dataloader.dataset.ann_file = 'kitti_infos_train.pkl'
    for step in cfg.train_dataloader.dataset.pipeline:
        if step['type'].endswith('AffineResize'):
            step['img_scale'] = (128, 64)
    prof = profile_training(cfg, iters=2, warmup=1)
    stages = prof['stages']
    # the detector's parts that run in its loss forward, each timed by its own hooks
    for part in ('backbone', 'neck', 'gde', 'fusion', 'bbox_head'):
        assert stages[f'forward:{part}'] > 0, part
    assert list(stages)[:2] == ['data', 'preprocess'] and list(stages)[-2:] == ['backward', 'step']
    # the stages are consecutive intervals of each iteration: they add up to its wall time
    assert sum(stages.values()) == pytest.approx(prof['iteration_s'], rel=1e-6)
    assert prof['batch_size'] == 2 and prof['iters'] == 2
    table = format_profile(prof)
    assert '| forward:backbone |' in table and 'ms per iteration' in table.splitlines()[0]
    with pytest.raises(ValueError, match='iters must be >= 1'):
        profile_training(cfg, iters=0)
