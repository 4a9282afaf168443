"""Benchmark statistics against hand-computed examples and a direct numpy resampling."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mogde_plugin.analysis.benchmark_stats import (
    additive_estimate,
    bootstrap_median_interval,
    per_round_ratios,
    ratio_summary,
    share,
    summarise_pair,
)


def test_per_round_ratios_and_median_by_hand() -> None:
    base = [1.0, 2.0, 4.0, 1.0, 2.0]
    model = [1.1, 2.1, 4.8, 1.5, 2.0]
    # ratios 1.1, 1.05, 1.2, 1.5, 1.0 -> sorted 1.0, 1.05, 1.1, 1.2, 1.5: median 1.1
    r = per_round_ratios(model, base)
    np.testing.assert_allclose(r, [1.1, 1.05, 1.2, 1.5, 1.0])
    s = ratio_summary(model, base, n_boot=200)
    assert s['median'] == pytest.approx(1.1)
    assert (s['min'], s['max']) == (pytest.approx(1.0), pytest.approx(1.5))
    assert s['rounds'] == 5 and s['level'] == 0.95
    assert 1.0 <= s['ci_low'] <= s['median'] <= s['ci_high'] <= 1.5
    # the ratio of the two medians (2.0 / 2.0) is not the paired figure
    assert np.median(model) / np.median(base) == 1.0


def test_bootstrap_equals_direct_resampling_loop() -> None:
    sample = np.array([1.02, 1.07, 0.99, 1.11, 1.04, 1.21, 1.00])
    lo, hi = bootstrap_median_interval(sample, n_boot=4000, level=0.9, seed=7)
    rng = np.random.default_rng(7)
    medians = []
    for _ in range(4000):  # one resample at a time, from the same stream
        medians.append(np.median(sample[rng.integers(0, 7, size=7)]))
    ref = np.quantile(medians, [0.05, 0.95])
    assert (lo, hi) == (pytest.approx(ref[0], abs=0), pytest.approx(ref[1], abs=0))
    assert lo < np.median(sample) < hi


def test_bootstrap_converges_to_the_exact_enumeration() -> None:
    """n = 3: all 27 resamples are equally likely; the median is 1 in 7 of them, 2 in 13, 3 in 7,
    so the 2.5 % / 97.5 % quantiles of the exact bootstrap distribution are 1 and 3, and the
    30 % / 70 % quantiles are both 2 (P(median <= 1) = 7 / 27 = 0.26 < 0.3, P(<= 2) = 0.74)."""
    sample = [1.0, 2.0, 3.0]
    medians = [np.median(c) for c in itertools.product(sample, repeat=3)]
    counts = {v: medians.count(v) for v in (1.0, 2.0, 3.0)}
    assert counts == {1.0: 7, 2.0: 13, 3.0: 7}
    assert bootstrap_median_interval(sample, n_boot=20000, seed=1) == (1.0, 3.0)
    lo, hi = bootstrap_median_interval(sample, n_boot=20000, level=0.4, seed=1)
    assert (lo, hi) == (2.0, 2.0)


def test_constant_sample_and_bad_input() -> None:
    assert bootstrap_median_interval([1.05] * 6, n_boot=100) == (1.05, 1.05)
    assert bootstrap_median_interval([2.0], n_boot=10) == (2.0, 2.0)
    with pytest.raises(ValueError, match='equal, non-zero length'):
        per_round_ratios([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match='> 0'):
        per_round_ratios([1.0], [0.0])
    with pytest.raises(ValueError, match='non-empty'):
        bootstrap_median_interval([])
    with pytest.raises(ValueError, match='level'):
        bootstrap_median_interval([1.0], level=1.0)


def test_additive_estimate_and_share_by_hand() -> None:
    # baseline 1.25 s; GDE 10 ms, fusion 40 ms: 1 + 0.05 / 1.25 = 1.04
    est = additive_estimate(1.25, {'GDE': 0.010, 'fusion': 0.040})
    assert est['ratio'] == pytest.approx(1.04)
    assert est['shares'] == {'GDE': pytest.approx(0.008), 'fusion': pytest.approx(0.032)}
    assert additive_estimate(2.0, {})['ratio'] == 1.0
    assert share(3, 12) == 0.25
    with pytest.raises(ValueError, match='base_s'):
        additive_estimate(0.0, {'GDE': 1.0})
    with pytest.raises(ValueError, match='whole'):
        share(1.0, 0.0)


def test_summarise_pair_by_hand() -> None:
    rounds = [{'GDE': 0.01, 'fusion': 0.04}, {'GDE': 0.02, 'fusion': 0.04}, {'GDE': 0.01}]
    raw = dict(
        params=dict(baseline=100, mogde=110, gde=6, gde_pose_head=5, fusion=4),
        latency=dict(
            inference={
                '1': dict(
                    baseline=dict(wall=[1.0, 2.0, 1.0], cpu=[1.0, 2.0, 1.0], stages=[{}] * 3),
                    mogde=dict(wall=[1.08, 2.0, 1.2], cpu=[1.0, 2.2, 1.0], stages=rounds),
                )
            },
            train={
                '1': dict(
                    baseline=dict(wall=[4.0, 4.0], cpu=[4.0, 4.0], stages=[{}] * 2),
                    mogde=dict(wall=[4.6, 4.8], cpu=[4.6, 4.8], stages=rounds[:2]),
                )
            },
        ),
        memory=dict(
            inference=dict(
                baseline=dict(peak_bytes=100, persistent_bytes=50),
                mogde=dict(peak_bytes=105, persistent_bytes=52),
            )
        ),
    )
    out = summarise_pair(raw, n_boot=500)
    assert out['params']['gde_share'] == pytest.approx(6 / 110)
    assert out['params']['mogde_ratio'] == pytest.approx(1.1)
    inf = out['latency']['inference']['1']
    # per-round ratios 1.08, 1.0, 1.2: median 1.08; CPU 1.0, 1.1, 1.0: median 1.0
    assert inf['ratio']['median'] == pytest.approx(1.08)
    assert (inf['ratio']['min'], inf['ratio']['max']) == (pytest.approx(1.0), pytest.approx(1.2))
    assert inf['cpu_ratio']['median'] == pytest.approx(1.0)
    assert inf['baseline_s'] == 1.0 and inf['mogde_s'] == pytest.approx(1.2)
    # stage medians: GDE 0.01, fusion median of (0.04, 0.04, 0 where absent) = 0.04
    assert inf['stages_s']['mogde'] == {'GDE': pytest.approx(0.01), 'fusion': pytest.approx(0.04)}
    assert inf['additive']['ratio'] == pytest.approx(1.05)
    # GDE share per round 0.01 / 1.08, 0.02 / 2.0, 0.01 / 1.2: median 0.01 / 1.08
    assert inf['gde_share'] == pytest.approx(0.01 / 1.08)
    mem = out['memory']['inference']
    assert mem['ratio'] == pytest.approx(1.05)
    assert mem['total_ratio'] == pytest.approx(157 / 150)
    # goal met only when the whole interval is <= 1.10: bootstrap medians of 3 rounds reach the
    # largest ratio (1.2 wall, 1.1 CPU) with probability 7/27 > 2.5 %, so ci_high is 1.2 / 1.1
    assert inf['ratio']['ci_high'] == pytest.approx(1.2)
    assert inf['cpu_ratio']['ci_high'] == pytest.approx(1.1)
    met = dict(latency={'1': False}, cpu_time={'1': True}, memory=True)
    assert out['goal_met']['inference'] == met
    # training: ratios 1.15, 1.2 > 1.10; no additive estimate (hooks see the forward only)
    assert out['latency']['train']['1']['additive'] is None
    assert out['latency']['train']['1']['ratio']['median'] == pytest.approx(1.175)
    # CPU time 1.15, 1.2 as well; no memory measured for training here
    met = dict(latency={'1': False}, cpu_time={'1': False}, memory=None)
    assert out['goal_met']['train'] == met
