"""The GPU check (``mogde_plugin.analysis.gpu_check*``, ``tools/misc/gpu_check.sh``) on CPU.

Without CUDA the check must refuse in one line and write nothing; every piece that needs no
GPU runs here on tiny inputs: the noise generator, the comparison of two evaluations (the
package's CPU evaluation against itself run through the device switch on the CPU, on the
embedded labels), the device switch reaching the overlaps, the autocast step, the speed
figures, the loss check and the report writer. References: counts and values worked out by
hand, the config naming rule written out here, and mmengine / torch behaviour (autocast
output dtypes, meta tensors) rather than the code's own output.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from mogde_plugin.analysis.benchmark import Step
from mogde_plugin.analysis.gpu_check import (
    DEFAULT_REPORT,
    CheckSettings,
    build_report,
    parse_args,
    report_markdown,
    write_report,
)
from mogde_plugin.analysis.gpu_check_base import cuda_problem
from mogde_plugin.analysis.gpu_check_metric import (
    AP_TOLERANCE,
    NoiseCase,
    ap_differences,
    difference_table,
    drop_boxes,
    embedded_ground_truth,
    metric_check,
    metric_group,
    noisy_predictions,
    package_evaluator,
)
from mogde_plugin.analysis.gpu_check_speed import (
    CORES,
    config_pairs,
    device_step,
    speed_summary,
    speed_table,
)
from mogde_plugin.analysis.gpu_check_training import loss_falls
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
SCRIPT = REPO / 'tools' / 'misc' / 'gpu_check.sh'
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason='CUDA is available here')


def anno(n: int, names: list[str] | None = None) -> dict:
    """An image's annotation dict of ``n`` objects whose fields encode the object's index."""
    idx = np.arange(n, dtype=np.float64)
    return dict(
        name=np.array(names if names is not None else ['Car'] * n),
        truncated=np.zeros(n),
        occluded=np.zeros(n, dtype=np.int64),
        alpha=idx / 10,
        bbox=np.stack([idx, idx + 1, idx + 2, idx + 3], axis=1).reshape(n, 4),
        dimensions=np.tile([4.0, 1.5, 1.8], (n, 1)),
        location=np.stack([idx, np.full(n, 1.6), 10 + idx], axis=1).reshape(n, 3),
        rotation_y=idx / 100,
        score=np.zeros(n),
    )


@pytest.fixture(scope='module')
def embedded_gt() -> list[dict]:
    return embedded_ground_truth()


# ------------------------------------------------------------------------- without CUDA


@no_cuda
def test_the_script_refuses_without_cuda_in_one_line_and_writes_nothing() -> None:
    report = REPO / DEFAULT_REPORT
    before = report.stat().st_mtime_ns if report.exists() else None
    env = dict(os.environ, PYTHONWARNINGS='ignore')
    done = subprocess.run(['bash', str(SCRIPT)], capture_output=True, text=True, env=env)
    assert done.returncode != 0
    lines = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert 'CUDA is not available' in lines[0]
    after = report.stat().st_mtime_ns if report.exists() else None
    assert after == before
    assert not list(report.parent.glob('.gpu_check*.tmp'))


def test_parse_args_quick_and_out() -> None:
    full = parse_args([])
    assert full.out == REPO / 'docs' / 'reports' / 'gpu_check.json'
    assert (full.rounds, full.warmup, full.train_iters) == (30, 5, 100)
    quick = parse_args(['--quick', '--out', 'elsewhere/r.json', '--device', 'cuda:1'])
    assert (quick.rounds, quick.warmup, quick.train_iters) == (10, 3, 50)
    assert quick.out == REPO / 'elsewhere' / 'r.json' and quick.device == 'cuda:1'


def test_cuda_problem_names_the_device() -> None:
    assert 'not a CUDA device' in cuda_problem('cpu')
    assert 'not a torch device' in cuda_problem('gpu7')
    if not torch.cuda.is_available():
        assert 'CUDA is not available' in cuda_problem('cuda')
    else:
        assert cuda_problem('cuda') is None
        assert 'device(s) only' in cuda_problem(f'cuda:{torch.cuda.device_count()}')


# ------------------------------------------------------------------------- the noise


def test_drop_boxes_removes_the_rounded_share_and_keeps_rows_in_order() -> None:
    dets = [anno(4), anno(0), anno(6)]
    out = drop_boxes(dets, 0.25, seed=3)  # round(0.25 * 10) = 2 (banker's: 2.5 -> 2)
    assert sum(len(d['name']) for d in out) == 8
    for det, kept in zip(dets, out):
        # every kept row is a row of the input, in the input's order
        rows = [int(x) for x in kept['location'][:, 0]]
        assert rows == sorted(rows)
        for key in ('bbox', 'dimensions', 'location', 'rotation_y', 'alpha', 'name'):
            np.testing.assert_array_equal(kept[key], np.asarray(det[key])[rows])
    again = drop_boxes(dets, 0.25, seed=3)
    assert all(np.array_equal(a['location'], b['location']) for a, b in zip(out, again))
    assert sum(len(d['name']) for d in drop_boxes(dets, 0.3, seed=0)) == 7
    assert [len(d['name']) for d in drop_boxes(dets, 0.0, seed=0)] == [4, 0, 6]
    assert [len(d['name']) for d in drop_boxes(dets, 1.0, seed=0)] == [0, 0, 0]
    with pytest.raises(ValueError, match='drop fraction'):
        drop_boxes(dets, 1.5, seed=0)


def test_noisy_predictions_jitter_scores_and_drop() -> None:
    gt = [anno(50) for _ in range(40)] + [anno(2, ['DontCare', 'Car'])]
    exact = noisy_predictions(gt, NoiseCase('exact'))
    assert sum(len(d['name']) for d in exact) == 2001  # every label but the DontCare
    np.testing.assert_array_equal(exact[0]['location'], gt[0]['location'])
    scores = np.concatenate([d['score'] for d in exact])
    assert len(np.unique(scores)) == scores.size and 0 < scores.min() and scores.max() < 1

    case = NoiseCase('noisy', seed=5, loc=0.1, dim=0.05, rot=0.02, bbox=2.0, drop=0.5)
    dets = noisy_predictions(gt, case)
    assert sum(len(d['name']) for d in dets) == 2001 - round(0.5 * 2001)
    # the object index is kept in z - 10 up to the jitter: match each kept box to its label
    diffs = {'location': [], 'rotation_y': []}
    for det, g in zip(dets[:40], gt[:40]):
        rows = np.rint(det['location'][:, 2] - 10).astype(int)
        diffs['location'].append(det['location'] - g['location'][rows])
        diffs['rotation_y'].append(det['rotation_y'] - g['rotation_y'][rows])
    loc, rot = np.concatenate(diffs['location']), np.concatenate(diffs['rotation_y'])
    # ~1000 kept boxes: the sample standard deviations are within 10 % of sigma
    assert loc.std() == pytest.approx(0.1, rel=0.1)
    assert rot.std() == pytest.approx(0.02, rel=0.1)


# ------------------------------------------------------------------------- the comparison


def test_metric_group_drops_prefix_difficulty_and_level() -> None:
    assert metric_group('KITTI/Car_3D_AP40_moderate_strict') == 'Car_3D_AP40'
    assert metric_group('KITTI/Pedestrian_BEV_AP11_hard_loose') == 'Pedestrian_BEV_AP11'
    assert metric_group('KITTI/Overall_2D_AP40_easy') == 'Overall_2D_AP40'
    assert metric_group('something_else') == 'something_else'


def test_ap_differences_take_the_largest_over_cases() -> None:
    k1, k2, k3 = 'KITTI/Car_3D_AP40_easy_strict', 'KITTI/Car_3D_AP40_hard_loose', 'KITTI/x'
    results = {
        'a': {'package_cpu': {k1: 50.0, k2: 10.0}, 'other': {k1: 50.004, k2: 10.0}},
        'b': {'package_cpu': {k1: 20.0, k2: 30.0}, 'other': {k1: 19.998, k2: 30.02, k3: 1.0}},
    }
    d = ap_differences(results)
    assert d['per_key']['other'] == {k1: pytest.approx(0.004), k2: pytest.approx(0.02)}
    assert d['largest']['other'] == pytest.approx(0.02)
    assert d['key_mismatch'] == {'other': [k3]}
    table = difference_table(d['per_key']).splitlines()
    assert table[0] == '| metric | max abs diff other - package_cpu |'
    assert table[2:] == ['| Car_3D_AP40 | 0.0200 |']  # one group: max of 0.004 and 0.02


def fixed_evaluator(ap: dict[str, float]):
    def evaluate(gt_annos, dt_annos):
        return dict(ap)

    return evaluate


def test_metric_check_fails_beyond_the_tolerance_and_records_errors() -> None:
    key = 'KITTI/Car_3D_AP40_moderate_strict'
    gt = [anno(3)]
    cases = [NoiseCase('exact')]

    def broken(gt_annos, dt_annos):
        raise RuntimeError('no kernel')

    close = metric_check(
        gt,
        {
            'package_cpu': fixed_evaluator({key: 40.0}),
            'near': fixed_evaluator({key: 40.0 + AP_TOLERANCE / 2}),
        },
        cases,
    )
    assert close['ok'] and close['failures'] == []
    far = metric_check(
        gt,
        {
            'package_cpu': fixed_evaluator({key: 40.0}),
            'far': fixed_evaluator({key: 40.0 + 2 * AP_TOLERANCE}),
            'broken': broken,
        },
        cases,
    )
    assert not far['ok']
    assert far['errors'] == {'exact / broken': 'RuntimeError: no kernel'}
    assert len(far['failures']) == 2
    assert any('far differs' in f and key in f for f in far['failures'])
    assert far['cases'][0]['detections'] == {'Car': 3, 'Pedestrian': 0, 'Cyclist': 0}


def test_package_evaluation_agrees_with_itself_through_the_device_switch(embedded_gt) -> None:
    """(a) against (b) run on the CPU, on the embedded labels and their noisy copies."""
    result = metric_check(
        embedded_gt,
        {'package_cpu': package_evaluator('cpu'), 'switched': package_evaluator('cpu')},
    )
    assert result['ok'], result['failures']
    assert result['num_images'] == 6
    assert result['largest'] == {'switched': 0.0}
    exact = result['results']['ground truth']['package_cpu']
    noisy = result['results']['very noisy']['package_cpu']
    # the labels fed back are found: positive AP; the noisiest copy scores lower somewhere
    assert exact['KITTI/Car_3D_AP40_moderate_strict'] > 0
    assert any(noisy[k] < exact[k] for k in exact)


def test_the_device_switch_reaches_the_rotated_overlaps(embedded_gt) -> None:
    """On a meta device the overlaps' tensors hold no data: the evaluation cannot finish."""
    dets = noisy_predictions(embedded_gt, NoiseCase('exact'))
    with pytest.raises((NotImplementedError, RuntimeError)):
        package_evaluator('meta')(embedded_gt, dets)


