"""The hook that runs hierarchical task learning (HTL) in an mmengine epoch-based training."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from mmdet3d.registry import HOOKS
from mmengine.dist import all_reduce
from mmengine.hooks import Hook

from ..hook_utils import runner_head, unwrapped_model
from .hierarchical_task_learning import GUPNET_TASK_GRAPH, htl_weights

__all__ = ['MoGDEHierarchicalTaskLearningHook']

CHECKPOINT_KEY = 'hierarchical_task_learning'


@HOOKS.register_module()
class MoGDEHierarchicalTaskLearningHook(Hook):
    """Sets the head's per-task loss weights each epoch from the recent loss drops (HTL).

    The head (``model.<head>``, e.g. ``MoGDEGUPNetHead``) must have a ``task_weights``
    attribute and, once it is set, return the unweighted task losses as ``raw_<task>``. The
    hook averages those over each epoch (over all ranks), keeps the last ``stat_epochs``
    epoch means and, before each epoch, sets the weights of
    :func:`~.hierarchical_task_learning.htl_weights`. Before the first epoch it can measure the
    losses of the untrained model over the training set, without gradients (GUPNet's
    "epoch 0" statistics), so that the window is full one epoch earlier.

    Every weight is logged each iteration as ``htl_weight_<task>`` (message hub
    ``train/htl_weight_<task>``) and once per epoch in the log text. The statistics are stored in
    checkpoints (``checkpoint['hierarchical_task_learning']``) and restored on resume.

    Args:
        head: attribute of the (unwrapped) model that holds the head.
        stat_epochs: window length ``K``.
        total_epochs: ``T`` of the time factor; None for the runner's ``max_epochs``.
        init_pass: measure the untrained losses before the first epoch.
        graph: task -> parent tasks (GUPNet's by default).
    """

    priority = 'NORMAL'

    def __init__(
        self,
        head: str = 'bbox_head',
        stat_epochs: int = 5,
        total_epochs: int | None = None,
        init_pass: bool = True,
        graph: Mapping[str, Sequence[str]] | None = None,
    ) -> None:
        if stat_epochs < 3:
            raise ValueError(f'{type(self).__name__}: stat_epochs must be >= 3, got {stat_epochs}')
        self.head = head
        self.stat_epochs = stat_epochs
        self.total_epochs = total_epochs
        self.init_pass = init_pass
        self.graph = {k: tuple(v) for k, v in (graph or GUPNET_TASK_GRAPH).items()}
        self.tasks = tuple(self.graph)
        self.history: list[list[float]] = []
        self.init_drop: list[float] | None = None
        self.weights: dict[str, float] = {}
        self._sums = np.zeros(len(self.tasks))
        self._count = 0
        self._restored = False

    # ------------------------------------------------------------------ helpers
    def _model(self, runner):
        return unwrapped_model(runner)

    def _head(self, runner):
        return runner_head(
            runner, self.head, 'task_weights', type(self).__name__, 'has no task_weights'
        )

    def _raw(self, outputs: Mapping) -> np.ndarray:
        missing = [t for t in self.tasks if f'raw_{t}' not in outputs]
        if missing:
            raise KeyError(
                f'{type(self).__name__}: the head returned no raw_<task> values for {missing}'
            )
        return np.array([float(outputs[f'raw_{t}']) for t in self.tasks])

    def _set_weights(self, runner, epoch: int) -> None:
        total = self.total_epochs if self.total_epochs is not None else runner.max_epochs
        init = None if self.init_drop is None else np.asarray(self.init_drop)
        window = np.asarray(self.history, dtype=np.float64).reshape(-1, len(self.tasks))
        self.weights, init = htl_weights(
            window, self.tasks, epoch, total, init, self.graph, self.stat_epochs
        )
        self.init_drop = None if init is None else [float(v) for v in init]
        self._head(runner).task_weights = dict(self.weights)
        text = ', '.join(f'{k}: {v:.4f}' for k, v in self.weights.items())
        runner.logger.info(f'HTL loss weights, epoch {epoch + 1}: {text}')

    def _push(self, means: np.ndarray) -> None:
        self.history.append([float(v) for v in means])
        del self.history[: -self.stat_epochs]

    def _epoch_means(self) -> np.ndarray:
        stats = torch.tensor([*self._sums, self._count], dtype=torch.float64)
        all_reduce(stats, op='sum')
        self._sums[:] = 0
        self._count = 0
        if stats[-1] == 0:
            raise RuntimeError(f'{type(self).__name__}: an epoch without training iterations')
        return (stats[:-1] / stats[-1]).numpy()

    # ------------------------------------------------------------------ hooks
    def before_train(self, runner) -> None:
        """Switch the head to weighted losses; measure the untrained losses (``init_pass``)."""
        if type(runner.train_loop).__name__ == 'IterBasedTrainLoop':
            raise TypeError(f'{type(self).__name__} needs an epoch-based training loop')
        head = self._head(runner)
        head.task_weights = {t: 1.0 for t in self.tasks}
        if self.init_pass and not self._restored and not self.history:
            model = self._model(runner)
            model.train()
            with torch.no_grad():
                for data in runner.train_dataloader:
                    data = model.data_preprocessor(data, True)
                    losses = model(**data, mode='loss')
                    self._sums += self._raw(losses)
                    self._count += 1
            self._push(self._epoch_means())

    def before_train_epoch(self, runner) -> None:
        """Weights of the coming epoch."""
        self._set_weights(runner, runner.epoch)

    def after_train_iter(self, runner, batch_idx: int, data_batch=None, outputs=None) -> None:
        """Accumulate the unweighted task losses; log the weights."""
        self._sums += self._raw(outputs or {})
        self._count += 1
        for task, w in self.weights.items():
            runner.message_hub.update_scalar(f'train/htl_weight_{task}', w)

    def after_train_epoch(self, runner) -> None:
        """Close the epoch's statistics."""
        self._push(self._epoch_means())

    def before_save_checkpoint(self, runner, checkpoint: dict) -> None:
        """Store the statistics (plain lists: loadable with ``weights_only``)."""
        checkpoint[CHECKPOINT_KEY] = dict(
            tasks=list(self.tasks), history=self.history, init_drop=self.init_drop
        )

    def after_load_checkpoint(self, runner, checkpoint: dict) -> None:
        """Restore the statistics of a resumed run (not of a ``load_from`` fine-tuning start)."""
        state = checkpoint.get(CHECKPOINT_KEY)
        if state is None or not getattr(runner, '_resume', False):
            return
        if list(state['tasks']) != list(self.tasks):
            raise ValueError(
                f'{type(self).__name__}: the checkpoint has HTL statistics for tasks '
                f'{state["tasks"]}, this run has {list(self.tasks)}'
            )
        self.history = [list(map(float, row)) for row in state['history']]
        self.init_drop = (
            None if state['init_drop'] is None else list(map(float, state['init_drop']))
        )
        self._restored = True
