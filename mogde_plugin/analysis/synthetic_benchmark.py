"""The synthetic-KITTI benchmark: its figures, their tables and the run's settings checks.

The benchmark run (:mod:`mogde_plugin.analysis.synthetic_run`, the command line
``tools/analysis_tools/synthetic_benchmark.py``) trains a baseline and its +MoGDE twin on
synthetic KITTI frames and tests both on the same held-out scenes rendered at several camera
pose spreads sigma (docs/synthetic.md). Every figure it reports comes from the flat metric dict
that ``Runner.test()`` returns with ``MoGDEDistanceKittiMetric`` (keys such as
``Kitti metric/pred_instances_3d/KITTI/Car_3D_AP40_moderate_strict``; see
:mod:`mogde_plugin.evaluation.distance_metric`) and is computed here:

- `metric_value`: one figure of a metric dict, by its name after the metric's prefix;
- `benchmark_row`: the figures of one (model, sigma): Car 3D and BEV AP40 at moderate, IoU 0.7
  (strict) and 0.5 (loose); per depth bin the Car 3D AP40 (moderate, strict) and the mean
  absolute depth error of the matched cars with the matched and counted numbers; the same
  depth error over all depths; the mean absolute pitch / roll error (``None`` for a model that
  predicts no pose);
- `figure_drops`: ``figure(sigma 0) - figure(sigma)`` of the same model, for every figure
  but the counts (AP: positive means AP lost; errors: negative means the error grew);
- `benchmark_report`, `report_markdown`, `report_json`: every (model, sigma), one table per
  figure group with a row per sigma and the models side by side, plus the drop tables;
- `synthetic_meta_mismatches`: whether a generated folder is the one requested.

Whether two configs are a baseline and its +MoGDE twin is
:func:`mogde_plugin.analysis.config_pairs.config_pair_differences`.

A figure the metric leaves undefined is NaN (a bin without counted cars: "n/a (no objects)";
a bin whose cars none was matched: "n/a (0/N matched)"); a figure a model does not have is
``None`` ("-"). JSON has no NaN: `report_json` writes ``null`` for it (the counts beside tell
which case it is).
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any, Optional

from mogde_plugin.analysis.overfit import IOU_LEVELS

__all__ = [
    'ALL_DEPTHS',
    'AP_FIGURES',
    'PRED',
    'benchmark_report',
    'benchmark_row',
    'distance_bins',
    'figure_drops',
    'metric_value',
    'report_json',
    'report_markdown',
    'synthetic_meta_mismatches',
]

#: the prediction set whose figures the benchmark reports (the 3D boxes)
PRED = 'pred_instances_3d'
#: ``(kind, IoU level)`` of the whole-set Car AP40 figures (moderate difficulty)
AP_FIGURES: tuple[tuple[str, str], ...] = (
    ('3D', 'strict'),
    ('BEV', 'strict'),
    ('3D', 'loose'),
    ('BEV', 'loose'),
)
#: the distance metric's name of its all-depths entry (depth errors only)
ALL_DEPTHS = 'all'
#: the per-bin figures that get a drop (counts do not)
_BIN_DROP_FIGURES = ('ap_3d_strict', 'depth_abs_err_m')
_POSE_FIGURES = ('pitch_abs_err_deg', 'roll_abs_err_deg')
_BIN_KEY = re.compile(rf'(?:^|/){PRED}/Distance/([^/]+)/Car_depth_abs_err_m$')


# --------------------------------------------------------------------------- figures


def metric_value(metrics: Mapping[str, float], name: str) -> float:
    """One figure of a flat metric dict, by its name after the metric's prefix.

    Args:
        metrics: what ``Runner.test()`` returns, e.g.
            ``{'Kitti metric/pred_instances_3d/KITTI/Car_3D_AP40_moderate_strict': 12.3, ...}``.
        name: the key, or its end after a ``/`` (``'pred_instances_3d/KITTI/Car_3D_...'``).

    Returns:
        The value as a float (NaN kept).

    Raises:
        KeyError: no key, or more than one, is ``name`` or ends in ``'/' + name``; the
            message names ``name``.
    """
    hits = [k for k in metrics if k == name or k.endswith('/' + name)]
    if len(hits) != 1:
        found = 'no key' if not hits else f'{len(hits)} keys ({", ".join(sorted(hits))})'
        raise KeyError(
            f'metric {name!r}: {found} among the {len(metrics)} results end in it '
            '(were the models tested with MoGDEDistanceKittiMetric?)'
        )
    return float(metrics[hits[0]])


def distance_bins(metrics: Mapping[str, float]) -> list[str]:
    """The depth bins of a ``MoGDEDistanceKittiMetric`` result, in its order, without ``'all'``.

    Raises:
        KeyError: no ``pred_instances_3d/Distance/<bin>/Car_depth_abs_err_m`` key.
    """
    bins = []
    for key in metrics:
        match = _BIN_KEY.search(key)
        if match and match.group(1) != ALL_DEPTHS and match.group(1) not in bins:
            bins.append(match.group(1))
    if not bins:
        raise KeyError(
            f'metric {PRED}/Distance/<bin>/Car_depth_abs_err_m: no key among the '
            f'{len(metrics)} results (were the models tested with MoGDEDistanceKittiMetric?)'
        )
    return bins


def _count(metrics: Mapping[str, float], name: str) -> int:
    return int(metric_value(metrics, name))


def _depth_figures(metrics: Mapping[str, float], bin_key: str) -> dict[str, Any]:
    head = f'{PRED}/Distance/{bin_key}/Car_'
    return dict(
        depth_abs_err_m=metric_value(metrics, head + 'depth_abs_err_m'),
        depth_num_matched=_count(metrics, head + 'depth_num_matched'),
        depth_num_gt=_count(metrics, head + 'depth_num_gt'),
    )


def benchmark_row(metrics: Mapping[str, float], model: str, sigma: float) -> dict[str, Any]:
    """The figures of one model tested at one pose spread.

    Args:
        metrics: the flat metric dict of ``Runner.test()`` with ``MoGDEDistanceKittiMetric``.
        model: the model's name in the report.
        sigma: the pose spread (degrees) of the test frames.

    Returns:
        ``{'model', 'sigma', 'ap', 'bins', 'pose'}``:

        - ``ap``: ``{'3D_strict', 'BEV_strict', '3D_loose', 'BEV_loose'}`` Car AP40 at
          moderate (`AP_FIGURES`);
        - ``bins``: per depth bin (the metric's order) ``ap_3d_strict`` (Car 3D AP40,
          moderate, IoU 0.7, NaN without counted cars), ``num_gt`` (counted moderate cars),
          ``depth_abs_err_m`` (mean ``|z_pred - z_gt|`` of the matched cars, NaN without a
          match), ``depth_num_matched``, ``depth_num_gt``; then ``'all'`` with the three
          depth figures over all depths;
        - ``pose``: ``{'pitch_abs_err_deg', 'roll_abs_err_deg', 'num_images'}``, or None when
          the metrics have no pose figures (a model without a pose head).

    Raises:
        KeyError: a figure is missing (the message names its key).
    """
    ap = {
        f'{kind}_{iou}': metric_value(metrics, f'{PRED}/KITTI/Car_{kind}_AP40_moderate_{iou}')
        for kind, iou in AP_FIGURES
    }
    bins: dict[str, dict[str, Any]] = {}
    for bin_key in distance_bins(metrics):
        head = f'{PRED}/Distance/{bin_key}/Car_'
        bins[bin_key] = dict(
            ap_3d_strict=metric_value(metrics, head + '3D_AP40_moderate_strict'),
            num_gt=_count(metrics, head + 'num_gt_moderate'),
            **_depth_figures(metrics, bin_key),
        )
    bins[ALL_DEPTHS] = _depth_figures(metrics, ALL_DEPTHS)
    has_pose = any(k.endswith(f'pose/{f}') for k in metrics for f in _POSE_FIGURES)
    pose = None
    if has_pose:
        pose = {f: metric_value(metrics, f'pose/{f}') for f in _POSE_FIGURES}
        pose['num_images'] = _count(metrics, 'pose/num_images')
    return dict(model=str(model), sigma=float(sigma), ap=ap, bins=bins, pose=pose)


def figure_drops(row: Mapping[str, Any], reference: Mapping[str, Any]) -> dict[str, Any]:
    """``reference - row`` for every figure but the counts (`benchmark_row` layout).

    Args:
        row: a `benchmark_row`.
        reference: the same model's row at sigma 0.

    Returns:
        ``{'ap': {...}, 'bins': {bin: {'ap_3d_strict', 'depth_abs_err_m'}}, 'pose': {...} or
        None}`` (``'all'`` has the depth error only); NaN where either figure is NaN.

    Raises:
        ValueError: the rows are of different models or have different bins.
    """
    if row['model'] != reference['model']:
        raise ValueError(f'drop of {row["model"]!r} measured from {reference["model"]!r}')
    if list(row['bins']) != list(reference['bins']):
        raise ValueError(
            f'{row["model"]!r}: bins {list(row["bins"])} at sigma {row["sigma"]:g} differ from '
            f'{list(reference["bins"])} at sigma {reference["sigma"]:g}'
        )
    bins = {
        b: {
            f: float(reference['bins'][b][f]) - float(v)
            for f, v in figures.items()
            if f in _BIN_DROP_FIGURES
        }
        for b, figures in row['bins'].items()
    }
    pose = None
    if row['pose'] is not None and reference['pose'] is not None:
        pose = {f: float(reference['pose'][f]) - float(row['pose'][f]) for f in _POSE_FIGURES}
    return dict(
        ap={k: float(reference['ap'][k]) - float(v) for k, v in row['ap'].items()},
        bins=bins,
        pose=pose,
    )


def benchmark_report(
    results: Mapping[str, Mapping[float, Mapping[str, float]]],
) -> dict[str, Any]:
    """Every (model, sigma) row with its drop from sigma 0.

    Args:
        results: ``{model: {sigma: metrics}}``, models in report order, each tested at the
            same sigmas (0 among them) with the same depth bins.

    Returns:
        ``{'models': [...], 'sigmas': [ascending], 'bins': [... , 'all'], 'rows': [...]}``,
        rows in model order then ascending sigma, each a `benchmark_row` with ``'drop'``
        (`figure_drops` from the model's sigma-0 row).

    Raises:
        ValueError: no models, a model without sigma 0, models tested at different sigmas
            or with different bins.
        KeyError: a figure is missing (`benchmark_row`).
    """
    if not results:
        raise ValueError('no models to report')
    models = list(results)
    sigma_sets = {m: sorted({float(s) for s in results[m]}) for m in models}
    sigmas = sigma_sets[models[0]]
    for model in models:
        if 0.0 not in sigma_sets[model]:
            raise ValueError(f'model {model!r} has no sigma-0 result to measure the drops from')
        if sigma_sets[model] != sigmas:
            raise ValueError(
                f'models tested at different sigmas: {models[0]!r} {sigmas}, '
                f'{model!r} {sigma_sets[model]}'
            )
    rows = []
    bins: Optional[list[str]] = None
    for model in models:
        by_sigma = {float(s): m for s, m in results[model].items()}
        model_rows = [benchmark_row(by_sigma[s], model, s) for s in sigmas]
        for row in model_rows:
            if bins is None:
                bins = list(row['bins'])
            elif list(row['bins']) != bins:
                raise ValueError(
                    f'{model!r} at sigma {row["sigma"]:g} has bins {list(row["bins"])}, '
                    f'the first model {bins}'
                )
        reference = model_rows[sigmas.index(0.0)]
        rows += [dict(row, drop=figure_drops(row, reference)) for row in model_rows]
    return dict(models=models, sigmas=sigmas, bins=bins, rows=rows)


# --------------------------------------------------------------------------- rendering


def _is_nan(value: Any) -> bool:
    return isinstance(value, float) and math.isnan(value)


def _ap_cell(value: float) -> str:
    return 'n/a (no objects)' if _is_nan(value) else f'{value:.2f}'


def _depth_cell(figures: Mapping[str, Any]) -> str:
    err, matched, num_gt = (
        figures['depth_abs_err_m'],
        figures['depth_num_matched'],
        figures['depth_num_gt'],
    )
    if _is_nan(err):
        return 'n/a (no objects)' if num_gt == 0 else f'n/a (0/{num_gt} matched)'
    return f'{err:.3f} ({matched}/{num_gt})'


def _pose_cell(pose: Optional[Mapping[str, Any]], figure: str) -> str:
    if pose is None:
        return '-'
    value = pose[figure]
    return 'n/a (no measured pose)' if _is_nan(value) else f'{value:.3f}'


def _drop_cell(value: Optional[float], digits: int) -> str:
    if value is None:
        return '-'
    return 'n/a' if _is_nan(value) else f'{value:+.{digits}f}'


def _table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    return lines + ['| ' + ' | '.join(cells) + ' |' for cells in body]


def report_markdown(report: Mapping[str, Any]) -> str:
    """The figure tables of a `benchmark_report` as markdown.

    One table per figure group, a row per sigma, the models side by side under each figure:
    Car AP40 at moderate (3D / BEV, IoU 0.7 / 0.5); Car 3D AP40 (moderate, IoU 0.7) per depth
    bin; depth error of the matched cars per bin and over all depths (``err (matched /
    counted)``); pitch / roll error. Each group is followed by its drop table (sigma > 0,
    ``sigma 0 minus sigma``), when the report has such sigmas.
    """
    models, sigmas = report['models'], report['sigmas']
    rows = {(r['model'], float(r['sigma'])): r for r in report['rows']}
    bins = [b for b in report['bins'] if b != ALL_DEPTHS]
    depth_bins = [*bins, ALL_DEPTHS]
    later = [s for s in sigmas if s != 0.0]
    out: list[str] = []

    def group(title: str, note: str, figures: Sequence[tuple[str, str]], value, drop) -> None:
        """``figures``: ``(key, column name)``; ``value`` / ``drop``: ``(row, key) -> cell``."""
        header = ['sigma'] + [f'{name} {m}' for _, name in figures for m in models]

        def body(cell, at: Sequence[float]) -> list[list[str]]:
            return [
                [f'{s:g}'] + [cell(rows[m, s], key) for key, _ in figures for m in models]
                for s in at
            ]

        out.extend([f'### {title}', '', note, '', *_table(header, body(value, sigmas))])
        if later:
            out.extend(['', f'Drop from sigma 0, {title}:', ''])
            out.extend(_table(header, body(drop, later)))
        out.append('')

    group(
        'Car AP40, moderate',
        'KITTI AP40 of the whole test set at IoU 0.7 (strict) and 0.5 (loose); '
        'drop = AP at sigma 0 minus AP at sigma (positive: AP lost).',
        [(f'{k}_{lv}', f'{k} @{IOU_LEVELS[lv]:g}') for k, lv in AP_FIGURES],
        lambda r, f: _ap_cell(r['ap'][f]),
        lambda r, f: _drop_cell(r['drop']['ap'][f], 2),
    )
    group(
        'Car 3D AP40 per depth bin (moderate, IoU 0.7)',
        'Bins of ground-truth depth (camera z); a bin without counted cars has no AP.',
        [(b, b) for b in bins],
        lambda r, f: _ap_cell(r['bins'][f]['ap_3d_strict']),
        lambda r, f: _drop_cell(r['drop']['bins'][f]['ap_3d_strict'], 2),
    )
    group(
        'Depth error of the matched cars (m)',
        'Mean |z_pred - z_gt| of the moderate cars matched at 2D IoU 0.7 (matched / counted '
        'cars); drop = error at sigma 0 minus error at sigma (negative: the error grew).',
        [(b, b) for b in depth_bins],
        lambda r, f: _depth_cell(r['bins'][f]),
        lambda r, f: _drop_cell(r['drop']['bins'][f]['depth_abs_err_m'], 3),
    )
    group(
        'Camera pose error (degrees)',
        "Mean absolute pitch / roll error of the predicted pose against the frame's exact one; "
        '"-": the model predicts no pose.',
        [('pitch_abs_err_deg', 'pitch'), ('roll_abs_err_deg', 'roll')],
        lambda r, f: _pose_cell(r['pose'], f),
        lambda r, f: _drop_cell(None if r['drop']['pose'] is None else r['drop']['pose'][f], 3),
    )
    return '\n'.join(out)


def report_json(value: Any) -> Any:
    """A copy of ``value`` (a report or any nest of dicts / lists) with NaN as None, so that
    ``json.dumps(..., allow_nan=False)`` writes it."""
    if isinstance(value, Mapping):
        return {k: report_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [report_json(v) for v in value]
    if _is_nan(value):
        return None
    return copy.copy(value)


# --------------------------------------------------------------------------- run settings


def synthetic_meta_mismatches(meta: Mapping[str, Any], **wanted: Any) -> list[str]:
    """How a generated folder's ``synthetic_meta.json`` differs from the requested settings.

    Args:
        meta: the meta dict `write_synthetic_kitti` wrote (``num``, ``seed``, ``first``,
            ``val_fraction``, ``config`` with ``pose_sigma`` / ``pose_dist`` / ``size``,
            ``label_dir`` as the folder's base name).
        wanted: any of ``num``, ``seed``, ``first``, ``val_fraction``, ``pose_sigma``,
            ``pose_dist``, ``size``, ``label_dir`` (a path: its base name is compared).

    Returns:
        ``'name: have X, want Y'`` per differing setting (empty: the folder is the one asked
        for); a setting absent from ``meta`` differs.

    Raises:
        ValueError: an unknown setting name.
    """
    config = meta.get('config') or {}
    have = dict(
        num=meta.get('num'),
        seed=meta.get('seed'),
        first=meta.get('first'),
        val_fraction=meta.get('val_fraction'),
        pose_sigma=config.get('pose_sigma'),
        pose_dist=config.get('pose_dist'),
        size=config.get('size'),
        label_dir=meta.get('label_dir'),
    )
    out = []
    for name, want in wanted.items():
        if name not in have:
            raise ValueError(f'unknown synthetic setting {name!r}; expected one of {list(have)}')
        got = have[name]
        if name == 'label_dir':
            want = _base_name(want)
        if name == 'size':
            same = got is not None and [int(v) for v in got] == [int(v) for v in want]
        elif isinstance(want, float) or name in ('val_fraction', 'pose_sigma'):
            same = got is not None and math.isclose(float(got), float(want), abs_tol=1e-12)
        else:
            same = got == want
        if not same:
            out.append(f'{name}: have {got!r}, want {want!r}')
    return out


def _base_name(path: Any) -> str:
    """The base name of a path as the generator records it (trailing separators ignored)."""
    return re.split(r'[\\/]', str(path).rstrip('/\\'))[-1]
