"""Hierarchical task learning (GUPNet, Lu et al. 2021): loss weights from the parents' progress.

A task starts to be trained once the tasks it depends on have settled. With ``L_e`` the mean
loss of each task over epoch ``e`` and a window of the last ``K`` epochs,

    drop_j   = mean_i (L_i,j - L_i+2,j)            (i over the window: K - 2 lag-2 drops)
    c_j      = 1 - clip(drop_j / drop0_j, 0, 1)    (drop0: the drop of the first full window)
    t        = clip((epoch - K) / (T - K), 0, 1)
    w_task   = t ^ (1 - prod_{j in parents(task)} c_j)

Tasks without parents always weigh 1; a task with parents weighs 0 until the window is full.
A parent that no longer improves (drop <= 0) has c = 1; when all of a task's parents are so,
its weight is ``t^0 = 1``. GUPNet clips the ratio only below (``relu``); here it is also
clipped at 1, so that a parent improving faster than in its first window gives c = 0 rather
than c < 0 (with two such parents the exponent ``1 - prod c`` would turn negative: a weight
above 1, and ``0^negative`` while t = 0).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ['GUPNET_TASK_GRAPH', 'loss_drop', 'htl_weights']

#: GUPNet's task graph: task -> the tasks it depends on.
GUPNET_TASK_GRAPH: dict[str, tuple[str, ...]] = {
    'heatmap': (),
    'size2d': (),
    'offset2d': (),
    'offset3d': ('size2d', 'offset2d'),
    'size3d': ('size2d', 'offset2d'),
    'heading': ('size2d', 'offset2d'),
    'depth': ('size2d', 'size3d', 'offset2d'),
}


def loss_drop(window: np.ndarray, lag: int = 2) -> np.ndarray:
    """Mean drop of each task's loss over ``lag`` epochs inside the window.

    Args:
        window: ``(K, n)`` mean loss per epoch (oldest first) and task; ``K > lag``.
        lag: epochs between the two losses of each drop.

    Returns:
        ``(n,)`` ``mean_i (window[i] - window[i + lag])``.
    """
    window = np.asarray(window, dtype=np.float64)
    if window.ndim != 2 or window.shape[0] <= lag:
        raise ValueError(f'loss_drop: need a (K > {lag}, n) window, got shape {window.shape}')
    return (window[:-lag] - window[lag:]).mean(axis=0)


def htl_weights(
    window: np.ndarray,
    tasks: Sequence[str],
    epoch: int,
    total_epochs: int,
    init_drop: np.ndarray | None,
    graph: Mapping[str, Sequence[str]] = GUPNET_TASK_GRAPH,
    stat_epochs: int = 5,
    eps: float = 1e-12,
) -> tuple[dict[str, float], np.ndarray | None]:
    """Loss weights for the coming epoch.

    Args:
        window: ``(E, n)`` mean losses of the last ``E <= stat_epochs`` epochs (oldest first),
            column ``k`` for ``tasks[k]``.
        tasks: names of the columns; every task of ``graph`` and its parents must be there.
        epoch: the coming epoch (0-based), ``T`` below is ``total_epochs``.
        total_epochs: ``T``.
        init_drop: ``(n,)`` the first full window's drops, or None if no window was full yet.
        graph: task -> parent tasks.
        stat_epochs: ``K``.
        eps: a first drop at or below ``eps`` counts as "no progress to measure against"
            (``c = 1``).

    Returns:
        (weights per task of ``graph``, ``init_drop``: the given one, or this window's drops
        when it is the first full window).
    """
    index = {name: k for k, name in enumerate(tasks)}
    missing = {p for task, ps in graph.items() for p in (task, *ps)} - set(index)
    if missing:
        raise KeyError(f'htl_weights: no loss column for tasks {sorted(missing)}')
    window = np.asarray(window, dtype=np.float64).reshape(-1, len(tasks))
    if window.shape[0] < stat_epochs:
        return {task: 0.0 if parents else 1.0 for task, parents in graph.items()}, init_drop
    drop = loss_drop(window[-stat_epochs:])
    if init_drop is None:
        init_drop = drop
    init = np.asarray(init_drop, dtype=np.float64)
    ratio = np.where(init > eps, drop / np.where(init > eps, init, 1.0), 0.0)
    c = 1.0 - np.clip(ratio, 0.0, 1.0)
    t = float(np.clip((epoch - stat_epochs) / (total_epochs - stat_epochs), 0.0, 1.0))
    weights = {}
    for task, parents in graph.items():
        if not parents:
            weights[task] = 1.0
            continue
        control = float(np.prod([c[index[p]] for p in parents]))
        weights[task] = float(t ** (1.0 - control))
    return weights, init_drop
