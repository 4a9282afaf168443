"""The GPU check's training part: a short overfit run on CUDA whose loss must fall.

`training_check` runs the +MoGDE SMOKE kitti-mini config's overfit run on the embedded frames
through mmengine's ``Runner`` on the CUDA device (:mod:`mogde_plugin.analysis.overfit_run`);
`loss_falls` compares the mean loss of its first and last iterations. `training_section` is its
part of the report.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from mogde_plugin.analysis.gpu_check_base import number_text, start_memory_count
from mogde_plugin.utils import data_paths

__all__ = [
    'LOSS_WINDOW',
    'loss_falls',
    'training_check',
    'training_section',
]

#: the most iterations averaged at each end of the training run
LOSS_WINDOW = 10


def loss_falls(losses: Sequence[float], window: int = LOSS_WINDOW) -> dict[str, Any]:
    """Whether a run's loss fell: the mean of its last iterations below that of its first.

    The ends are :func:`mogde_plugin.analysis.overfit.loss_trend`'s: ``window`` iterations,
    fewer for runs shorter than ``5 * window`` (a fifth of the run, at least 1).

    Args:
        losses: ``(T,)`` total loss per iteration.
        window: the most iterations averaged at each end.

    Returns:
        ``iters``, ``window`` (iterations averaged), ``first_mean``, ``last_mean`` (None
        without losses) and ``falls`` (both finite and ``last_mean < first_mean``).
    """
    from mogde_plugin.analysis.overfit import loss_trend

    trend = loss_trend(losses, max_window=window)
    if trend is None:
        return dict(iters=0, window=0, first_mean=None, last_mean=None, falls=False)
    first, last = trend
    return dict(
        iters=len(losses),
        window=max(1, min(window, len(losses) // 5)),
        first_mean=first,
        last_mean=last,
        falls=bool(math.isfinite(first) and math.isfinite(last) and last < first),
    )


def training_check(device: str, iters: int, seed: int) -> dict[str, Any]:
    """The +MoGDE SMOKE kitti-mini config's overfit run on the embedded frames, on CUDA.

    :func:`mogde_plugin.analysis.overfit_run.run_config` of the config
    (``overfit_run.DEFAULT_CONFIGS[1]``) on the embedded frames in a temporary folder; the
    per-iteration total losses are read from the run's mmengine ``MessageHub``
    (``train/loss``, recorded every iteration by the ``RuntimeInfoHook``).

    Returns:
        ``config``, ``frames``, ``iters``, ``batch_size``, ``img_scale``, ``seconds``,
        ``cuda_peak_bytes`` (the peak CUDA memory beyond what was allocated before; None
        off CUDA), ``losses``, `loss_falls`'s keys, ``car_3d_ap40_moderate``
        (``before`` / ``after`` the run, on the training frames), ``failures`` and ``ok``.
    """
    from mmengine.logging import MessageHub

    from mogde_plugin.analysis.overfit_run import (
        DEFAULT_CONFIGS,
        build_config,
        default_frames,
        make_data_root,
        run_config,
    )

    config = DEFAULT_CONFIGS[1]
    source = data_paths.embedded_kitti_root()
    frames = default_frames(source)
    dev = torch.device(device)
    start = start_memory_count(dev)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix='mogde_gpu_check_train_') as tmp:
        work = Path(tmp)
        data_root = make_data_root(frames, source, work / 'data')
        cfg = build_config(config, data_root, work / 'run', iters, None, None, seed)
        run, _ = run_config('mogde-smoke', config, cfg, 0)
        losses = [
            float(v) for v in MessageHub.get_current_instance().get_scalar('train/loss').data[0]
        ]
    peak = torch.cuda.max_memory_allocated(dev) - start if dev.type == 'cuda' else None
    trend = loss_falls(losses)
    failures = []
    if len(losses) != iters:
        failures.append(f'training: {len(losses)} losses recorded for {iters} iterations')
    if not trend['falls']:
        failures.append(
            f'training: the loss did not fall (first {trend["window"]} iterations '
            f'{trend["first_mean"]}, last {trend["window"]} {trend["last_mean"]})'
        )
    if peak is not None and peak <= 0:
        failures.append(f'training: no memory was allocated on {dev}: it ran elsewhere')
    ap = {k: run[k]['car_ap40'].get('3D_AP40_moderate_strict') for k in ('before', 'after')}
    return dict(
        config=data_paths.repo_relative(config),
        frames=frames,
        batch_size=run['batch_size'],
        img_scale=run['img_scale'],
        seconds=time.perf_counter() - t0,
        cuda_peak_bytes=peak,
        losses=losses,
        **trend,
        car_3d_ap40_moderate=ap,
        failures=failures,
        ok=not failures,
    )


def training_section(t: Mapping[str, Any]) -> list[str]:
    """The report's training section (markdown lines) of `training_check`'s result."""
    return [
        f'`{t["config"]}` (overfit run) on the embedded frames {", ".join(t["frames"])}: '
        f'{t["iters"]} iterations, batch {t["batch_size"]}, '
        f'{t["img_scale"][0]} x {t["img_scale"][1]}, {t["seconds"]:.0f} s. Mean loss of the '
        f'first {t["window"]} iterations {number_text(t["first_mean"])}, of the last {t["window"]} '
        f'{number_text(t["last_mean"])}: {"falls" if t["falls"] else "DOES NOT FALL"}.'
    ]
