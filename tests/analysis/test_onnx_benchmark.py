"""onnxruntime against PyTorch (mogde_plugin.analysis.onnx_benchmark): the summary of a
hand-made report, and one tiny run of the command line whose figures are recomputed here from
the per-round times it reports."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mogde_plugin.analysis.onnx_benchmark import summary_lines
from mogde_plugin.analysis.records import MACHINE_KEYS
from mogde_plugin.utils.data_paths import repo_root

CONFIG = 'projects/SMOKE/configs/mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'


def test_summary_lines_hand_made() -> None:
    report = dict(
        input_shape=[1, 3, 96, 320], threads=2, median_s=dict(pytorch=0.05, onnxruntime=0.02),
        speedup=dict(median=2.5, min=2.0, max=3.0, ci_low=2.2, ci_high=2.8), goal=1.5,
        goal_met=True, max_abs_diff=dict(heatmap=1.5e-6, depth=2e-4),
    )  # fmt: skip
    assert summary_lines(report, 20) == [
        'input (1, 3, 96, 320), 2 threads, 20 rounds interleaved',
        'pytorch eager median 50.0 ms, onnxruntime median 20.0 ms',
        'speed-up of onnxruntime (median of per-round pytorch/onnxruntime): 2.50x (min 2.00, '
        'max 3.00, 95% CI 2.20-2.80); goal >= 1.5x met',
        'largest |onnxruntime - pytorch|: heatmap 1.50e-06, depth 2.00e-04',
    ]


def test_tool_tiny_run(tmp_path) -> None:
    pytest.importorskip('onnx', reason='onnx is not installed (pip install -e .[onnx])')
    pytest.importorskip('onnxruntime', reason='onnxruntime is not installed')
    out = tmp_path / 'onnx.json'
    tool = repo_root() / 'tools' / 'analysis_tools' / 'benchmark_onnx.py'
    args = [CONFIG, '--img-scale', '128', '64', '--rounds', '3', '--warmup', '1']
    args += ['--threads', '1', '--out', str(out)]
    done = subprocess.run(
        [sys.executable, str(tool), *args],
        cwd=repo_root(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report['input_shape'] == [1, 3, 64, 128] and report['threads'] == 1
    times = {k: np.asarray(v) for k, v in report['times_s'].items()}
    assert {k: len(v) for k, v in times.items()} == {'pytorch': 3, 'onnxruntime': 3}
    ratios = times['pytorch'] / times['onnxruntime']
    assert report['speedup']['median'] == pytest.approx(np.median(ratios))
    assert report['speedup']['min'] == pytest.approx(ratios.min())
    assert report['median_s'] == pytest.approx({k: float(np.median(v)) for k, v in times.items()})
    assert report['goal_met'] == (report['speedup']['median'] >= 1.5)
    assert max(report['max_abs_diff'].values()) < 1e-2
    assert tuple(report['machine']) == MACHINE_KEYS
    assert done.stdout.splitlines() == summary_lines(report, 3)
