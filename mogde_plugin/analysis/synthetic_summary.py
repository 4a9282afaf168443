"""Seeds of the synthetic benchmark summarised: mean and 95 % interval per arm and pose spread.

Each run of ``tools/analysis_tools/synthetic_benchmark.py --json RUN.json`` (one training seed
at one training pose spread) reports, per model and test sigma, moderate Car 3D AP40 at IoU
0.5 and 0.7 and the mean absolute depth error of the matched cars per distance bin
(:func:`~mogde_plugin.analysis.synthetic_benchmark.benchmark_report`). `summary_rows` groups
the runs of one core by ``(arm, train sigma, test sigma)`` and gives every figure as the mean
over the seeds with a Student-t 95 % interval (`mean_interval`); `summary_json` is the
``docs/reports/synthetic_summary.json`` document:

    {"commit": ..., "rows": [{"core", "arm", "train_sigma", "test_sigma", "seeds",
      "ap3d_mod_iou05": {"mean", "ci_low", "ci_high"}, "ap3d_mod_iou07": {...},
      "depth_err_40plus": {"mean", "ci_low", "ci_high", "matched"},
      "depth_err_20_40": {...}}, ...]}

``matched`` is the number of matched cars in that bin summed over the seeds. With one seed,
or a figure a seed leaves undefined (a bin without matched cars), the interval is ``null``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Optional

__all__ = ['ARMS', 'FIGURES', 'BINS', 'mean_interval', 'summary_json', 'summary_rows']

#: the report's model names -> the summary's arms
ARMS = {
    'baseline': 'baseline',
    '+MoGDE': 'mogde',
    '+MoGDE (true pose)': 'mogde-true-pose',
    '+MoGDE (nominal pose)': 'mogde-nominal-pose',
    "+MoGDE (another scene's ground)": 'mogde-shuffled-ground',
}
#: summary key -> the report row's AP key (moderate Car 3D AP40)
FIGURES = {'ap3d_mod_iou05': '3D_loose', 'ap3d_mod_iou07': '3D_strict'}
#: summary key -> the report's distance bin
BINS = {'depth_err_40plus': '40m+', 'depth_err_20_40': '20-40m'}


def mean_interval(values: Sequence[float], level: float = 0.95) -> dict[str, Optional[float]]:
    """Mean and Student-t interval of the mean of ``values`` (the seeds' figures).

    Args:
        values: one figure per seed; None or NaN entries make the result undefined.
        level: the interval's coverage.

    Returns:
        ``{'mean', 'ci_low', 'ci_high'}``: ``mean +- t(level, n - 1) * s / sqrt(n)``; the
        interval None for fewer than 2 values, all None for an undefined value.
    """
    from scipy import stats

    vals = list(values)
    if not vals or any(v is None or (isinstance(v, float) and math.isnan(v)) for v in vals):
        return dict(mean=None, ci_low=None, ci_high=None)
    n = len(vals)
    mean = sum(vals) / n
    if n < 2:
        return dict(mean=mean, ci_low=None, ci_high=None)
    sd = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * sd / math.sqrt(n)
    return dict(mean=mean, ci_low=mean - half, ci_high=mean + half)


def summary_rows(runs: Sequence[Mapping[str, Any]], core: str) -> list[dict[str, Any]]:
    """The rows of one core: one per ``(arm, train sigma, test sigma)`` over the runs' seeds.

    Args:
        runs: the JSON reports of ``synthetic_benchmark.py`` (``settings`` with
            ``train_sigma`` and ``seed``; ``report`` with ``rows``: ``model``, ``sigma``, ``ap``,
            ``bins``), one per seed and training spread.
        core: the detection core's name (``'GUPNet'``, ``'SMOKE'``).

    Returns:
        The rows (the module docstring's layout), sorted by arm (`ARMS` order), train sigma,
        test sigma.

    Raises:
        ValueError: two runs with the same train sigma and seed, or a model name outside `ARMS`.
    """
    seen: set[tuple[float, int]] = set()
    groups: dict[tuple[str, float, float], list[tuple[int, Mapping[str, Any]]]] = {}
    for run in runs:
        train_sigma = float(run['settings']['train_sigma'])
        seed = int(run['settings']['seed'])
        if (train_sigma, seed) in seen:
            raise ValueError(f'two runs at train sigma {train_sigma:g} with seed {seed}')
        seen.add((train_sigma, seed))
        for row in run['report']['rows']:
            if row['model'] not in ARMS:
                raise ValueError(f'unknown model {row["model"]!r}: expected one of {list(ARMS)}')
            key = (ARMS[row['model']], train_sigma, float(row['sigma']))
            groups.setdefault(key, []).append((seed, row))
    order = list(ARMS.values())
    out = []
    for (arm, train_sigma, test_sigma), items in sorted(
        groups.items(), key=lambda kv: (order.index(kv[0][0]), kv[0][1], kv[0][2])
    ):
        items.sort(key=lambda item: item[0])
        rec: dict[str, Any] = dict(
            core=core,
            arm=arm,
            train_sigma=train_sigma,
            test_sigma=test_sigma,
            seeds=[seed for seed, _ in items],
        )
        for name, ap_key in FIGURES.items():
            rec[name] = mean_interval([row['ap'].get(ap_key) for _, row in items])
        for name, bin_name in BINS.items():
            cells = [row['bins'].get(bin_name, {}) for _, row in items]
            rec[name] = dict(
                mean_interval([c.get('depth_abs_err_m') for c in cells]),
                matched=int(sum(int(c.get('depth_num_matched') or 0) for c in cells)),
            )
        out.append(rec)
    return out


def summary_json(runs_by_core: Mapping[str, Sequence[Mapping[str, Any]]], commit: Optional[str]):
    """The summary document: ``{'commit': commit, 'rows': [...]}`` over every core."""
    rows = [r for core, runs in runs_by_core.items() for r in summary_rows(runs, core)]
    return dict(commit=commit, rows=rows)
