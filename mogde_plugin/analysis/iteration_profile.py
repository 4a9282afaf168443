"""Where a training iteration's time goes: data, each top-level model part, backward, step.

`profile_training` builds a config's model, train dataloader and optimiser wrapper the way
mmengine's ``Runner`` does (``Runner.from_cfg``; no training loop), runs a few warm-up
iterations, then times each stage of the next ones:

- ``data``: the next batch from the train dataloader;
- ``preprocess``: the model's data preprocessor;
- ``forward:<part>``: each direct child module of the detector run in the forward pass
  (``backbone``, ``neck``, ``gde``, ``fusion``, ``bbox_head``, ...), by module hooks, so a part
  called twice is counted twice; ``forward:other`` is the rest of the loss forward (losses,
  target assignment, glue);
- ``backward`` and ``step`` (gradient clipping and the optimiser's update).

The times are means over the timed iterations, in seconds; CPU only.
"""

from __future__ import annotations

import time
from collections import defaultdict
from typing import Any

import torch
from torch import nn

__all__ = ['profile_training', 'format_profile']


def _part_timers(model: nn.Module, totals: dict[str, float]) -> list[Any]:
    """Hooks adding each direct child's forward wall time to ``totals['forward:<name>']``."""
    handles = []
    for name, child in model.named_children():
        if name == 'data_preprocessor':
            continue
        start: dict[str, float] = {}

        def pre(module, args, name=name, start=start):
            start[name] = time.perf_counter()

        def post(module, args, output, name=name, start=start):
            totals[f'forward:{name}'] += time.perf_counter() - start.pop(name)

        handles.append(child.register_forward_pre_hook(pre))
        handles.append(child.register_forward_hook(post))
    return handles


def profile_training(cfg: Any, iters: int = 5, warmup: int = 2) -> dict[str, Any]:
    """Time the stages of ``iters`` training iterations of ``cfg`` after ``warmup`` ones.

    Args:
        cfg: a loaded mmengine ``Config`` (its ``work_dir`` is used for the runner's logs).
        iters: timed iterations (>= 1).
        warmup: untimed iterations first.

    Returns:
        ``stages`` (``{stage: mean seconds}``, the order above), ``iteration_s`` (mean wall
        time of a whole iteration), ``threads`` (torch's), ``batch_size`` and ``iters``.

    Raises:
        ValueError: ``iters < 1`` or ``warmup < 0``.
    """
    from mmengine.runner import Runner

    if iters < 1 or warmup < 0:
        raise ValueError(f'iters must be >= 1 and warmup >= 0, got {iters}, {warmup}')
    runner = Runner.from_cfg(cfg)
    model = runner.model
    model.train()
    optim = runner.build_optim_wrapper(cfg.optim_wrapper)
    loader = runner.build_dataloader(cfg.train_dataloader)
    batches = iter(loader)
    totals: dict[str, float] = defaultdict(float)
    handles = _part_timers(model, totals)
    wall = 0.0
    try:
        for i in range(warmup + iters):
            timed = i >= warmup
            if i == warmup:
                totals.clear()
            t0 = time.perf_counter()
            try:
                batch = next(batches)
            except StopIteration:
                batches = iter(loader)
                batch = next(batches)
            t1 = time.perf_counter()
            data = model.data_preprocessor(batch, True)
            t2 = time.perf_counter()
            parts_before = sum(v for k, v in totals.items() if k.startswith('forward:'))
            losses = model(**data, mode='loss')
            loss, _ = model.parse_losses(losses)
            t3 = time.perf_counter()
            parts = sum(v for k, v in totals.items() if k.startswith('forward:')) - parts_before
            loss.backward()
            t4 = time.perf_counter()
            optim.step()
            optim.zero_grad()
            t5 = time.perf_counter()
            if timed:
                totals['data'] += t1 - t0
                totals['preprocess'] += t2 - t1
                totals['forward:other'] += (t3 - t2) - parts
                totals['backward'] += t4 - t3
                totals['step'] += t5 - t4
                wall += t5 - t0
    finally:
        for h in handles:
            h.remove()
    order = ['data', 'preprocess']
    order += sorted(k for k in totals if k.startswith('forward:') and k != 'forward:other')
    order += ['forward:other', 'backward', 'step']
    return dict(
        stages={k: totals[k] / iters for k in order if k in totals},
        iteration_s=wall / iters,
        threads=torch.get_num_threads(),
        batch_size=int(cfg.train_dataloader.batch_size),
        iters=iters,
    )


def format_profile(profile: dict[str, Any]) -> str:
    """A markdown table of `profile_training`: stage, mean ms per iteration, share."""
    total = profile['iteration_s']
    lines = [
        f'{profile["iters"]} timed iterations, batch {profile["batch_size"]}, '
        f'{profile["threads"]} torch thread(s): {total * 1e3:.0f} ms per iteration',
        '',
        '| stage | ms per iteration | share |',
        '|---|---|---|',
    ]
    for stage, s in profile['stages'].items():
        lines.append(f'| {stage} | {s * 1e3:.1f} | {100 * s / total:.0f} % |')
    return '\n'.join(lines) + '\n'