# ------------------------------------------------------------------------- speed


def test_config_pairs_follow_the_naming_rule() -> None:
    pairs = config_pairs()
    assert {label.split(':')[0] for label in pairs} == set(CORES)
    for label, (base, mogde) in pairs.items():
        core = label.split(':')[0]
        assert label == core or label == f'{core}:{base.stem}'
        assert base.parent == REPO / 'projects' / core / 'configs'
        assert base.name.startswith(core.lower() + '_')
        assert base.name.endswith('_kitti-mono3d.py')
        assert mogde == base.parent / ('mogde-' + base.name)
        assert base.is_file() and mogde.is_file()
    with pytest.raises(FileNotFoundError, match='NoSuchCore'):
        config_pairs(['NoSuchCore'])


def test_device_step_runs_under_autocast() -> None:
    torch.manual_seed(0)
    layer = nn.Linear(4, 3)
    x = torch.randn(2, 4)
    step = Step(prepare=lambda: x, run=lambda data: layer(data))
    assert device_step(step, 'cpu', torch.float32).run(step.prepare()).dtype == torch.float32
    low = device_step(step, 'cpu', torch.bfloat16).run(step.prepare())
    assert low.dtype == torch.bfloat16  # a linear layer under CPU autocast runs in bf16
    torch.testing.assert_close(low.float(), layer(x), atol=0.05, rtol=0.05)


