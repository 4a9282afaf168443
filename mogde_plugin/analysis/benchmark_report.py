"""The report of a (baseline, +MoGDE) benchmark: the measuring of every pair and its markdown.

``tools/analysis_tools/benchmark.py`` is the command line over `measure_pairs` and `markdown`
/ `plain`. A *result* is ``{'meta': {...}, 'pairs': [{'raw', 'summary'}, ...]}``: ``meta`` is
`mogde_plugin.analysis.records.machine_info` with ``command``, ``loadavg_end`` and
``run_minutes``; ``raw`` is :func:`mogde_plugin.analysis.benchmark.measure_pair`'s dict (config
and root paths relative to the repository), ``summary`` its
:func:`mogde_plugin.analysis.benchmark_stats.summarise_pair`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any, Dict, List, Optional

from mogde_plugin.analysis.benchmark import LOGGER, STAGES, measure_pair
from mogde_plugin.analysis.benchmark_stats import GOAL, summarise_pair
from mogde_plugin.analysis.records import load_average, machine_info
from mogde_plugin.utils import data_paths

__all__ = [
    'METHOD',
    'MODES',
    'MODE_NAMES',
    'headline',
    'markdown',
    'measure_pairs',
    'plain',
    'resummarise',
]

MODES = ('inference', 'train')
MODE_NAMES = {'inference': 'inference', 'train': 'one training step'}


# ----------------------------------------------------------------------------- rendering


METHOD = [
    '## Method',
    '',
    '- Latency ratio: the median over the rounds of (+MoGDE time / baseline time in the same '
    'round); [min-max] is the spread of those per-round ratios, the interval a percentile '
    'bootstrap of their median. Each round calls both models once, alternating which goes '
    'first, so the load of other jobs hits both alike. The CPU-time ratio (process time, all '
    'threads) is a cross-check that is less sensitive to waiting for a core; with 1 thread it '
    'is the closest to the work itself.',
    '- Additive estimate: 1 + (GDE + fusion stage times, hook-timed inside the +MoGDE calls) / '
    'baseline time, what the two modules add if nothing else changes; a whole-call ratio above '
    'it is load noise or second-order effects (allocator, caches). None for a training step: '
    'the hooks see the forward only.',
    '- Peak memory: the largest running sum of the tensor allocations and frees that '
    '`torch.profiler` records during one call after a warm-up call, i.e. the tensor memory the '
    'call needs beyond what exists before it: the weights and, in training, the optimizer state '
    '(the gradients are allocated inside the step, `zero_grad` sets them to None, so they '
    'count). "With them" adds parameters, buffers and optimizer state. Exact and repeatable.',
    '- Whole GDE share: the GDE stage (pose head and ground depth map together) over the '
    '+MoGDE call, median over the rounds.',
    '- 2 threads on a shared 2-core machine: each parallel operator waits at its barrier for a '
    'thread another job may hold, which costs the many small operators of the fusion far more '
    "than the backbone's large convolutions; the 1-thread figures measure the work.",
    '',
]


def _pct(x: float) -> str:
    return f'{100 * x:.1f} %'


def _ratio(r: Dict[str, float]) -> str:
    """``1.043 [1.00-1.21], 95 % CI 1.02-1.06``."""
    return (
        f'{r["median"]:.3f} [{r["min"]:.2f}-{r["max"]:.2f}], '
        f'{100 * r["level"]:.0f} % CI {r["ci_low"]:.3f}-{r["ci_high"]:.3f}'
    )


def _name(path: str) -> str:
    return os.path.splitext(os.path.basename(path))[0]


def headline(pair: Dict[str, Any]) -> List[str]:
    """The figures of one pair as bullet lines."""
    s, lines = pair['summary'], []
    for mode, by_threads in s['latency'].items():
        for threads, e in by_threads.items():
            line = (
                f'- {MODE_NAMES[mode]} latency, {threads} thread(s): **{_ratio(e["ratio"])}** '
                f'(median of {e["ratio"]["rounds"]} per-round ratios [min-max], bootstrap '
                f'interval of the median; CPU time {e["cpu_ratio"]["median"]:.3f})'
            )
            if e['additive'] is not None:
                sh = e['additive']['shares']
                line += (
                    f'; additive estimate {e["additive"]["ratio"]:.3f} (GDE '
                    f'{_pct(sh["GDE"])} + fusion {_pct(sh["fusion"])} of the baseline)'
                )
            lines.append(line + '.')
    for mode, m in s['memory'].items():
        lines.append(
            f'- {MODE_NAMES[mode]} peak memory: **{m["ratio"]:.3f}** '
            f'({m["mogde_bytes"] / 2**20:.1f} / {m["baseline_bytes"] / 2**20:.1f} MiB of tensors '
            f'beyond the weights{" and optimizer state" if mode == "train" else ""}; with them '
            f'{m["total_ratio"]:.3f}).'
        )
    p = s['params']
    gde_time = ', '.join(
        f'{_pct(e["gde_share"])} at {t} thread(s)'
        for t, e in s['latency'].get('inference', {}).items()
    )
    lines.append(
        f'- whole GDE (pose head + ground depth map): {gde_time} of the +MoGDE inference '
        f'time; {p["gde"]:,} parameters = {_pct(p["gde_share"])} of the detector '
        f'({p["gde_pose_head"]:,} in the pose head).'
    )
    lines.append(
        f'- parameters: baseline {p["baseline"]:,}, +MoGDE {p["mogde"]:,} ({p["mogde_ratio"]:.3f}'
        f' x; fusion {p["fusion"]:,} = {_pct(p["fusion_share"])}).'
    )

    def yes(v: Optional[bool]) -> str:
        return 'not measured' if v is None else ('met' if v else 'NOT met')

    def per_threads(d: Dict[str, bool]) -> str:
        return ', '.join(f'{yes(v)} at {t} thr.' for t, v in d.items())

    met = '; '.join(
        f'{MODE_NAMES[k]}: wall time {per_threads(v["latency"])}, CPU time '
        f'{per_threads(v["cpu_time"])}, peak memory {yes(v["memory"])}'
        for k, v in s['goal_met'].items()
    )
    lines.append(f'- goal <= {GOAL} (median per-round ratio; peak memory): {met}.')
    return lines


def _latency_table(pair: Dict[str, Any]) -> List[str]:
    lines = [
        '| mode | threads | baseline s | +MoGDE s | ratio (median of rounds) | min-max '
        '| 95 % CI | CPU-time ratio |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for mode, by_threads in pair['summary']['latency'].items():
        for t, e in by_threads.items():
            r = e['ratio']
            lines.append(
                f'| {MODE_NAMES[mode]} | {t} | {e["baseline_s"]:.3f} | {e["mogde_s"]:.3f} | '
                f'{r["median"]:.3f} | {r["min"]:.3f}-{r["max"]:.3f} | '
                f'{r["ci_low"]:.3f}-{r["ci_high"]:.3f} | {e["cpu_ratio"]["median"]:.3f} |'
            )
    return lines


def _stage_table(pair: Dict[str, Any]) -> List[str]:
    cols = [(m, t) for m, bt in pair['summary']['latency'].items() for t in bt]
    head = ' | '.join(f'{MODE_NAMES[m]}, {t} thr.: baseline | +MoGDE' for m, t in cols)
    lines = [f'| stage | {head} |', '|---|' + '---|---|' * len(cols)]
    names: List[str] = list(STAGES)  # pipeline order, then any other recorded stage
    for m, t in cols:
        for st in pair['summary']['latency'][m][t]['stages_s'].values():
            names += [k for k in st if k not in names]
    present = {k for m, t in cols for st in pair['summary']['latency'][m][t]['stages_s'].values()
               for k in st}  # fmt: skip
    names = [k for k in names if k in present]
    for k in names:
        cells = []
        for m, t in cols:
            st = pair['summary']['latency'][m][t]['stages_s']
            for model in ('baseline', 'mogde'):
                v = st[model].get(k)
                cells.append('-' if v is None else f'{v * 1e3:.1f}')
        lines.append(f'| {k} | ' + ' | '.join(cells) + ' |')
    totals = []
    for m, t in cols:
        e = pair['summary']['latency'][m][t]
        totals += [f'{e["baseline_s"] * 1e3:.1f}', f'{e["mogde_s"] * 1e3:.1f}']
    lines.append('| **whole call** | ' + ' | '.join(totals) + ' |')
    return lines


def markdown(result: Dict[str, Any]) -> str:
    """The report."""
    m = result['meta']
    lines = [
        '# Benchmarks: baseline vs +MoGDE',
        '',
        f'Written by `{m["command"]}` on {m["date"]} ({m["run_minutes"]:.0f} min).',
        '',
        f'Machine: {m["cpu_count"]}-core CPU shared with other jobs ({m["cpu_model"]}; load '
        f'average {m["loadavg_start"]} at the start, {m["loadavg_end"]} at the end), torch '
        f'{m["torch"]}, mmcv {m["mmcv"]}, mmdet3d {m["mmdet3d"]}, Python {m["python"]}. No GPU: '
        'every figure is CPU. Absolute times are indicative only; the ratios, measured side by '
        'side in one process, are what count.',
        '',
    ]
    for pair in result['pairs']:
        raw = pair['raw']
        lines += [
            f'## {_name(raw["configs"][0])} vs {_name(raw["configs"][1])}',
            '',
            f'Configs: `{raw["configs"][0]}`, `{raw["configs"][1]}`; KITTI frame {raw["frame"]} '
            f'through their pipelines, input {raw["image_shape"][2]} x {raw["image_shape"][1]}, '
            f'batch 1, `use_dcn={raw["use_dcn"]}`, random weights (the same for both).',
            '',
        ]
        lines += headline(pair)
        lines += ['', '### Latency', '']
        lines += _latency_table(pair)
        lines += [
            '',
            '### Stages',
            '',
            'Median ms over the same rounds (forward hooks; in a training step they see the '
            'forward only, the rest of the call is backward and the optimizer step). "GDE" '
            'includes its pose head.',
            '',
        ]
        lines += _stage_table(pair)
        lines.append('')
    lines += METHOD
    return '\n'.join(lines) + '\n'


def plain(result: Dict[str, Any]) -> str:
    """The headline of every pair, for stdout."""
    lines = []
    for pair in result['pairs']:
        raw = pair['raw']
        lines.append(f'{_name(raw["configs"][0])} vs {_name(raw["configs"][1])}:')
        lines += [h.replace('**', '') for h in headline(pair)]
    return '\n'.join(lines)


# ----------------------------------------------------------------------------- measuring


def measure_pairs(
    pairs: Sequence[Sequence[str]],
    *,
    command: str,
    root: str,
    frame: str,
    threads: Sequence[int],
    rounds: int,
    train_rounds: Optional[int],
    modes: Sequence[str],
    use_dcn: bool,
    boot: int,
) -> Dict[str, Any]:
    """Measure and summarise every ``(baseline config, +MoGDE config)`` pair.

    Args:
        pairs: config file pairs.
        command: the command line recorded in ``meta``.
        root, frame, threads, rounds, train_rounds, modes, use_dcn: of `measure_pair`.
        boot: bootstrap resamples of `summarise_pair`.

    Returns:
        The result (module docstring).
    """
    t_start = time.perf_counter()
    meta = machine_info()
    meta['command'] = command
    result: Dict[str, Any] = dict(meta=meta, pairs=[])
    for base, mogde in pairs:
        LOGGER.info('pair %s : %s', base, mogde)
        raw = measure_pair(
            [base, mogde],
            root=root,
            frame=frame,
            threads=threads,
            rounds=rounds,
            train_rounds=train_rounds,
            modes=modes,
            use_dcn=use_dcn,
        )
        raw['configs'] = [os.path.relpath(c, data_paths.repo_root()) for c in raw['configs']]
        raw['root'] = os.path.relpath(raw['root'], data_paths.repo_root())
        result['pairs'].append(dict(raw=raw, summary=summarise_pair(raw, n_boot=boot)))
    meta['loadavg_end'] = load_average()
    meta['run_minutes'] = (time.perf_counter() - t_start) / 60
    return result


def resummarise(result: Dict[str, Any], boot: int) -> Dict[str, Any]:
    """``result`` with every pair's summary made again from its raw measurements (in place)."""
    for pair in result['pairs']:
        pair['summary'] = summarise_pair(pair['raw'], n_boot=boot)
    return result
