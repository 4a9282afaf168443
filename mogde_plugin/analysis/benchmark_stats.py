"""Statistics behind the benchmark figures: paired per-round ratios, bootstrap intervals,
additive estimates from stage timings, shares and memory ratios. numpy only.

A benchmark round calls every model once (round-robin), so the time of a model and of its
baseline in the same round share that round's machine load: the ratio of the two is the paired
measurement, and the figure is the median of those per-round ratios, with their min-max spread
and a percentile-bootstrap interval of the median.
"""

from __future__ import annotations

from typing import Dict, Mapping, Sequence

import numpy as np

__all__ = [
    'ADDED_STAGES',
    'GOAL',
    'additive_estimate',
    'bootstrap_median_interval',
    'per_round_ratios',
    'ratio_summary',
    'share',
    'summarise_pair',
]

#: The project's budget: +MoGDE / baseline <= GOAL in latency and in peak memory.
GOAL = 1.10
#: The stages a +MoGDE model adds to its baseline (the GDE includes its pose head).
ADDED_STAGES = ('GDE', 'fusion')


def per_round_ratios(times: Sequence[float], base_times: Sequence[float]) -> np.ndarray:
    """Each round's time over the baseline's time in the same round.

    Args:
        times: ``(R,)`` seconds of the model, one per round.
        base_times: ``(R,)`` seconds of the baseline, same rounds.

    Returns:
        ``(R,)`` float64 ratios.
    """
    t = np.asarray(times, dtype=np.float64)
    b = np.asarray(base_times, dtype=np.float64)
    if t.ndim != 1 or t.shape != b.shape or t.size == 0:
        raise ValueError(
            f'per_round_ratios: need two 1-D sequences of equal, non-zero length, got shapes '
            f'{t.shape} and {b.shape}'
        )
    if np.any(b <= 0) or not np.all(np.isfinite(t)):
        raise ValueError('per_round_ratios: baseline times must be > 0 and times finite')
    return t / b


