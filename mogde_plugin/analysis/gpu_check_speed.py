"""The GPU check's speed part: each core's +MoGDE config timed against its baseline on CUDA.

`speed_check` runs `time_pair` on every core's full-KITTI (baseline, +MoGDE) config pair
(`config_pairs`): both built from the same seed, inference (``test_step``) on one embedded frame
through the configs' own test pipelines (1280 x 384), batch 1, in fp32 and under fp16
``torch.autocast`` (`DTYPES`, `device_step`); frames per second of each and the median of the
per-round time ratios (+MoGDE / baseline) with its bootstrap interval (`speed_summary`),
rounds timed round-robin after warm-up calls, each call ended by ``torch.cuda.synchronize``.
`speed_table` and `speed_section` are its part of the report.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from mogde_plugin.analysis.gpu_check_base import error_text, say
from mogde_plugin.utils import data_paths

__all__ = [
    'CORES',
    'DTYPES',
    'SPEED_FRAME',
    'config_pairs',
    'device_step',
    'speed_check',
    'speed_section',
    'speed_summary',
    'speed_table',
    'time_pair',
]

#: the cores (folders of ``projects/``) whose config pairs are timed
CORES = ('SMOKE', 'GUPNet', 'M3DRPN', 'MonoPair')
#: speed modes: name -> autocast dtype (float32: no autocast)
DTYPES: dict[str, torch.dtype] = {'fp32': torch.float32, 'fp16': torch.float16}
#: the embedded frame the speed check runs on
SPEED_FRAME = '000008'


def config_pairs(
    cores: Sequence[str] = CORES, projects: Optional[Path] = None
) -> dict[str, tuple[Path, Path]]:
    """Each core's full-KITTI config pairs: ``<core>_*_kitti-mono3d.py`` and its ``mogde-`` twin.

    Args:
        cores: folders of ``projects/`` (the baseline's name starts with the folder name in
            lower case).
        projects: the projects folder (default: the repository's).

    Returns:
        label -> (baseline, twin): the label is the core's folder name, or
        ``<core>:<baseline stem>`` where a core has several baselines (e.g. two backbones).

    Raises:
        FileNotFoundError: a core without such a baseline, or a baseline without its twin.
    """
    projects = projects if projects is not None else data_paths.repo_root() / 'projects'
    pairs = {}
    for core in cores:
        folder = projects / core / 'configs'
        found = sorted(folder.glob(f'{core.lower()}_*_kitti-mono3d.py'))
        if not found:
            raise FileNotFoundError(f'{folder}: no {core.lower()}_*_kitti-mono3d.py')
        for base in found:
            twin = folder / f'mogde-{base.name}'
            if not twin.is_file():
                raise FileNotFoundError(f'{base}: its +MoGDE twin {twin.name} does not exist')
            pairs[core if len(found) == 1 else f'{core}:{base.stem}'] = (base, twin)
    return pairs


def device_step(step: Any, device: str, dtype: torch.dtype) -> Any:
    """``step`` (a :class:`mogde_plugin.analysis.benchmark.Step`) run under ``dtype`` autocast
    on ``device`` (none for float32), each call ended by ``torch.cuda.synchronize`` on CUDA
    (so that its wall time is the device's)."""
    from mogde_plugin.analysis.benchmark import Step

    dev = torch.device(device)

    def run(data: Any) -> Any:
        if dtype == torch.float32:
            context = contextlib.nullcontext()
        else:
            context = torch.autocast(dev.type, dtype=dtype)
        with context:
            out = step.run(data)
        if dev.type == 'cuda':
            torch.cuda.synchronize(dev)
        return out

    return Step(step.prepare, run)


def speed_summary(base_wall: Sequence[float], mogde_wall: Sequence[float]) -> dict[str, Any]:
    """Frames per second of each model (1 / median wall time) and the paired time ratio.

    Args:
        base_wall, mogde_wall: ``(R,)`` seconds per round of the baseline / +MoGDE call.

    Returns:
        ``baseline_ms`` / ``mogde_ms`` (medians), ``baseline_fps`` / ``mogde_fps`` and
        ``ratio`` (:func:`mogde_plugin.analysis.benchmark_stats.ratio_summary` of +MoGDE over
        baseline time: ``median``, ``min``, ``max``, ``ci_low``, ``ci_high``, ``level``,
        ``rounds``).
    """
    from mogde_plugin.analysis.benchmark_stats import ratio_summary

    base_s, mogde_s = float(np.median(base_wall)), float(np.median(mogde_wall))
    return dict(
        baseline_ms=1e3 * base_s,
        mogde_ms=1e3 * mogde_s,
        baseline_fps=1.0 / base_s,
        mogde_fps=1.0 / mogde_s,
        ratio=ratio_summary(mogde_wall, base_wall),
    )


def time_pair(
    configs: Sequence[Path],
    device: str,
    rounds: int,
    warmup: int,
    *,
    dtypes: Mapping[str, torch.dtype] = DTYPES,
    use_dcn: bool = False,
    seed: int = 0,
    root: Optional[Path] = None,
    frame: str = SPEED_FRAME,
) -> dict[str, Any]:
    """Inference speed of a (baseline, +MoGDE) config pair on ``device``, per dtype.

    Both models are built from ``seed`` (:func:`mogde_plugin.analysis.benchmark.build_model`)
    and fed the same frame through their configs' test pipelines (``make_batch``); each dtype
    is timed by ``round_robin`` over `device_step`s of their ``inference_step``.

    Returns:
        ``configs`` (repository-relative), ``image_shape`` (``[3, H, W]``), ``use_dcn`` and
        ``dtypes`` (name -> `speed_summary` plus the raw ``wall`` seconds, or ``error``).
    """
    from mogde_plugin.analysis.benchmark import (
        MODEL_KEYS,
        build_model,
        inference_step,
        load_config,
        make_batch,
        round_robin,
        write_frame_info,
    )

    root = root if root is not None else data_paths.embedded_kitti_root()
    cfgs = {n: load_config(c, use_dcn) for n, c in zip(MODEL_KEYS, configs)}
    with tempfile.TemporaryDirectory(prefix='mogde_gpu_check_') as tmp:
        ann_file = write_frame_info(root, frame, tmp)
        batches = {n: make_batch(c, ann_file, root, 'test', seed) for n, c in cfgs.items()}
    models = {n: build_model(c, seed).to(device) for n, c in cfgs.items()}
    out: dict[str, Any] = dict(
        configs=[data_paths.repo_relative(c) for c in configs],
        image_shape=list(batches[MODEL_KEYS[0]]['inputs']['img'][0].shape),
        use_dcn=use_dcn,
        dtypes={},
    )
    for name, dtype in dtypes.items():
        steps = {
            n: device_step(inference_step(models[n], batches[n]), device, dtype) for n in MODEL_KEYS
        }
        try:
            rec = round_robin(steps, rounds, warmup=warmup)
        except Exception as err:  # recorded: the other dtypes and cores still run
            out['dtypes'][name] = dict(error=error_text(err))
            continue
        wall = {n: rec[n]['wall'] for n in MODEL_KEYS}
        out['dtypes'][name] = dict(speed_summary(wall['baseline'], wall['mogde']), wall=wall)
    return out


def speed_check(
    cores: Sequence[str], device: str, rounds: int, warmup: int, use_dcn: bool, seed: int
) -> dict[str, Any]:
    """`time_pair` of every core's `config_pairs`, on ``device``, fp32 and fp16.

    Returns:
        ``cores`` (core -> `time_pair`'s record, or ``error``), ``rounds``, ``warmup``,
        ``failures`` (lines) and ``ok``.
    """
    from mogde_plugin.analysis.benchmark_stats import GOAL

    pairs = config_pairs(cores)
    out: dict[str, Any] = dict(cores={}, rounds=rounds, warmup=warmup, goal=GOAL)
    failures = []
    for core, configs in pairs.items():
        t0 = time.perf_counter()
        try:
            rec = time_pair(configs, device, rounds, warmup, use_dcn=use_dcn, seed=seed)
        except Exception as err:  # recorded: the other cores still run
            out['cores'][core] = dict(error=error_text(err))
            failures.append(f'speed: {core} failed: {error_text(err)}')
            say(f'speed: {core} FAILED: {error_text(err)}')
            continue
        finally:
            if torch.cuda.is_available():
                torch.cuda.empty_cache()
        out['cores'][core] = rec
        for name, entry in rec['dtypes'].items():
            if 'error' in entry:
                failures.append(f'speed: {core} {name} failed: {entry["error"]}')
                say(f'speed: {core} {name} FAILED: {entry["error"]}')
            else:
                say(
                    f'speed: {core} {name}: baseline {entry["baseline_fps"]:.1f} FPS, +MoGDE '
                    f'{entry["mogde_fps"]:.1f} FPS, time ratio {entry["ratio"]["median"]:.3f}'
                )
        say(f'speed: {core} took {time.perf_counter() - t0:.0f} s')
    return dict(out, failures=failures, ok=not failures)


def speed_table(speed: Mapping[str, Any]) -> str:
    """Markdown table of `speed_check`'s result: one row per core and dtype."""
    lines = [
        '| core | input W x H | dtype | baseline FPS | +MoGDE FPS | time ratio +MoGDE / '
        'baseline (median [min-max], 95 % CI) |',
        '|---|---|---|---|---|---|',
    ]
    for core, rec in speed['cores'].items():
        if 'error' in rec:
            lines.append(f'| {core} | - | - | failed | failed | {rec["error"]} |')
            continue
        size = f'{rec["image_shape"][2]} x {rec["image_shape"][1]}'
        for name, e in rec['dtypes'].items():
            if 'error' in e:
                lines.append(f'| {core} | {size} | {name} | failed | failed | {e["error"]} |')
                continue
            r = e['ratio']
            lines.append(
                f'| {core} | {size} | {name} | {e["baseline_fps"]:.1f} | {e["mogde_fps"]:.1f} | '
                f'{r["median"]:.3f} [{r["min"]:.2f}-{r["max"]:.2f}], '
                f'{r["ci_low"]:.3f}-{r["ci_high"]:.3f} |'
            )
    return '\n'.join(lines)


def speed_section(s: Mapping[str, Any]) -> list[str]:
    """The report's speed section (markdown lines) of `speed_check`'s result."""
    return [
        f'Median of {s["rounds"]} round-robin rounds after {s["warmup"]} warm-up calls each, '
        'every call ended by torch.cuda.synchronize; fp16 is torch.autocast. The ratio is the '
        'median of the per-round +MoGDE / baseline times with its bootstrap interval (the '
        f'project goal is <= {s["goal"]}).',
        '',
        speed_table(s),
    ]
