"""Two training processes (``mim train ... --launcher pytorch --gpus 2``) compute what one does.

mmengine's Runner does the distribution: torch.distributed's launcher starts the processes,
mmengine's ``init_dist`` joins them into a gloo process group (``env_cfg.dist_cfg`` of the
kitti-mini configs), its ``DefaultSampler`` gives each rank its share of the frames and
``MMDistributedDataParallel`` averages the gradients. The reference is a single process with
the same frames in one batch: with 2 frames, one process with batch 2 and two with batch 1
each see the same two frames in each step (no shuffling).

Closed form of the comparison. A loss that is the mean over the batch of per-frame losses
(``L = (L_a + L_b) / 2``) has the gradient ``(g_a + g_b) / 2``, which is what the two
processes' averaged gradients are; so the single process's losses equal the mean of the two
ranks' losses, its ``grad_norm`` (mmengine's, logged when clipping is on; the clipping bound is
never reached here) equals the norm of the averaged gradient, and the next step starts from the
same weights. That holds when

* the normalisation acts on each frame alone: the SMOKE + MoGDE kitti-mini config uses
  GroupNorm everywhere (BatchNorm statistics over a batch of 2 are not those of two batches of
  1, so a BatchNorm config would not match);
* the loss normalisers split evenly: the heatmap loss is divided by the batch's number of
  objects, so the two frames have as many boxes each (checked); SMOKE's box loss is a sum over
  the batch's objects (``reduction='sum'``), which DDP's averaging would weigh half in the
  two-process run, so the test config takes its mean instead.

Tolerance: float summation order differs (batched against per-process convolutions, the
all-reduce), relative 1e-5 on the first step and 1e-4 on the second (after one Adam step).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from _helpers import (
    ROOT,
    finish,
    free_port,
    log_dirs,
    mim,
    records,
    start,
    stop,
    train_command,
    write_train_config,
)

CONFIG = (
    ROOT / 'projects/SMOKE/configs/mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
)
#: dataset indices of 000008 and 000021: six boxes each
FRAMES = [0, 1]
NAMES = ['000008.png', '000021.png']

BODY = """train_cfg = dict(max_epochs=2)
model = dict(bbox_head=dict(loss_bbox=dict(reduction='mean')))
optim_wrapper = dict(clip_grad=dict(_delete_=True, max_norm=1e12, norm_type=2))
# mmengine's wrapper; device_ids=None: the modules are on the CPU
model_wrapper_cfg = dict(
    type='MMDistributedDataParallel',
    device_ids=None,
    broadcast_buffers=False,
    find_unused_parameters=True,
)
custom_hooks = [dict(type='MoGDETestRecordHook')]
"""

pytestmark = pytest.mark.slow


def test_two_processes_match_one(data_root: Path, tmp_path: Path) -> None:
    config = write_train_config(
        tmp_path / 'config.py', CONFIG, data_root, FRAMES, BODY, batch_size=2, shuffle=False
    )
    single, dist = tmp_path / 'single', tmp_path / 'dist'
    two = mim() + ['train', 'mmdet3d', str(config), '--launcher', 'pytorch', '--gpus', '2']
    two += ['--port', str(free_port()), '--work-dir', str(dist)]
    two += ['--cfg-options', 'train_dataloader.batch_size=1']
    logs = [tmp_path / 'single.log', tmp_path / 'dist.log']
    procs = [start(train_command(config, single), logs[0]), start(two, logs[1])]
    try:
        for proc, log in zip(procs, logs):
            finish(proc, log)
    finally:
        stop(procs)

    (one_dir,) = log_dirs(single)
    (dist_dir,) = log_dirs(dist)
    one = records(one_dir)
    ranks = [records(dist_dir, rank) for rank in (0, 1)]
    assert [r['iter'] for r in one] == [1, 2]
    assert [[r['iter'] for r in rank] for rank in ranks] == [[1, 2], [1, 2]]
    for step in range(2):
        assert one[step]['frames'] == NAMES
        assert [rank[step]['frames'] for rank in ranks] == [NAMES[:1], NAMES[1:]]
        assert one[step]['num_boxes'] == [6, 6]
    # the frames' own box losses differ: the mean below is a real average
    first = [rank[0]['losses']['loss_bbox'] for rank in ranks]
    assert first[0] != pytest.approx(first[1], rel=0.1)

    for step, rel in ((0, 1e-5), (1, 1e-4)):
        expected = one[step]['losses']
        assert set(expected) >= {'loss', 'loss_cls', 'loss_bbox', 'loss_pose'}
        for key, value in expected.items():
            mean = (ranks[0][step]['losses'][key] + ranks[1][step]['losses'][key]) / 2
            assert mean == pytest.approx(value, rel=rel, abs=1e-9), (step + 1, key)
        # both ranks step with the same averaged gradient
        assert ranks[0][step]['grad_norm'] == ranks[1][step]['grad_norm']
        assert ranks[0][step]['grad_norm'] == pytest.approx(one[step]['grad_norm'], rel=rel)
