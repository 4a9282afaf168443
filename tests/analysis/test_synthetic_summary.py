"""The seeds of the synthetic benchmark summarised (hand-worked: three seeds, one spread)."""

from __future__ import annotations

import math

import pytest

from mogde_plugin.analysis.synthetic_summary import mean_interval, summary_json, summary_rows

#: Student t, 97.5 % quantile, 2 degrees of freedom (a table value)
T_975_2 = 4.302653


def _row(model, sigma, ap05, ap07, err40, matched40, err2040=0.5, matched2040=10):
    return dict(
        model=model,
        sigma=sigma,
        ap={'3D_loose': ap05, '3D_strict': ap07},
        bins={
            '40m+': dict(depth_abs_err_m=err40, depth_num_matched=matched40),
            '20-40m': dict(depth_abs_err_m=err2040, depth_num_matched=matched2040),
        },
    )


def _run(seed, rows, train_sigma=3.0):
    return dict(settings=dict(train_sigma=train_sigma, seed=seed), report=dict(rows=rows))


def test_mean_interval_hand_worked() -> None:
    # 10, 12, 14: mean 12, s = 2, half width t * 2 / sqrt(3)
    got = mean_interval([10.0, 12.0, 14.0])
    half = T_975_2 * 2 / math.sqrt(3)
    assert got == pytest.approx(dict(mean=12.0, ci_low=12 - half, ci_high=12 + half), rel=1e-6)
    assert mean_interval([5.0]) == dict(mean=5.0, ci_low=None, ci_high=None)
    assert mean_interval([1.0, None]) == dict(mean=None, ci_low=None, ci_high=None)
    assert mean_interval([1.0, float('nan')])['mean'] is None


def test_rows_group_seeds_by_arm_and_spread() -> None:
    runs = [
        _run(s, [_row('baseline', 3.0, a, a / 2, e, 4), _row('+MoGDE', 3.0, a + 1, a, e - 0.5, 5)])
        for s, a, e in ((2, 10.0, 2.0), (0, 12.0, 2.5), (1, 14.0, 3.0))
    ]
    rows = summary_rows(runs, 'GUPNet')
    assert [(r['arm'], r['train_sigma'], r['test_sigma']) for r in rows] == [
        ('baseline', 3.0, 3.0),
        ('mogde', 3.0, 3.0),
    ]
    base, mogde = rows
    assert base['seeds'] == [0, 1, 2] and base['core'] == 'GUPNet'
    half = T_975_2 * 2 / math.sqrt(3)
    assert base['ap3d_mod_iou05']['mean'] == pytest.approx(12.0)
    assert base['ap3d_mod_iou05']['ci_high'] == pytest.approx(12 + half, rel=1e-6)
    assert base['ap3d_mod_iou07']['mean'] == pytest.approx(6.0)
    # depth 2.0, 2.5, 3.0 -> mean 2.5, s = 0.5; matched 4 per seed, summed
    assert base['depth_err_40plus']['mean'] == pytest.approx(2.5)
    assert base['depth_err_40plus']['ci_low'] == pytest.approx(2.5 - T_975_2 * 0.5 / math.sqrt(3))
    assert base['depth_err_40plus']['matched'] == 12 and mogde['depth_err_40plus']['matched'] == 15
    assert mogde['depth_err_20_40'] == dict(mean=0.5, ci_low=0.5, ci_high=0.5, matched=30)
    doc = summary_json({'GUPNet': runs}, 'abc')
    assert doc['commit'] == 'abc' and len(doc['rows']) == 2


def test_rows_refuse_repeated_seeds_and_unknown_models() -> None:
    run = _run(0, [_row('baseline', 0.0, 1.0, 1.0, 1.0, 1)])
    with pytest.raises(ValueError, match='seed 0'):
        summary_rows([run, run], 'SMOKE')
    with pytest.raises(ValueError, match="unknown model 'other'"):
        summary_rows([_run(0, [_row('other', 0.0, 1.0, 1.0, 1.0, 1)])], 'SMOKE')


def test_tool_writes_the_summary(tmp_path) -> None:
    import json
    import subprocess
    import sys

    from mogde_plugin.utils.data_paths import repo_root

    run = tmp_path / 'run.json'
    run.write_text(json.dumps(_run(0, [_row('baseline', 0.0, 1.0, 0.5, 2.0, 3)])))
    out = tmp_path / 'summary.json'
    tool = repo_root() / 'tools' / 'analysis_tools' / 'synthetic_summary.py'
    done = subprocess.run(
        [sys.executable, str(tool), '--runs', f'SMOKE={run}', '--out', str(out)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    (row,) = json.loads(out.read_text())['rows']
    assert (row['core'], row['arm'], row['seeds']) == ('SMOKE', 'baseline', [0])
    assert row['depth_err_40plus'] == dict(mean=2.0, ci_low=None, ci_high=None, matched=3)
    bad = subprocess.run(
        [sys.executable, str(tool), '--runs', str(run), '--out', str(out)],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and 'expected CORE=RUN.json' in bad.stderr
