"""The hook that runs M3D-RPN's two training stages in one iteration-based run."""

from __future__ import annotations

from mmdet3d.registry import HOOKS
from mmengine.hooks import Hook
from mmengine.optim import OptimWrapper

from ..hook_utils import runner_head

__all__ = ['MoGDEM3DRPNTwoStageHook']


@HOOKS.register_module()
class MoGDEM3DRPNTwoStageHook(Hook):
    """M3D-RPN's warm-up without the depth-aware tower, then the depth-aware stage.

    M3D-RPN trains its warm-up model (global tower only) for one schedule and starts the
    depth-aware model from it, each banded kernel set to the kernel of its global twin and
    every blend weight at its initial value, for a second, fresh schedule. In one run: before
    training the head's depth-aware tower is switched off while ``runner.iter <
    warmup_iters`` (a run resumed later keeps the head's saved state); at iteration
    ``warmup_iters`` :meth:`MoGDEM3DRPNHead.init_depth_aware_from_global` runs, the optimizer's
    state (momentum) is cleared and every parameter group's learning rate goes back to its
    ``initial_lr``, so the second stage's schedule (a second ``PolyLR`` from
    ``warmup_iters`` in the config) starts as a fresh run would.

    Args:
        warmup_iters: iterations of the warm-up stage (M3D-RPN: 50000).
        head: attribute of the (unwrapped) model that holds the head.
    """

    priority = 'NORMAL'

    def __init__(self, warmup_iters: int, head: str = 'bbox_head') -> None:
        if int(warmup_iters) < 0:
            raise ValueError(
                f'{type(self).__name__}: warmup_iters must be >= 0, got {warmup_iters}'
            )
        self.warmup_iters = int(warmup_iters)
        self.head = head

    def _head(self, runner):
        return runner_head(
            runner,
            self.head,
            'init_depth_aware_from_global',
            type(self).__name__,
            'is no M3D-RPN head',
        )

    def before_train(self, runner) -> None:
        """Warm-up model until ``warmup_iters``."""
        if runner.iter < self.warmup_iters:
            self._head(runner).depth_aware = False

    def before_train_iter(self, runner, batch_idx: int, data_batch=None) -> None:
        """At ``warmup_iters``: the depth-aware stage from the warm-up model, a fresh
        optimizer state and the initial learning rates."""
        if runner.iter != self.warmup_iters:
            return
        head = self._head(runner)
        if head.depth_aware:  # already started (e.g. warmup_iters = 0 on a fresh run)
            return
        head.init_depth_aware_from_global()
        wrapper = runner.optim_wrapper
        if not isinstance(wrapper, OptimWrapper):
            raise TypeError(
                f'{type(self).__name__}: needs a single OptimWrapper, got {type(wrapper).__name__}'
            )
        wrapper.optimizer.state.clear()
        for group in wrapper.optimizer.param_groups:
            group['lr'] = group.get('initial_lr', group['lr'])
        runner.logger.info(
            f'{type(self).__name__}: iteration {runner.iter}: depth-aware stage started from the '
            'warm-up model (banded kernels = global kernels, fresh optimizer state)'
        )
