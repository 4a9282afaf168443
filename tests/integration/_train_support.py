"""Loaded into the training processes of the integration tests (``custom_imports``).

* ``MoGDETestRecordHook`` writes, on every rank, one JSON line per training iteration to
  ``<log_dir>/train_record_rank<r>.jsonl``: the iteration (1-based), the epoch, the frames of the
  rank's batch and their number of 3D boxes, every logged loss of the rank (full float
  precision, unlike the log text), mmengine's ``grad_norm`` (logged when the optimizer wrapper
  clips gradients) and the HTL weights of the iteration. Before the first iteration of a run
  (after mmengine has resumed, if it resumes) rank 0 saves the state of the pose head
  (``<log_dir>/train_start_pose_head.pth``).
* mmengine 0.10.7's launchers (``init_dist``) call ``torch.cuda.set_device(LOCAL_RANK)`` before
  ``init_process_group``; a CPU-only torch build has no CUDA bindings and raises there. On such
  a build ``torch.cuda.set_device`` is made a no-op here, so that mmengine's own launcher
  starts the gloo process group of ``env_cfg.dist_cfg`` on CPU.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from _helpers import POSE_HEAD_PREFIX
from mmdet3d.registry import HOOKS
from mmengine.dist import get_rank
from mmengine.hooks import Hook
from mmengine.model import is_model_wrapper

__all__ = ['MoGDETestRecordHook']


def _no_cuda_device(device: object) -> None:
    """``torch.cuda.set_device`` of a torch build without CUDA: there is no device to set."""


if not hasattr(torch._C, '_cuda_setDevice'):
    torch.cuda.set_device = _no_cuda_device


@HOOKS.register_module()
class MoGDETestRecordHook(Hook):
    """Writes what each rank computed in each training iteration (see the module docstring)."""

    priority = 'LOWEST'  # after the hooks that log (HTL weights)

    def before_train(self, runner) -> None:
        """Save the pose head's state as the run starts training (rank 0)."""
        if get_rank() != 0:
            return
        model = runner.model.module if is_model_wrapper(runner.model) else runner.model
        state = {
            k: v.detach().clone()
            for k, v in model.state_dict().items()
            if k.startswith(POSE_HEAD_PREFIX)
        }
        torch.save(state, Path(runner.log_dir) / 'train_start_pose_head.pth')

    def after_train_iter(self, runner, batch_idx: int, data_batch=None, outputs=None) -> None:
        """Append the iteration's record to this rank's file."""
        samples = data_batch['data_samples']
        scalars = runner.message_hub.log_scalars
        grad_norm = scalars.get('train/grad_norm')
        record = dict(
            iter=runner.iter + 1,
            epoch=runner.epoch + 1,
            frames=[Path(s.img_path).name for s in samples],
            num_boxes=[len(s.gt_instances_3d) for s in samples],
            losses={k: float(v) for k, v in (outputs or {}).items()},
            grad_norm=None if grad_norm is None else grad_norm.current(),
            htl_weights={
                k.removeprefix('train/htl_weight_'): v.current()
                for k, v in scalars.items()
                if k.startswith('train/htl_weight_')
            },
        )
        path = Path(runner.log_dir) / f'train_record_rank{get_rank()}.jsonl'
        with path.open('a') as f:
            f.write(json.dumps(record) + '\n')
