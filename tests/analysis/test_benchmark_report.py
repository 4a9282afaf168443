"""The benchmark report (mogde_plugin.analysis.benchmark_report) of a hand-written result:
every figure below is put in by hand and its rendering written out here."""

from __future__ import annotations

import json
import subprocess
import sys

from mogde_plugin.analysis.benchmark_report import markdown, plain, resummarise
from mogde_plugin.utils.data_paths import repo_root

MIB = 2**20


def _result() -> dict:
    ratio = dict(median=1.05, min=1.0, max=1.2, level=0.95, ci_low=1.02, ci_high=1.08, rounds=7)
    latency = dict(
        baseline_s=0.5,
        mogde_s=0.525,
        ratio=ratio,
        cpu_ratio=dict(median=1.04),
        stages_s=dict(
            baseline={'backbone': 0.3, 'head': 0.1},
            mogde={'backbone': 0.3, 'GDE': 0.01, 'fusion': 0.015, 'head': 0.1},
        ),
        gde_share=0.019,
        additive=dict(ratio=1.05, shares=dict(GDE=0.02, fusion=0.03)),
    )
    summary = dict(
        latency={'inference': {'1': latency}},
        memory={
            'inference': dict(
                ratio=1.0, mogde_bytes=3 * MIB, baseline_bytes=3 * MIB, total_ratio=1.01
            )
        },  # fmt: skip
        params=dict(
            baseline=1000,
            mogde=1100,
            gde=60,
            gde_share=60 / 1100,
            gde_pose_head=50,
            fusion=40,
            fusion_share=40 / 1100,
            mogde_ratio=1.1,
        ),  # fmt: skip
        goal_met={'inference': dict(latency={'1': True}, cpu_time={'1': True}, memory=True)},
    )
    raw = dict(
        configs=['projects/X/configs/base_cfg.py', 'projects/X/configs/mogde_cfg.py'],
        frame='000008',
        image_shape=[3, 384, 1280],
        use_dcn=False,
    )
    meta = dict(
        command='python tools/analysis_tools/benchmark.py', date='2026-01-01 10:00 UTC',
        run_minutes=3.0, cpu_count=2, cpu_model='Some CPU', loadavg_start='1.00 1.00 1.00',
        loadavg_end='2.00 2.00 2.00', torch='2.x', mmcv='2.1', mmdet3d='1.4', python='3.11',
    )  # fmt: skip
    return dict(meta=meta, pairs=[dict(raw=raw, summary=summary)])


def test_plain_headline_hand_worked() -> None:
    lines = plain(_result()).splitlines()
    assert lines[0] == 'base_cfg vs mogde_cfg:'
    assert lines[1] == (
        '- inference latency, 1 thread(s): 1.050 [1.00-1.20], 95 % CI 1.020-1.080 (median of 7 '
        'per-round ratios [min-max], bootstrap interval of the median; CPU time 1.040); '
        'additive estimate 1.050 (GDE 2.0 % + fusion 3.0 % of the baseline).'
    )
    assert lines[2] == (
        '- inference peak memory: 1.000 (3.0 / 3.0 MiB of tensors beyond the weights; with '
        'them 1.010).'
    )
    assert lines[3] == (
        '- whole GDE (pose head + ground depth map): 1.9 % at 1 thread(s) of the +MoGDE '
        'inference time; 60 parameters = 5.5 % of the detector (50 in the pose head).'
    )
    assert lines[4] == '- parameters: baseline 1,000, +MoGDE 1,100 (1.100 x; fusion 40 = 3.6 %).'
    assert lines[5] == (
        '- goal <= 1.1 (median per-round ratio; peak memory): inference: wall time met at 1 '
        'thr., CPU time met at 1 thr., peak memory met.'
    )


def test_markdown_tables_hand_worked() -> None:
    text = markdown(_result())
    assert text.startswith('# Benchmarks: baseline vs +MoGDE\n')
    assert 'Written by `python tools/analysis_tools/benchmark.py` on 2026-01-01 10:00 UTC' in text
    assert '2-core CPU shared with other jobs (Some CPU; load average 1.00 1.00 1.00' in text
    assert '| inference | 1 | 0.500 | 0.525 | 1.050 | 1.000-1.200 | 1.020-1.080 | 1.040 |' in text
    # stages in pipeline order, '-' where the baseline has none, then the whole call in ms
    lines = text.splitlines()
    first = lines.index('| backbone | 300.0 | 300.0 |')
    assert lines[first : first + 5] == [
        '| backbone | 300.0 | 300.0 |',
        '| GDE | - | 10.0 |',
        '| fusion | - | 15.0 |',
        '| head | 100.0 | 100.0 |',
        '| **whole call** | 500.0 | 525.0 |',
    ]


def test_tool_renders_a_json_file_again(tmp_path) -> None:
    """``--render``: the figures of a ``--json`` file made again from its raw measurements."""
    raw = dict(
        configs=['a/base_cfg.py', 'a/mogde_cfg.py'], frame='000008', image_shape=[3, 96, 320],
        use_dcn=False,
        params=dict(baseline=100, mogde=110, gde=6, gde_pose_head=5, fusion=4),
        latency={'inference': {'1': {
            'baseline': dict(wall=[1.0, 1.0, 1.0], cpu=[1.0, 1.0, 1.0], stages=[{}, {}, {}]),
            'mogde': dict(wall=[1.1, 1.2, 1.3], cpu=[1.1, 1.2, 1.3],
                          stages=[{'GDE': 0.1}, {'GDE': 0.1}, {'GDE': 0.1}]),
        }}},
        memory={'inference': dict(baseline=dict(peak_bytes=100, persistent_bytes=10),
                                  mogde=dict(peak_bytes=110, persistent_bytes=11))},
    )  # fmt: skip
    result = dict(_result(), pairs=[dict(raw=raw, summary={})])
    src, out = tmp_path / 'in.json', tmp_path / 'out.json'
    src.write_text(json.dumps(result))
    tool = repo_root() / 'tools' / 'analysis_tools' / 'benchmark.py'
    args = ['--render', str(src), '--boot', '200', '--json', str(out)]
    done = subprocess.run([sys.executable, str(tool), *args], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    again = json.loads(out.read_text())
    ratio = again['pairs'][0]['summary']['latency']['inference']['1']['ratio']
    assert ratio['median'] == 1.2 and ratio['min'] == 1.1 and ratio['max'] == 1.3  # 1.1 1.2 1.3
    assert again == json.loads(json.dumps(resummarise(result, 200)))
    assert done.stdout == plain(again) + '\n'
