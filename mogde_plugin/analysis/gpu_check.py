"""The GPU check: the package's CUDA paths run, agree with the CPU ones, and train.

``bash tools/misc/gpu_check.sh [--quick]`` runs `main` (``python -m
mogde_plugin.analysis.gpu_check``) on a CUDA machine. Three checks, each recorded whether it
passes or fails (a failure does not stop the others, `run_checks`):

1. **metric** (:mod:`~mogde_plugin.analysis.gpu_check_metric`): the KITTI evaluation of the
   embedded frames (``demo/data/kitti``, Car / Pedestrian / Cyclist) on the ground truth and
   noisier copies of it, by the package on the CPU, by the package with its rotated IoU on
   the CUDA device and by mmdet3d's own ``kitti_eval`` (its numba CUDA kernel): every AP must
   agree with the CPU one to ``AP_TOLERANCE`` (0.01 AP).
2. **speed** (:mod:`~mogde_plugin.analysis.gpu_check_speed`): each core's full-KITTI +MoGDE
   config timed against its baseline, inference at 1280 x 384, batch 1, fp32 and fp16
   autocast: frames per second and the +MoGDE / baseline time ratio.
3. **training** (:mod:`~mogde_plugin.analysis.gpu_check_training`): the +MoGDE SMOKE
   kitti-mini config's overfit run on the embedded frames on CUDA for
   `CheckSettings.train_iters` iterations: the loss must fall.

The report (`build_report`) names the command, the commit, the date and the machine
(:func:`mogde_plugin.analysis.records.machine_info` and
:func:`~mogde_plugin.analysis.gpu_check_base.gpu_info`); `write_report` writes its JSON and
markdown (`report_markdown`) under temporary names and moves both into place at the end.
Without CUDA, `main` prints one line saying so and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Optional

import torch

from mogde_plugin.analysis.gpu_check_base import (
    cuda_problem,
    error_text,
    gpu_info,
    number_text,
    say,
)
from mogde_plugin.analysis.gpu_check_metric import (
    REFERENCE,
    embedded_ground_truth,
    metric_check,
    metric_section,
    mmdet3d_evaluate,
    package_evaluator,
)
from mogde_plugin.analysis.gpu_check_speed import CORES, speed_check, speed_section, speed_table
from mogde_plugin.analysis.gpu_check_training import training_check, training_section
from mogde_plugin.utils import data_paths

__all__ = [
    'CheckSettings',
    'DEFAULT_REPORT',
    'MODULE_COMMAND',
    'QUICK',
    'build_report',
    'main',
    'parse_args',
    'report_markdown',
    'run_checks',
    'write_report',
]

#: the command line of `main` (what ``tools/misc/gpu_check.sh`` runs)
MODULE_COMMAND = ('python', '-m', 'mogde_plugin.analysis.gpu_check')
#: the report's JSON file, relative to the repository root (the markdown goes beside it)
DEFAULT_REPORT = Path('docs') / 'reports' / 'gpu_check.json'


@dataclass(frozen=True)
class CheckSettings:
    """What `main` runs (its command line).

    Attributes:
        device: the CUDA device (``'cuda'`` or ``'cuda:N'``).
        rounds: timed rounds per core and dtype.
        warmup: untimed calls of each model before the rounds.
        train_iters: iterations of the training run.
        cores: the cores timed (`CORES`).
        use_dcn: deformable convolutions in DLANeck (off: as the CPU benchmarks).
        seed: weights and data seed (the noise cases carry their own).
        out: the report's JSON file (None: none written); `parse_args` makes a relative
            path absolute from the repository root.
    """

    device: str = 'cuda'
    rounds: int = 30
    warmup: int = 5
    train_iters: int = 100
    cores: tuple[str, ...] = CORES
    use_dcn: bool = False
    seed: int = 0
    out: Optional[Path] = DEFAULT_REPORT


#: ``--quick``: fewer rounds and a shorter training run
QUICK = dict(rounds=10, warmup=3, train_iters=50)


# --------------------------------------------------------------------------- the report


def build_report(
    settings: CheckSettings,
    command: str,
    machine: Mapping[str, Any],
    checks: Mapping[str, Mapping[str, Any]],
    minutes: float,
) -> dict[str, Any]:
    """The report: ``command``, ``settings``, ``machine``, each check's result, ``minutes``,
    ``failures`` (every check's, in order) and ``ok`` (no failure)."""
    failures = [line for check in checks.values() for line in check.get('failures', [])]
    settings_dict = dict(asdict(settings), cores=list(settings.cores))
    if settings.out is not None:
        settings_dict['out'] = data_paths.repo_relative(settings.out)
    return dict(
        command=command,
        settings=settings_dict,
        machine=dict(machine),
        checks={k: dict(v) for k, v in checks.items()},
        minutes=round(minutes, 2),
        failures=failures,
        ok=not failures,
    )


def _machine_rows(machine: Mapping[str, Any]) -> list[str]:
    gpu = machine.get('gpu') or {}
    return [
        f'| commit | {machine.get("git_commit") or "unknown"} |',
        f'| date | {machine.get("date")} |',
        f'| GPU | {gpu.get("gpu_name")} ({gpu.get("gpu_memory_gib")} GiB, compute capability '
        f'{gpu.get("compute_capability")}), driver {gpu.get("driver")}, CUDA '
        f'{gpu.get("cuda_runtime")}, cuDNN {gpu.get("cudnn")}, numba {gpu.get("numba")} |',
        f'| CPU | {machine.get("cpu_model")}, {machine.get("cpu_count")} cores, load average '
        f'{machine.get("loadavg_start")} at the start |',
        f'| versions | Python {machine.get("python")}, torch {machine.get("torch")}, mmcv '
        f'{machine.get("mmcv")}, mmengine {machine.get("mmengine")}, mmdet '
        f'{machine.get("mmdet")}, mmdet3d {machine.get("mmdet3d")} |',
    ]


#: check name -> (section title, renderer of its result)
_SECTIONS = {
    'metric': ('KITTI metric: CPU, CUDA and mmdet3d agree', metric_section),
    'speed': ('Speed: +MoGDE against its baseline, inference, batch 1', speed_section),
    'training': ('Training: the loss falls on CUDA', training_section),
}


def report_markdown(report: Mapping[str, Any]) -> str:
    """The report as markdown: header table, one section per check, the failures."""
    verdict = 'all checks passed' if report['ok'] else f'{len(report["failures"])} failure(s)'
    lines = [
        '# GPU check',
        '',
        '| field | value |',
        '|---|---|',
        f'| command | `{report["command"]}` |',
        *_machine_rows(report['machine']),
        f'| run time | {report["minutes"]:.1f} min |',
        f'| result | {verdict} |',
        '',
    ]
    for name, check in report['checks'].items():
        title, render = _SECTIONS[name]
        body = [f'Failed: {check["error"]}'] if 'error' in check else render(check)
        lines += [f'## {title}', '', *body, '']
    lines += ['## Failures', '']
    lines += [f'- {f}' for f in report['failures']] or ['none']
    return '\n'.join(lines) + '\n'


def write_report(report: Mapping[str, Any], json_path: Path) -> tuple[Path, Path]:
    """Write the report's JSON to ``json_path`` and its markdown beside it (``.md``).

    Both are written under temporary names in the same folder and moved into place once
    both are complete; on an error neither file is touched and the temporary ones are gone.

    Returns:
        ``(json_path, md_path)``.
    """
    json_path = Path(json_path)
    md_path = json_path.with_suffix('.md')
    json_path.parent.mkdir(parents=True, exist_ok=True)
    texts = {
        json_path: json.dumps(report, indent=2, default=float) + '\n',
        md_path: report_markdown(report),
    }
    temps = {path: path.with_name(f'.{path.name}.tmp') for path in texts}
    try:
        for path, text in texts.items():
            temps[path].write_text(text)
        for path, temp in temps.items():
            os.replace(temp, path)
    finally:
        for temp in temps.values():
            temp.unlink(missing_ok=True)
    return json_path, md_path


# --------------------------------------------------------------------------- command line


def parse_args(argv: Optional[Sequence[str]] = None) -> CheckSettings:
    """`CheckSettings` from the command line."""
    parser = argparse.ArgumentParser(
        prog='bash tools/misc/gpu_check.sh', description=__doc__.split('\n')[0]
    )
    parser.add_argument('--quick', action='store_true', help=f'smaller run: {QUICK}')
    parser.add_argument('--device', default='cuda', help='CUDA device (default cuda)')
    parser.add_argument(
        '--out',
        type=Path,
        default=DEFAULT_REPORT,
        help=f'report JSON file, relative to the repository root (default {DEFAULT_REPORT}; '
        'the markdown goes beside it)',
    )
    parser.add_argument('--use-dcn', action='store_true', help='DCN in DLANeck (default off)')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    out = args.out if args.out.is_absolute() else data_paths.repo_root() / args.out
    settings = CheckSettings(device=args.device, out=out, use_dcn=args.use_dcn, seed=args.seed)
    return replace(settings, **QUICK) if args.quick else settings


def run_checks(settings: CheckSettings) -> dict[str, dict[str, Any]]:
    """The three checks on ``settings.device``; one that raises is recorded as failed."""
    device = settings.device
    evaluators = {
        REFERENCE: package_evaluator('cpu'),
        'package_cuda': package_evaluator(device),
        'mmdet3d_cuda': mmdet3d_evaluate,
    }
    steps: dict[str, Callable[[], dict[str, Any]]] = {
        'metric': lambda: metric_check(embedded_ground_truth(), evaluators),
        'speed': lambda: speed_check(
            settings.cores,
            device,
            settings.rounds,
            settings.warmup,
            settings.use_dcn,
            settings.seed,
        ),
        'training': lambda: training_check(device, settings.train_iters, settings.seed),
    }
    checks = {}
    for name, step in steps.items():
        say(f'{name} ...')
        t0 = time.perf_counter()
        try:
            checks[name] = step()
        except Exception as err:  # recorded: the other checks still run
            checks[name] = dict(
                error=error_text(err), failures=[f'{name}: {error_text(err)}'], ok=False
            )
        checks[name]['seconds'] = time.perf_counter() - t0
        say(f'{name}: {"ok" if checks[name]["ok"] else "FAILED"}')
    return checks


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the GPU check; 0 when every check passes, 1 when one fails, 2 without CUDA.

    Without a usable CUDA device it prints one line to stderr and writes nothing.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    settings = parse_args(argv)
    problem = cuda_problem(settings.device)
    if problem is not None:
        print(f'gpu_check: {problem}; nothing was run or written', file=sys.stderr)
        return 2
    from mogde_plugin.analysis.records import machine_info

    if torch.device(settings.device).index is not None:
        torch.cuda.set_device(torch.device(settings.device))
    t0 = time.perf_counter()
    machine = dict(machine_info(), gpu=gpu_info(settings.device))
    say(f'{machine["gpu"]["gpu_name"]}, torch {machine["torch"]}, CUDA {torch.version.cuda}')
    checks = run_checks(settings)
    command = shlex.join([*MODULE_COMMAND, *argv])
    report = build_report(settings, command, machine, checks, (time.perf_counter() - t0) / 60)
    if 'metric' in checks and 'table' in checks['metric']:
        print(checks['metric']['table'])
    if 'speed' in checks and 'cores' in checks['speed']:
        print(speed_table(checks['speed']))
    training = checks.get('training', {})
    if 'first_mean' in training:
        first, last = (number_text(training[k], 4) for k in ('first_mean', 'last_mean'))
        window = training['window']
        print(f'training loss: first {window} mean {first}, last {window} mean {last}')
    if settings.out is not None:
        paths = write_report(report, settings.out)
        say('written ' + ', '.join(data_paths.repo_relative(p) for p in paths))
    for line in report['failures']:
        print(f'FAILED {line}', file=sys.stderr)
    say('all checks passed' if report['ok'] else f'{len(report["failures"])} failure(s)')
    return 0 if report['ok'] else 1


if __name__ == '__main__':
    sys.exit(main())