def test_speed_summary_by_hand() -> None:
    base = [0.020, 0.025, 0.020]
    mogde = [0.021, 0.030, 0.022]  # per-round ratios 1.05, 1.2, 1.1
    s = speed_summary(base, mogde)
    assert s['baseline_fps'] == pytest.approx(50.0)
    assert s['mogde_fps'] == pytest.approx(1 / 0.022)
    assert s['baseline_ms'] == pytest.approx(20.0)
    assert s['ratio']['median'] == pytest.approx(1.1)
    assert s['ratio']['min'] == pytest.approx(1.05) and s['ratio']['max'] == pytest.approx(1.2)
    assert s['ratio']['rounds'] == 3


def test_speed_table_rows() -> None:
    ratio = dict(median=1.04, min=1.0, max=1.2, ci_low=1.01, ci_high=1.08)
    speed = dict(
        cores=dict(
            SMOKE=dict(
                image_shape=[3, 384, 1280],
                dtypes=dict(
                    fp32=dict(baseline_fps=50.0, mogde_fps=48.08, ratio=ratio),
                    fp16=dict(error='RuntimeError: half'),
                ),
            ),
            GUPNet=dict(error='FileNotFoundError: x'),
        )
    )
    lines = speed_table(speed).splitlines()
    assert lines[2:] == [
        '| SMOKE | 1280 x 384 | fp32 | 50.0 | 48.1 | 1.040 [1.00-1.20], 1.010-1.080 |',
        '| SMOKE | 1280 x 384 | fp16 | failed | failed | RuntimeError: half |',
        '| GUPNet | - | - | failed | failed | FileNotFoundError: x |',
    ]