def bootstrap_median_interval(
    values: Sequence[float], n_boot: int = 10000, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the median of ``values``.

    ``n_boot`` resamples of ``len(values)`` values drawn with replacement (indices from
    ``numpy.random.default_rng(seed).integers(0, n, size=(n_boot, n))``, row by row), the median
    of each, and the ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of those medians
    (numpy's default linear interpolation).

    Args:
        values: ``(n,)`` sample, n >= 1.
        n_boot: number of resamples.
        level: coverage, in (0, 1).
        seed: seed of the resampling.

    Returns:
        ``(low, high)``.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f'bootstrap_median_interval: need a non-empty 1-D sample, got {x.shape}')
    if not 0 < level < 1 or n_boot < 1:
        raise ValueError('bootstrap_median_interval: need 0 < level < 1 and n_boot >= 1')
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    medians = np.median(x[idx], axis=1)
    lo, hi = np.quantile(medians, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def ratio_summary(
    times: Sequence[float],
    base_times: Sequence[float],
    n_boot: int = 10000,
    level: float = 0.95,
    seed: int = 0,
) -> Dict[str, float]:
    """The latency figure of a model against its baseline from paired rounds.

    Args:
        times, base_times: ``(R,)`` seconds per round (see :func:`per_round_ratios`).
        n_boot, level, seed: of :func:`bootstrap_median_interval`.

    Returns:
        dict with ``median`` (of the per-round ratios), ``min``, ``max``, ``ci_low``,
        ``ci_high`` (bootstrap interval of the median), ``level`` and ``rounds``.
    """
    r = per_round_ratios(times, base_times)
    lo, hi = bootstrap_median_interval(r, n_boot, level, seed)
    return dict(
        median=float(np.median(r)),
        min=float(r.min()),
        max=float(r.max()),
        ci_low=lo,
        ci_high=hi,
        level=level,
        rounds=int(r.size),
    )


def additive_estimate(base_s: float, stage_s: Mapping[str, float]) -> Dict[str, object]:
    """Ratio a model would have if it only added ``stage_s`` to its baseline's time.

    ``1 + sum(stage_s) / base_s``: the stage times (e.g. the GDE and the fusion, timed by hooks
    inside the +MoGDE model) are what the model adds; the baseline time is the baseline model's
    median. Free of the noise between two whole-model medians.

    Args:
        base_s: baseline time, seconds (> 0).
        stage_s: added stage name -> seconds.

    Returns:
        dict with ``ratio`` and ``shares`` (stage -> seconds / ``base_s``).
    """
    if not base_s > 0:
        raise ValueError(f'additive_estimate: base_s must be > 0, got {base_s}')
    shares = {k: float(v) / base_s for k, v in stage_s.items()}
    return dict(ratio=1.0 + sum(shares.values()), shares=shares)


def share(part: float, whole: float) -> float:
    """``part / whole`` (e.g. a stage's time or a module's parameters in the detector's)."""
    if not whole > 0:
        raise ValueError(f'share: whole must be > 0, got {whole}')
    return float(part) / float(whole)


def _median_stage(records: Sequence[Mapping[str, float]], stage: str) -> float:
    return float(np.median([r.get(stage, 0.0) for r in records]))


def summarise_pair(
    raw: Mapping[str, object], n_boot: int = 10000, level: float = 0.95, seed: int = 0
) -> Dict[str, object]:
    """The figures of one (baseline, +MoGDE) pair from its raw measurements.

    Args:
        raw: ``mogde_plugin.analysis.benchmark.measure_pair``'s dict: ``params`` (``baseline``,
            ``mogde``, ``gde``, ``gde_pose_head``, ``fusion``), ``latency[mode][threads][model]``
            with per-round ``wall`` / ``cpu`` seconds and ``stages`` dicts (models
            ``baseline`` / ``mogde``; stages ``GDE`` and ``fusion`` in the +MoGDE model), and
            ``memory[mode][model]`` with ``peak_bytes`` and ``persistent_bytes``.
        n_boot, level, seed: of the bootstrap intervals.

    Returns:
        dict with
        ``params``: the counts and ``gde_share`` / ``fusion_share`` / ``mogde_ratio`` (of the
        +MoGDE detector's parameters, resp. +MoGDE / baseline);
        ``latency[mode][threads]``: ``baseline_s`` / ``mogde_s`` (median wall), ``ratio`` and
        ``cpu_ratio`` (:func:`ratio_summary` of wall and CPU time), ``stages_s`` (model ->
        stage -> median seconds), ``gde_share`` (median over rounds of the GDE stage, pose head
        included, over the +MoGDE call) and, for inference, ``additive``
        (:func:`additive_estimate` of the median GDE and fusion stages over the baseline's
        median; ``None`` in training, where hooks see the forward only);
        ``memory[mode]``: ``baseline_bytes`` / ``mogde_bytes`` (peak), ``ratio`` (of the peaks)
        and ``total_ratio`` (peak + weights, buffers and optimizer state);
        ``goal`` and ``goal_met[mode]``: ``latency`` / ``cpu_time`` (threads -> whether the
        whole interval of the wall / CPU-time ratio is <= goal: its ``ci_high``) and ``memory``
        (peak ratio <= goal, an exact figure; ``None`` where not measured).
    """
    params = dict(raw['params'])
    out: Dict[str, object] = dict(
        params=dict(
            params,
            gde_share=share(params['gde'], params['mogde']),
            fusion_share=share(params['fusion'], params['mogde']),
            mogde_ratio=share(params['mogde'], params['baseline']),
        ),
        latency={},
        memory={},
        goal=GOAL,
        goal_met={},
    )
    for mode, by_threads in raw['latency'].items():
        out['latency'][mode] = {}
        for threads, rec in by_threads.items():
            base, mog = rec['baseline'], rec['mogde']
            stages = {}
            for n, r in rec.items():
                names = sorted({k for s in r['stages'] for k in s})
                stages[n] = {k: _median_stage(r['stages'], k) for k in names}
            base_s = float(np.median(base['wall']))
            gde_shares = [s.get('GDE', 0.0) / w for s, w in zip(mog['stages'], mog['wall'])]
            entry = dict(
                baseline_s=base_s,
                mogde_s=float(np.median(mog['wall'])),
                ratio=ratio_summary(mog['wall'], base['wall'], n_boot, level, seed),
                cpu_ratio=ratio_summary(mog['cpu'], base['cpu'], n_boot, level, seed),
                stages_s=stages,
                gde_share=float(np.median(gde_shares)),
                additive=None,
            )
            if mode == 'inference':
                added = {k: stages['mogde'].get(k, 0.0) for k in ADDED_STAGES}
                entry['additive'] = additive_estimate(base_s, added)
            out['latency'][mode][threads] = entry
    for mode, mem in raw.get('memory', {}).items():
        b, m = mem['baseline'], mem['mogde']
        out['memory'][mode] = dict(
            baseline_bytes=b['peak_bytes'],
            mogde_bytes=m['peak_bytes'],
            ratio=share(m['peak_bytes'], b['peak_bytes']),
            total_ratio=share(
                m['peak_bytes'] + m['persistent_bytes'], b['peak_bytes'] + b['persistent_bytes']
            ),
        )
    for mode, by_threads in out['latency'].items():
        mem = out['memory'].get(mode)
        out['goal_met'][mode] = dict(
            latency={t: bool(e['ratio']['ci_high'] <= GOAL) for t, e in by_threads.items()},
            cpu_time={t: bool(e['cpu_ratio']['ci_high'] <= GOAL) for t, e in by_threads.items()},
            memory=None if mem is None else bool(mem['ratio'] <= GOAL),
        )
    return out
