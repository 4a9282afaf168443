"""mmengine checkpoints load under torch >= 2.6 with weights_only=True, and nothing more does."""

from __future__ import annotations

import io
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from torch import nn

import mogde_plugin  # noqa: F401  (registers the allow-list)

TOY_RUN = textwrap.dedent(
    """
    import sys, torch
    from torch import nn
    from torch.utils.data import Dataset
    from mmengine.model import BaseModel
    from mmengine.runner import Runner

    class Toy(BaseModel):
        def __init__(self):
            super().__init__()
            self.lin = nn.Linear(2, 1)

        def forward(self, x, mode='tensor'):
            x = torch.stack(x) if isinstance(x, list) else x
            out = self.lin(x)
            return dict(loss=((out - 1) ** 2).mean()) if mode == 'loss' else out

    class Data(Dataset):
        def __len__(self):
            return 8

        def __getitem__(self, i):
            return dict(x=torch.full((2,), float(i)))

    Runner(
        model=Toy(), work_dir=sys.argv[1],
        train_dataloader=dict(dataset=Data(), batch_size=2,
                              sampler=dict(type='DefaultSampler', shuffle=False)),
        optim_wrapper=dict(optimizer=dict(type='SGD', lr=0.01)),
        param_scheduler=dict(type='MultiStepLR', milestones=[1]),
        train_cfg=dict(by_epoch=True, max_epochs=1),
        default_hooks=dict(checkpoint=dict(type='CheckpointHook', interval=1)),
    ).train()
    """
)


@pytest.fixture(scope='module')
def mmengine_checkpoint(tmp_path_factory) -> Path:
    """A checkpoint written by a real mmengine Runner (message hub, numpy, scheduler)."""
    work = tmp_path_factory.mktemp('toy_run')
    script = work / 'toy.py'
    script.write_text(TOY_RUN)
    subprocess.run([sys.executable, str(script), str(work)], check=True, capture_output=True)
    ckpt = work / 'epoch_1.pth'
    assert ckpt.is_file()
    return ckpt


def test_plain_torch_cannot_load_mmengine_checkpoint(mmengine_checkpoint: Path) -> None:
    """The bug being fixed: without the allow-list, torch 2.13 refuses the file."""
    code = (
        'import sys, torch\n'
        'try:\n'
        '    torch.load(sys.argv[1])\n'
        'except Exception as e:\n'
        '    print(type(e).__name__)\n'
        '    sys.exit(3)\n'
    )
    res = subprocess.run(
        [sys.executable, '-c', code, str(mmengine_checkpoint)], capture_output=True, text=True
    )
    assert res.returncode == 3, res.stdout + res.stderr
    assert 'UnpicklingError' in res.stdout


def test_mmengine_checkpoint_loads_weights_only(mmengine_checkpoint: Path) -> None:
    ckpt = torch.load(mmengine_checkpoint, weights_only=True)
    assert set(ckpt) >= {'meta', 'state_dict', 'optimizer', 'message_hub', 'param_schedulers'}
    loss = ckpt['message_hub']['log_scalars']['train/loss']
    # the HistoryBuffer's statistics methods survive the restricted getattr
    values = loss.data[0]
    assert len(values) == 4
    assert loss.statistics('mean') == pytest.approx(values.mean())
    assert loss.statistics('max') == pytest.approx(values.max())


def test_mmengine_load_checkpoint_api(mmengine_checkpoint: Path) -> None:
    from mmengine.runner import load_checkpoint

    model = nn.Module()
    model.lin = nn.Linear(2, 1)
    ckpt = load_checkpoint(model, str(mmengine_checkpoint), map_location='cpu')
    assert torch.equal(model.lin.weight, ckpt['state_dict']['lin.weight'])


class _AttributeGrab:
    """Pickles as ``getattr(HistoryBuffer, name)``, the pattern mmengine's pickles use."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __reduce__(self):
        from mmengine.logging.history_buffer import HistoryBuffer

        return (getattr, (HistoryBuffer, self.name))


@pytest.mark.parametrize('name', ['__init__', '__dict__', 'register_statistics'])
def test_other_getattr_is_refused(name: str) -> None:
    """The allow-list does not open getattr: only HistoryBuffer's statistics methods."""
    buf = io.BytesIO()
    torch.save({'x': _AttributeGrab(name)}, buf)
    buf.seek(0)
    with pytest.raises((pickle.UnpicklingError, ValueError), match=name):
        torch.load(buf, weights_only=True)


def test_statistics_getattr_is_allowed() -> None:
    from mmengine.logging.history_buffer import HistoryBuffer

    buf = io.BytesIO()
    torch.save({'x': _AttributeGrab('mean')}, buf)
    buf.seek(0)
    assert torch.load(buf, weights_only=True)['x'] is HistoryBuffer.mean
