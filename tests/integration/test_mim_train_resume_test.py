"""`mim train` / `--resume` / `mim test` round trip on the embedded KITTI frames.

Real mmdet3d tools (through openmim), real files, real checkpoints under torch >= 2.6: the
package's checkpoint allow-list (mogde_plugin.utils.checkpoint) is what makes the resume and
the test steps load their checkpoints.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from _helpers import ROOT, mim, run

CONFIG = (
    ROOT / 'projects/SMOKE/configs/mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
)

pytestmark = pytest.mark.slow


def _cfg_options(root: Path, epochs: int) -> list[str]:
    val = str(root / 'kitti_infos_val.pkl')
    return [
        '--cfg-options',
        f'train_cfg.max_epochs={epochs}',
        f'train_dataloader.dataset.data_root={root}/',
        f'val_dataloader.dataset.data_root={root}/',
        f'test_dataloader.dataset.data_root={root}/',
        f'val_evaluator.ann_file={val}',
        f'test_evaluator.ann_file={val}',
        'train_cfg.val_interval=100',
        # two training frames: one iteration per epoch keeps the runs short (KittiMetric
        # needs every frame of its ann_file, so the test step sees all six)
        'train_dataloader.dataset.indices=2',
    ]


def test_train_resume_test(data_root: Path, tmp_path: Path) -> None:
    work = tmp_path / 'work'
    train = mim() + [
        'train',
        'mmdet3d',
        str(CONFIG),
        '--work-dir',
        str(work),
        '--launcher',
        'none',
    ]
    run(train + _cfg_options(data_root, epochs=1), ROOT)
    first = work / 'epoch_1.pth'
    assert first.is_file()
    assert (work / 'last_checkpoint').read_text().strip().endswith('epoch_1.pth')

    out = run(train + ['--resume'] + _cfg_options(data_root, epochs=2), ROOT)
    assert re.search(r'resumed epoch: 1, iter: \d+', out), out[-3000:]
    assert (work / 'epoch_2.pth').is_file()

    test = mim() + ['test', 'mmdet3d', str(CONFIG), '--checkpoint', str(work / 'epoch_2.pth')]
    out = run(
        test + ['--work-dir', str(work), '--launcher', 'none'] + _cfg_options(data_root, 2), ROOT
    )
    assert 'Car AP40@0.70, 0.70, 0.70' in out
    # mmengine records the test metrics of the run in a json file named after the run
    metrics = sorted(work.glob('*/*.json'))
    assert metrics, 'mim test wrote no metrics file'
    record = json.loads(metrics[-1].read_text().splitlines()[-1])
    keys = [k for k in record if k.endswith('Car_3D_AP40_moderate_strict')]
    assert keys and 0.0 <= record[keys[0]] <= 100.0