# ------------------------------------------------------------------------- training


def test_loss_falls_on_hand_made_lists() -> None:
    falling = [10.0 - 0.1 * i for i in range(60)]  # first 10: mean 9.55, last 10: 4.55
    r = loss_falls(falling)
    assert r['window'] == 10 and r['iters'] == 60
    assert r['first_mean'] == pytest.approx(9.55) and r['last_mean'] == pytest.approx(4.55)
    assert r['falls']
    assert not loss_falls(falling[::-1])['falls']
    assert not loss_falls([1.0] * 60)['falls']  # flat is not falling
    short = loss_falls([3.0, 2.0, 4.0, 1.0, 0.5, 0.2, 0.1, 0.1, 0.1, 0.1])  # 10 // 5 = 2 each
    assert short['window'] == 2
    assert short['first_mean'] == pytest.approx(2.5) and short['last_mean'] == pytest.approx(0.1)
    assert not loss_falls([5.0] * 20 + [float('nan')] * 10)['falls']
    assert loss_falls([])['falls'] is False


# ------------------------------------------------------------------------- the report


def small_report(ok: bool = True) -> dict:
    checks = {
        'metric': dict(
            num_images=1,
            cases=[dict(name='exact', detections={'Car': 3})],
            table='| metric | x |\n|---|---|\n| Car_3D_AP40 | 0.0000 |',
            tolerance=AP_TOLERANCE,
            failures=[] if ok else ['metric: x differs'],
            ok=ok,
        ),
        'training': dict(
            config='projects/x.py',
            frames=['000008'],
            iters=30,
            batch_size=2,
            img_scale=[320, 96],
            seconds=12.0,
            window=6,
            first_mean=5.0,
            last_mean=2.0,
            falls=True,
            failures=[],
            ok=True,
        ),
    }
    machine = dict(git_commit='abc123', date='2027-01-01 00:00 UTC', gpu=dict(gpu_name='G1'))
    settings = CheckSettings(out=None)
    return build_report(settings, 'python -m x --quick', machine, checks, 1.5)


def test_build_report_collects_failures() -> None:
    assert small_report()['ok'] and small_report()['failures'] == []
    bad = small_report(ok=False)
    assert not bad['ok'] and bad['failures'] == ['metric: x differs']


def test_report_markdown_sections() -> None:
    md = report_markdown(small_report(ok=False))
    assert md.startswith('# GPU check\n')
    assert '| command | `python -m x --quick` |' in md
    assert '| commit | abc123 |' in md
    assert '| Car_3D_AP40 | 0.0000 |' in md
    assert 'first 6 iterations 5.000, of the last 6 2.000: falls' in md
    assert md.rstrip().endswith('- metric: x differs')
    broken = small_report()
    broken['checks']['speed'] = dict(error='OSError: gone', failures=['speed: gone'], ok=False)
    md = report_markdown(broken)
    assert (
        '## Speed: +MoGDE against its baseline, inference, batch 1\n\nFailed: OSError: gone' in md
    )


def test_write_report_writes_both_files_and_no_temporaries(tmp_path: Path) -> None:
    report = small_report()
    json_path, md_path = write_report(report, tmp_path / 'sub' / 'gpu_check.json')
    assert md_path == tmp_path / 'sub' / 'gpu_check.md'
    assert json.loads(json_path.read_text()) == report
    assert md_path.read_text() == report_markdown(report)
    assert sorted(p.name for p in json_path.parent.iterdir()) == ['gpu_check.json', 'gpu_check.md']


def test_write_report_leaves_nothing_when_rendering_fails(tmp_path: Path) -> None:
    report = small_report()
    del report['checks']['training']['first_mean']  # the markdown cannot be rendered
    with pytest.raises(KeyError):
        write_report(report, tmp_path / 'gpu_check.json')
    assert list(tmp_path.iterdir()) == []
