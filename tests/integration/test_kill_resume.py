"""A training killed with SIGKILL and resumed (``--resume``) goes on as if never stopped.

GUPNet + MoGDE (hierarchical task learning and the pose head) on two embedded frames, one
iteration an epoch, six epochs, a checkpoint every four epochs. One run goes through; a second
one is killed as soon as its first checkpoint (epoch 4) is written and then resumed. The
resumed run must do iterations 5 and 6 exactly (nothing repeated, nothing skipped) with the
losses and HTL weights of the uninterrupted run, start from the pose head of the checkpoint,
and end with the same weights and HTL statistics.

Both runs do the same computation on the same data, so "the same" is bit for bit: seed 0,
deterministic algorithms, one thread each, no random augmentation. (mmengine 0.10.7 does not
store the random generators' states in its checkpoints: a resumed run with random
augmentation draws other, equally valid, augmentations than the uninterrupted one.)

HTL here: a 3-epoch window over 6 epochs. A window fills only after 3 epochs of statistics
(or 2 and the untrained losses of the first ``before_train``), and until then the 3D tasks
weigh 0; epochs 5 and 6 give them ``t ** (1 - prod c) > 0`` with ``t = (epoch - 3) / 3``. A
resumed run that had lost the statistics would start a new window and weigh them 0 again.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest
import torch
from _helpers import (
    POSE_HEAD_PREFIX,
    ROOT,
    finish,
    log_dirs,
    records,
    run,
    start,
    stop,
    train_command,
    write_train_config,
)

from mogde_plugin.utils.checkpoint import allow_mmengine_checkpoint_globals

CONFIG = (
    ROOT / 'projects/GUPNet/configs/mogde-gupnet_dla34_dlaneck-nodcn_bn_1xb2-2e_kitti-mini-cpu.py'
)
EPOCHS = 6
KILL_AT = 4  # the first checkpoint's epoch (= iteration: one iteration an epoch)
HTL_KEY = 'hierarchical_task_learning'
CHILD_TASKS = ('offset3d', 'size3d', 'heading', 'depth')

BODY = f"""train_cfg = dict(max_epochs={EPOCHS})
param_scheduler = [
    dict(type='LinearLR', start_factor=0.1, by_epoch=True, begin=0, end={EPOCHS},
         convert_to_iter_based=True)
]
default_hooks = dict(checkpoint=dict(interval={KILL_AT}))
custom_hooks = [
    dict(type='MoGDEHierarchicalTaskLearningHook', stat_epochs=3),
    dict(type='MoGDETestRecordHook'),
]
"""

pytestmark = pytest.mark.slow


def _load(path: Path) -> dict:
    allow_mmengine_checkpoint_globals()
    return torch.load(path, map_location='cpu', weights_only=True)


def _kill_after_checkpoint(proc, work_dir: Path, name: str, timeout: float = 600) -> None:
    """SIGKILL ``proc`` as soon as mmengine has finished writing the checkpoint ``name``."""
    marker = work_dir / 'last_checkpoint'  # written after the checkpoint file is complete
    deadline = time.monotonic() + timeout
    while not (marker.is_file() and marker.read_text().strip().endswith(name)):
        assert proc.poll() is None, f'the run ended (rc {proc.returncode}) before {name}'
        assert time.monotonic() < deadline, f'no {name} after {timeout} s'
        time.sleep(0.05)
    assert proc.poll() is None, f'the run ended before it could be killed after {name}'
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_kill_and_resume_loses_nothing(data_root: Path, tmp_path: Path) -> None:
    config = write_train_config(tmp_path / 'config.py', CONFIG, data_root, [0, 1], BODY)
    full, killed = tmp_path / 'full', tmp_path / 'killed'
    ckpt = f'epoch_{KILL_AT}.pth'
    reference = start(train_command(config, full), tmp_path / 'full.log')
    victim = start(train_command(config, killed), tmp_path / 'killed.log')
    try:
        _kill_after_checkpoint(victim, killed, ckpt)
        assert victim.returncode == -signal.SIGKILL
        assert not (killed / f'epoch_{EPOCHS}.pth').exists()
        finish(reference, tmp_path / 'full.log')
    finally:
        stop([reference, victim])
    out = run(train_command(config, killed, '--resume'), threads=1)
    assert f'resumed epoch: {KILL_AT}, iter: {KILL_AT}' in out, out[-3000:]

    (full_dir,) = log_dirs(full)
    before, after = log_dirs(killed)
    ref, first, resumed = records(full_dir), records(before), records(after)
    assert [r['iter'] for r in ref] == list(range(1, EPOCHS + 1))
    assert [r['iter'] for r in first[:KILL_AT]] == list(range(1, KILL_AT + 1))
    assert [r['iter'] for r in resumed] == list(range(KILL_AT + 1, EPOCHS + 1))
    assert [r['epoch'] for r in resumed] == list(range(KILL_AT + 1, EPOCHS + 1))
    for got, want in zip(first[:KILL_AT] + resumed, ref):
        assert got['frames'] == want['frames'], got['iter']
        assert got['losses'] == want['losses'], got['iter']
        assert got['htl_weights'] == want['htl_weights'], got['iter']
    # the resumed epochs train the 3D tasks: the HTL statistics came back
    for rec in resumed:
        assert all(rec['htl_weights'][t] > 0 for t in CHILD_TASKS), rec['htl_weights']
        assert rec['losses']['loss_depth'] > 0

    # the pose head starts from the checkpoint (trained, no longer its zero-initialised output)
    state = _load(killed / ckpt)['state_dict']
    saved = {k: v for k, v in state.items() if k.startswith(POSE_HEAD_PREFIX)}
    restored = torch.load(after / 'train_start_pose_head.pth', weights_only=True)
    assert saved and set(restored) == set(saved)
    assert all(torch.equal(restored[k], saved[k]) for k in saved)
    assert saved[POSE_HEAD_PREFIX + 'out.weight'].abs().sum() > 0

    end_ref, end = _load(full / f'epoch_{EPOCHS}.pth'), _load(killed / f'epoch_{EPOCHS}.pth')
    assert end['meta']['epoch'] == end_ref['meta']['epoch'] == EPOCHS
    assert end['meta']['iter'] == end_ref['meta']['iter'] == EPOCHS
    assert end[HTL_KEY] == end_ref[HTL_KEY]
    assert set(end['state_dict']) == set(end_ref['state_dict'])
    for key, value in end_ref['state_dict'].items():
        assert torch.equal(end['state_dict'][key], value), key
