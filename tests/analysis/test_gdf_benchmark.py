"""The GDF benchmark's measuring and report (mogde_plugin.analysis.gdf_benchmark): the ground
map against its closed form, window against dense attention on a tiny grid, a hand-made report."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mogde_plugin.analysis.gdf_benchmark import ground_input, markdown, run_options, run_scaling
from mogde_plugin.utils.data_paths import repo_root


def test_ground_input_closed_form() -> None:
    """Nominal pose, height 1.65 m, baseline 0.54 m: e = B (v - c_y) / (f_y EL) at the cell
    centre v = 4 i + 1.5 of the 1280 x 384 input, K of KITTI frame 000000 scaled by
    384 / 375 (half-pixel convention: c' = s (c + 0.5) - 0.5), 0 above the horizon."""
    e = ground_input((12, 40)).numpy()
    assert e.shape == (1, 1, 12, 40)
    s = 384 / 375
    fy, cy = 721.5377 * s, s * (172.854 + 0.5) - 0.5
    v = 4 * np.arange(12) + 1.5
    want = np.maximum(0.54 * (v - cy) / (fy * 1.65), 0.0)
    np.testing.assert_allclose(e[0, 0], np.repeat(want[:, None], 40, axis=1), atol=1e-6)


def test_scaling_window_equals_dense_on_a_small_grid() -> None:
    (row,) = run_scaling([(9, 10)], rounds=1, dense_limit_gb=1.0)
    assert (row['h'], row['w'], row['tokens']) == (9, 10, 90)
    assert row['max_abs_diff'] < 1e-5
    assert row['window_ms'] > 0 and row['dense_ms'] > 0 and row['window_peak_bytes'] > 0
    # N = 90: two float (2, N, N) plus an int32 and a bool N x N, 2 * 4 * 2 + 5 bytes each
    assert row['dense_est_gb'] == pytest.approx(90 * 90 * 21 / 1e9)
    (skipped,) = run_scaling([(9, 10)], rounds=1, dense_limit_gb=0.0)
    assert 'dense_ms' not in skipped and 'max_abs_diff' not in skipped


def test_options_on_small_features() -> None:
    options = [('conv', 'MoGDEConvFusion', {}), ('gaf', 'MoGDEGroundAwareFusion', {})]
    rows = run_options(1, options, feat_shape=(1, 8, 12, 16))
    assert [r['name'] for r in rows] == ['conv', 'gaf']
    for r in rows:
        assert r['params'] > 0 and r['inference_ms'] > 0 and r['train_ms'] > 0
        assert r['train_peak_bytes'] > 0


def test_markdown_hand_made_rows() -> None:
    result = dict(
        meta=dict(
            command='python tools/analysis_tools/benchmark_gdf.py',
            torch='2.x',
            cpu_count=2,
            threads=1,
            rounds=3,
        ),  # fmt: skip
        scaling=[
            dict(h=2, w=4, tokens=8, dense_est_gb=0.5, window_ms=1.0, window_peak_bytes=2**20),
            dict(
                h=4,
                w=4,
                tokens=16,
                dense_est_gb=0.25,
                window_ms=2.0,
                window_peak_bytes=2**21,
                dense_ms=8.0,
                dense_peak_bytes=2**22,
                max_abs_diff=1.5e-7,
            ),  # fmt: skip
        ],
        options=[
            dict(
                name='conv fusion',
                type='MoGDEConvFusion',
                kwargs={},
                params=12345,
                inference_ms=3.25,
                train_ms=9.5,
                inference_peak_bytes=2**20,
                train_peak_bytes=3 * 2**20,
            ),  # fmt: skip
        ],
    )
    lines = markdown(result).splitlines()
    assert lines[2].startswith('Written by `python tools/analysis_tools/benchmark_gdf.py`: torch')
    assert '| 2 x 4 | 8 | 1.0 | 125.00 | 1.0 | 131072 | skipped | - | 0.50 | - |' in lines
    assert '| 4 x 4 | 16 | 2.0 | 125.00 | 2.0 | 131072 | 8.0 | 4.0 | 0.25 | 1.5e-07 |' in lines
    assert '| conv fusion | `MoGDEConvFusion` - | 12,345 | 3.2 | 9.5 | 1.0 | 3.0 |' in lines


def test_tool_rejects_an_unknown_section() -> None:
    tool = repo_root() / 'tools' / 'analysis_tools' / 'benchmark_gdf.py'
    done = subprocess.run(
        [sys.executable, str(tool), '--sections', 'speed'], capture_output=True, text=True
    )
    assert done.returncode == 1 and "--sections takes scaling, options; got 'speed'" in done.stderr
