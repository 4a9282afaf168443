"""The provenance hook writes the code's commit into a real checkpoint that mmengine saves."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import torch
from mmengine.config import Config
from mmengine.model import BaseModel
from mmengine.runner import Runner
from torch.utils.data import Dataset

from mogde_plugin.utils.data_paths import repo_root
from mogde_plugin.utils.provenance import PROVENANCE_KEY, MoGDEProvenanceHook


class _Line(BaseModel):
    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))

    def forward(self, inputs, data_samples=None, mode='loss'):
        return dict(loss=((self.w - torch.as_tensor(inputs).float()) ** 2).mean())


class _Ones(Dataset):
    def __len__(self) -> int:
        return 4

    def __getitem__(self, i: int):
        return dict(inputs=1.0)


def test_checkpoint_meta_names_the_commit(tmp_path: Path) -> None:
    if shutil.which('git') is None:
        pytest.skip('git is not installed')
    head = subprocess.run(
        ['git', 'rev-parse', 'HEAD'], cwd=repo_root(), capture_output=True, text=True
    )
    if head.returncode != 0:
        pytest.skip('not a git checkout')
    runner = Runner(
        model=_Line(),
        work_dir=str(tmp_path),
        train_dataloader=dict(
            dataset=_Ones(), sampler=dict(type='DefaultSampler', shuffle=False), batch_size=2
        ),
        optim_wrapper=dict(optimizer=dict(type='SGD', lr=0.1)),
        train_cfg=dict(by_epoch=True, max_epochs=1),
        default_hooks=dict(
            checkpoint=dict(type='CheckpointHook', interval=1),
            provenance=dict(type='MoGDEProvenanceHook'),
        ),
        cfg=Config(dict(model=dict(type='Line'))),
        default_scope='mmdet3d',
    )
    runner.train()
    meta = torch.load(tmp_path / 'epoch_1.pth', map_location='cpu', weights_only=True)['meta']
    assert meta[PROVENANCE_KEY]['git_commit'] == head.stdout.strip()
    assert isinstance(meta[PROVENANCE_KEY]['git_uncommitted'], list)
    assert "type='Line'" in meta['cfg']  # mmengine's own record of the training config


def test_hook_fills_a_checkpoint_without_meta() -> None:
    checkpoint: dict = {}
    MoGDEProvenanceHook().before_save_checkpoint(None, checkpoint)
    assert set(checkpoint['meta'][PROVENANCE_KEY]) == {
        'git_commit',
        'git_uncommitted',
        'mogde_plugin',
    }
