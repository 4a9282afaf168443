"""onnxruntime against PyTorch (mogde_plugin.analysis.onnx_benchmark): the summary of a
hand-made report, and one tiny run of the command line whose figures are recomputed here from
the per-round times it reports."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mogde_plugin.analysis.onnx_benchmark import goal_verdict, operator_times, summary_lines
from mogde_plugin.analysis.records import MACHINE_KEYS
from mogde_plugin.utils.data_paths import repo_root

CONFIG = 'projects/SMOKE/configs/mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'


def test_summary_lines_hand_made() -> None:
    report = dict(
        input_shape=[1, 3, 96, 320], threads=2, median_s=dict(pytorch=0.05, onnxruntime=0.02),
        speedup=dict(median=2.5, min=2.0, max=3.0, ci_low=2.2, ci_high=2.8), goal=1.5,
        goal_verdict='met', max_abs_diff=dict(heatmap=1.5e-6, depth=2e-4),
        operator_times=[dict(op='Conv', ms=12.34, share=0.8), dict(op='Add', ms=1.0, share=0.05)],
    )  # fmt: skip
    assert summary_lines(report, 20) == [
        'input (1, 3, 96, 320), 2 threads, 20 rounds interleaved',
        'pytorch eager median 50.0 ms, onnxruntime median 20.0 ms',
        'speed-up of onnxruntime (median of per-round pytorch/onnxruntime): 2.50x (min 2.00, '
        'max 3.00, 95% CI 2.20-2.80); goal >= 1.5x: met',
        'largest |onnxruntime - pytorch|: heatmap 1.50e-06, depth 2.00e-04',
        'onnxruntime time per operator type: Conv 12.3 ms (80 %), Add 1.0 ms (5 %)',
    ]


@pytest.mark.parametrize(
    'low, high, verdict',
    [(1.6, 1.9, 'met'), (1.2, 1.45, 'not met'), (1.4, 1.7, 'not shown (interval spans the goal)')],
)
def test_goal_verdict_needs_the_whole_interval(low: float, high: float, verdict: str) -> None:
    assert goal_verdict(dict(median=(low + high) / 2, ci_low=low, ci_high=high)) == verdict


def test_operator_times_of_a_hand_made_trace(tmp_path) -> None:
    trace = [
        dict(cat='Session', name='model_loading_uri', dur=5000),
        dict(cat='Node', name='conv1_kernel_time', dur=3000, args=dict(op_name='Conv')),
        dict(cat='Node', name='conv2_kernel_time', dur=1000, args=dict(op_name='Conv')),
        dict(cat='Node', name='conv1_fence_before', dur=7, args=dict(op_name='Conv')),
        dict(cat='Node', name='add_kernel_time', dur=1000, args=dict(op_name='Add')),
    ]
    path = tmp_path / 'trace.json'
    path.write_text(json.dumps(trace))
    # 2 runs: Conv (3000 + 1000) us / 2 = 2 ms, 80 % of the 5000 us of kernel time
    assert operator_times(str(path), runs=2) == [
        dict(op='Conv', ms=2.0, share=0.8),
        dict(op='Add', ms=0.5, share=0.2),
    ]


def test_tool_tiny_run(tmp_path) -> None:
    pytest.importorskip('onnx', reason='onnx is not installed (pip install -e .[onnx])')
    pytest.importorskip('onnxruntime', reason='onnxruntime is not installed')
    out = tmp_path / 'onnx.json'
    tool = repo_root() / 'tools' / 'analysis_tools' / 'benchmark_onnx.py'
    args = [CONFIG, '--img-scale', '128', '64', '--rounds', '3', '--warmup', '1']
    args += ['--threads', '1', '--profile-ops', '--out', str(out)]
    done = subprocess.run(
        [sys.executable, str(tool), *args],
        cwd=repo_root(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc['command'].startswith('python tools/analysis_tools/benchmark_onnx.py ' + CONFIG)
    (report,) = doc['runs']
    assert report['input_shape'] == [1, 3, 64, 128] and report['threads'] == 1
    times = {k: np.asarray(v) for k, v in report['times_s'].items()}
    assert {k: len(v) for k, v in times.items()} == {'pytorch': 3, 'onnxruntime': 3}
    ratios = times['pytorch'] / times['onnxruntime']
    assert report['speedup']['median'] == pytest.approx(np.median(ratios))
    assert report['speedup']['min'] == pytest.approx(ratios.min())
    assert report['median_s'] == pytest.approx({k: float(np.median(v)) for k, v in times.items()})
    assert report['goal_met'] == (report['speedup']['ci_low'] >= 1.5)
    ops = report['operator_times']
    assert ops[0]['op'] == 'Conv' and 0 < sum(o['share'] for o in ops) <= 1 + 1e-9
    assert max(report['max_abs_diff'].values()) < 1e-2
    assert tuple(report['machine']) == MACHINE_KEYS
    assert done.stdout.splitlines() == [f'{CONFIG}:', *summary_lines(report, 3)]
