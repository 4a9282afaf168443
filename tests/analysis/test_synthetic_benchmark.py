"""The synthetic-KITTI benchmark's figures, tables and settings checks
(mogde_plugin.analysis.synthetic_benchmark), its configs, its run's settings, folders and
configs (mogde_plugin.analysis.synthetic_run) and the command line's errors.

Metric dicts are written by hand in the key layout of ``MoGDEDistanceKittiMetric``'s docstring
(with the ``Kitti metric/`` prefix ``Runner.test()`` adds), with decoy keys beside the figures
the report must pick; every expected value is worked out by hand.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from data_helpers import EMBEDDED
from mmengine.config import Config

from mogde_plugin.analysis import synthetic_run as run
from mogde_plugin.analysis.config_variants import set_max_iters
from mogde_plugin.analysis.synthetic_benchmark import (
    benchmark_report,
    benchmark_row,
    distance_bins,
    figure_drops,
    metric_value,
    report_json,
    report_markdown,
    synthetic_meta_mismatches,
)
from mogde_plugin.analysis.synthetic_workers import REUSE_KEY_FILE, reusable_checkpoint, reuse_key
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
CONFIGS = REPO / 'projects' / 'SMOKE' / 'configs'
BASE = CONFIGS / 'smoke_r18-w32_dlaneck-nodcn_gn-all_1xb4-2000i_synthetic-kitti.py'
KITTI_MINI_CPU = CONFIGS / 'smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
MOGDE = CONFIGS / 'mogde-smoke_r18-w32_dlaneck-nodcn_gn-all_1xb4-2000i_synthetic-kitti.py'
TOOL = REPO / 'tools' / 'analysis_tools' / 'synthetic_benchmark.py'
P = 'Kitti metric/pred_instances_3d'
NAN = float('nan')


def metrics(
    ap: tuple[float, float, float, float],
    bins: dict[str, tuple[float, int, float, int, int]],
    all_depths: tuple[float, int, int],
    pose: tuple[float, float, int] | None = None,
) -> dict[str, float]:
    """A ``Runner.test()`` result: ``ap`` = Car 3D / BEV moderate strict, 3D / BEV moderate
    loose; per bin (3D AP40 mod strict, num_gt mod, depth err, matched, depth num_gt)."""
    out = {
        f'{P}/KITTI/Car_3D_AP40_moderate_strict': ap[0],
        f'{P}/KITTI/Car_BEV_AP40_moderate_strict': ap[1],
        f'{P}/KITTI/Car_3D_AP40_moderate_loose': ap[2],
        f'{P}/KITTI/Car_BEV_AP40_moderate_loose': ap[3],
        # decoys: other difficulties, kinds, classes and point counts
        f'{P}/KITTI/Car_3D_AP40_easy_strict': -1.0,
        f'{P}/KITTI/Car_2D_AP40_moderate_strict': -2.0,
        f'{P}/KITTI/Car_3D_AP11_moderate_strict': -3.0,
        f'{P}/KITTI/Pedestrian_3D_AP40_moderate_strict': -4.0,
        'Kitti metric/pred_instances/KITTI/Car_2D_AP40_moderate_strict': -5.0,
    }
    for name, (ap3d, num_gt, err, matched, depth_gt) in bins.items():
        head = f'{P}/Distance/{name}/Car_'
        out[head + '3D_AP40_moderate_strict'] = ap3d
        out[head + '3D_AP40_moderate_loose'] = -6.0
        out[head + 'BEV_AP40_moderate_strict'] = -7.0
        out[head + 'num_gt_moderate'] = float(num_gt)
        out[head + 'num_gt_easy'] = -8.0
        out[head + 'depth_abs_err_m'] = err
        out[head + 'depth_rel_err'] = -9.0
        out[head + 'depth_num_matched'] = float(matched)
        out[head + 'depth_num_gt'] = float(depth_gt)
    head = f'{P}/Distance/all/Car_'
    out[head + 'depth_abs_err_m'] = all_depths[0]
    out[head + 'depth_rel_err'] = -10.0
    out[head + 'depth_num_matched'] = float(all_depths[1])
    out[head + 'depth_num_gt'] = float(all_depths[2])
    if pose is not None:
        out['Kitti metric/pose/pitch_abs_err_deg'] = pose[0]
        out['Kitti metric/pose/roll_abs_err_deg'] = pose[1]
        out['Kitti metric/pose/num_images'] = float(pose[2])
    return out


# Two models at sigma 0 and 2. The 40m+ bin has no counted cars (NaN AP and error); the
# baseline's 20-40 m cars at sigma 2 are counted but none is matched (NaN error).
BASE_0 = metrics(
    (20.0, 30.0, 40.0, 50.0),
    {'0-20m': (35.0, 10, 0.5, 8, 10), '20-40m': (10.0, 5, 2.0, 3, 5), '40m+': (NAN, 0, NAN, 0, 0)},
    (0.875, 11, 15),
)
BASE_2 = metrics(
    (12.5, 20.0, 30.0, 45.0),
    {'0-20m': (25.0, 10, 1.25, 6, 10), '20-40m': (0.0, 5, NAN, 0, 5), '40m+': (NAN, 0, NAN, 0, 0)},
    (1.25, 6, 15),
)
MOGDE_0 = metrics(
    (22.0, 33.0, 44.0, 55.0),
    {'0-20m': (36.0, 10, 0.4, 9, 10), '20-40m': (12.0, 5, 1.5, 4, 5), '40m+': (NAN, 0, NAN, 0, 0)},
    (0.62, 13, 15),
    pose=(0.2, 0.1, 4),
)
MOGDE_2 = metrics(
    (21.0, 31.5, 43.0, 54.0),
    {'0-20m': (34.0, 10, 0.5, 9, 10), '20-40m': (11.0, 5, 1.75, 4, 5), '40m+': (NAN, 0, NAN, 0, 0)},
    (0.8, 13, 15),
    pose=(0.35, 0.15, 4),
)
RESULTS = {'baseline': {0.0: BASE_0, 2.0: BASE_2}, '+MoGDE': {0.0: MOGDE_0, 2.0: MOGDE_2}}


# --------------------------------------------------------------------------- figures


def test_metric_value_by_full_key_or_end() -> None:
    assert metric_value(BASE_0, 'pred_instances_3d/KITTI/Car_BEV_AP40_moderate_loose') == 50.0
    assert metric_value(BASE_0, f'{P}/KITTI/Car_3D_AP40_moderate_strict') == 20.0
    assert metric_value(BASE_0, 'Car_BEV_AP40_moderate_loose') == 50.0
    with pytest.raises(KeyError, match='no key'):  # an end must start after a '/'
        metric_value(BASE_0, 'BEV_AP40_moderate_loose')
    with pytest.raises(KeyError, match='Car_3D_AP40_hard_strict.*no key'):
        metric_value(BASE_0, 'pred_instances_3d/KITTI/Car_3D_AP40_hard_strict')
    # 'KITTI/Car_2D_AP40_moderate_strict' ends both pred_instances and pred_instances_3d keys
    with pytest.raises(KeyError, match='2 keys'):
        metric_value(BASE_0, 'KITTI/Car_2D_AP40_moderate_strict')


def test_distance_bins_in_metric_order() -> None:
    assert distance_bins(BASE_0) == ['0-20m', '20-40m', '40m+']
    no_bins = {k: v for k, v in BASE_0.items() if '/Distance/' not in k}
    with pytest.raises(KeyError, match='Distance/<bin>/Car_depth_abs_err_m'):
        distance_bins(no_bins)


def test_row_picks_the_figures() -> None:
    row = benchmark_row(MOGDE_2, '+MoGDE', 2)
    assert row['model'] == '+MoGDE' and row['sigma'] == 2.0
    assert row['ap'] == {'3D_strict': 21.0, 'BEV_strict': 31.5, '3D_loose': 43.0, 'BEV_loose': 54.0}
    assert list(row['bins']) == ['0-20m', '20-40m', '40m+', 'all']
    assert row['bins']['20-40m'] == dict(
        ap_3d_strict=11.0, num_gt=5, depth_abs_err_m=1.75, depth_num_matched=4, depth_num_gt=5
    )
    assert row['bins']['all'] == dict(depth_abs_err_m=0.8, depth_num_matched=13, depth_num_gt=15)
    assert math.isnan(row['bins']['40m+']['ap_3d_strict'])
    assert row['pose'] == dict(pitch_abs_err_deg=0.35, roll_abs_err_deg=0.15, num_images=4)
    assert benchmark_row(BASE_2, 'baseline', 2.0)['pose'] is None


@pytest.mark.parametrize(
    'key',
    [
        f'{P}/KITTI/Car_BEV_AP40_moderate_loose',
        f'{P}/Distance/20-40m/Car_depth_num_matched',
        f'{P}/Distance/0-20m/Car_num_gt_moderate',
        f'{P}/Distance/all/Car_depth_abs_err_m',
        'Kitti metric/pose/roll_abs_err_deg',
    ],
)
def test_missing_figure_raises_naming_its_key(key: str) -> None:
    broken = {k: v for k, v in MOGDE_0.items() if k != key}
    with pytest.raises(KeyError, match=key.split('Kitti metric/')[-1]):
        benchmark_row(broken, '+MoGDE', 0.0)


def test_drops_hand_worked() -> None:
    base = figure_drops(benchmark_row(BASE_2, 'b', 2), benchmark_row(BASE_0, 'b', 0))
    assert base['ap'] == {'3D_strict': 7.5, 'BEV_strict': 10.0, '3D_loose': 10.0, 'BEV_loose': 5.0}
    assert base['bins']['0-20m'] == dict(ap_3d_strict=10.0, depth_abs_err_m=-0.75)
    assert base['bins']['20-40m']['ap_3d_strict'] == 10.0
    assert math.isnan(base['bins']['20-40m']['depth_abs_err_m'])  # no match at sigma 2
    assert base['bins']['all'] == dict(depth_abs_err_m=-0.375)
    assert base['pose'] is None
    mogde = figure_drops(benchmark_row(MOGDE_2, 'm', 2), benchmark_row(MOGDE_0, 'm', 0))
    assert mogde['ap']['3D_strict'] == 1.0 and mogde['ap']['BEV_strict'] == 1.5
    assert mogde['pose']['pitch_abs_err_deg'] == pytest.approx(-0.15)
    assert mogde['pose']['roll_abs_err_deg'] == pytest.approx(-0.05)
    with pytest.raises(ValueError, match='measured from'):
        figure_drops(benchmark_row(MOGDE_2, 'm', 2), benchmark_row(BASE_0, 'b', 0))


def test_report_rows_and_checks() -> None:
    report = benchmark_report(RESULTS)
    assert report['models'] == ['baseline', '+MoGDE'] and report['sigmas'] == [0.0, 2.0]
    assert report['bins'] == ['0-20m', '20-40m', '40m+', 'all']
    assert [(r['model'], r['sigma']) for r in report['rows']] == [
        ('baseline', 0.0),
        ('baseline', 2.0),
        ('+MoGDE', 0.0),
        ('+MoGDE', 2.0),
    ]
    assert report['rows'][0]['drop']['ap']['3D_strict'] == 0.0
    assert report['rows'][3]['drop']['ap']['3D_strict'] == 1.0
    with pytest.raises(ValueError, match="'baseline' has no sigma-0"):
        benchmark_report({'baseline': {2.0: BASE_2}})
    with pytest.raises(ValueError, match='different sigmas'):
        benchmark_report({'baseline': {0.0: BASE_0, 2.0: BASE_2}, '+MoGDE': {0.0: MOGDE_0}})
    fewer_bins = {k: v for k, v in MOGDE_0.items() if '/40m+/' not in k}
    with pytest.raises(ValueError, match='bins'):
        benchmark_report({'baseline': {0.0: BASE_0}, '+MoGDE': {0.0: fewer_bins}})
    with pytest.raises(ValueError, match='no models'):
        benchmark_report({})


def _table_after(text: str, title: str) -> list[str]:
    """The lines of the first table after ``title``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(title))
    first = next(i for i in range(start + 1, len(lines)) if lines[i].startswith('|'))
    end = next((i for i in range(first, len(lines)) if not lines[i].startswith('|')), len(lines))
    return lines[first:end]


def test_markdown_tables_hand_worked() -> None:
    text = report_markdown(benchmark_report(RESULTS))
    ap = _table_after(text, '### Car AP40, moderate')
    assert ap[0] == (
        '| sigma | 3D @0.7 baseline | 3D @0.7 +MoGDE | BEV @0.7 baseline | BEV @0.7 +MoGDE '
        '| 3D @0.5 baseline | 3D @0.5 +MoGDE | BEV @0.5 baseline | BEV @0.5 +MoGDE |'
    )
    assert ap[2:] == [
        '| 0 | 20.00 | 22.00 | 30.00 | 33.00 | 40.00 | 44.00 | 50.00 | 55.00 |',
        '| 2 | 12.50 | 21.00 | 20.00 | 31.50 | 30.00 | 43.00 | 45.00 | 54.00 |',
    ]
    assert _table_after(text, 'Drop from sigma 0, Car AP40, moderate:')[2:] == [
        '| 2 | +7.50 | +1.00 | +10.00 | +1.50 | +10.00 | +1.00 | +5.00 | +1.00 |'
    ]
    per_bin = _table_after(text, '### Car 3D AP40 per depth bin')
    assert per_bin[2] == (
        '| 0 | 35.00 | 36.00 | 10.00 | 12.00 | n/a (no objects) | n/a (no objects) |'
    )
    depth = _table_after(text, '### Depth error of the matched cars')
    assert depth[0].endswith('| all baseline | all +MoGDE |')
    assert depth[3] == (
        '| 2 | 1.250 (6/10) | 0.500 (9/10) | n/a (0/5 matched) | 1.750 (4/5) '
        '| n/a (no objects) | n/a (no objects) | 1.250 (6/15) | 0.800 (13/15) |'
    )
    assert _table_after(text, 'Drop from sigma 0, Depth error')[2] == (
        '| 2 | -0.750 | -0.100 | n/a | -0.250 | n/a | n/a | -0.375 | -0.180 |'
    )
    pose = _table_after(text, '### Camera pose error')
    assert pose[2:] == ['| 0 | - | 0.200 | - | 0.100 |', '| 2 | - | 0.350 | - | 0.150 |']
    assert _table_after(text, 'Drop from sigma 0, Camera pose')[2] == (
        '| 2 | - | -0.150 | - | -0.050 |'
    )


def test_markdown_without_later_sigmas_has_no_drop_tables() -> None:
    report = benchmark_report({'baseline': {0.0: BASE_0}, '+MoGDE': {0.0: MOGDE_0}})
    text = report_markdown(report)
    assert 'Drop from sigma 0' not in text and text.count('### ') == 4


def test_pose_nan_is_no_measured_pose() -> None:
    unmeasured = metrics((1.0, 1.0, 1.0, 1.0), {'0-20m': (1.0, 1, 0.1, 1, 1)}, (0.1, 1, 1))
    unmeasured.update({'pose/pitch_abs_err_deg': NAN, 'pose/roll_abs_err_deg': NAN})
    unmeasured['pose/num_images'] = 0.0
    text = report_markdown(benchmark_report({'m': {0.0: unmeasured}}))
    assert _table_after(text, '### Camera pose error')[2] == (
        '| 0 | n/a (no measured pose) | n/a (no measured pose) |'
    )


def test_json_has_no_nan() -> None:
    report = benchmark_report(RESULTS)
    text = json.dumps(report_json(report), allow_nan=False)
    back = json.loads(text)
    assert back['rows'][1]['bins']['20-40m']['depth_abs_err_m'] is None
    assert back['rows'][1]['bins']['20-40m']['depth_num_gt'] == 5
    assert back['rows'][1]['pose'] is None
    assert back['rows'][3]['drop']['ap']['BEV_strict'] == 1.5
    assert math.isnan(report['rows'][1]['bins']['20-40m']['depth_abs_err_m'])  # input kept


# --------------------------------------------------------------------------- settings


def test_set_max_iters_moves_the_schedule() -> None:
    cfg = set_max_iters(Config.fromfile(str(BASE)), 1000)
    assert cfg.train_cfg.max_iters == 1000 and cfg.train_cfg.val_interval == 1000
    warmup, drop = cfg.param_scheduler
    assert warmup.end == 50  # the warm-up keeps its length
    assert drop.milestones == [800] and drop.end == 1000  # 4/5 of the run, as in the config
    assert cfg.default_hooks.checkpoint.interval == 1000
    cfg = set_max_iters(cfg, 4)
    assert cfg.param_scheduler[1].milestones == [3] and cfg.param_scheduler[1].end == 4  # 3.2
    assert cfg.default_hooks.checkpoint.interval == 4
    with pytest.raises(ValueError, match='>= 1'):
        set_max_iters(cfg, 0)
    epochs = Config.fromfile(
        str(CONFIGS / 'smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py')
    )
    with pytest.raises(ValueError, match='IterBasedTrainLoop'):
        set_max_iters(epochs, 10)


def test_meta_mismatches_on_a_real_generated_folder(tmp_path: Path) -> None:
    from mogde_plugin.datasets.synthetic_kitti import META_FILE, write_synthetic_kitti

    labels = EMBEDDED / 'training' / 'label_2'
    calib = EMBEDDED / 'training' / 'calib' / '000008.txt'
    write_synthetic_kitti(
        tmp_path, 2, 3, first=5, val_fraction=1.0, pose_sigma=2.0, size=(64, 32),
        label_dir=labels, calib_file=calib, progress=False,
    )  # fmt: skip
    meta = json.loads((tmp_path / META_FILE).read_text())
    asked = dict(
        num=2, seed=3, first=5, val_fraction=1.0, pose_sigma=2.0, pose_dist='normal',
        size=[64, 32], label_dir=str(labels) + '/',
    )  # fmt: skip
    assert synthetic_meta_mismatches(meta, **asked) == []
    assert synthetic_meta_mismatches(meta, **dict(asked, pose_sigma=1.0, first=0)) == [
        'first: have 5, want 0',
        'pose_sigma: have 2.0, want 1.0',
    ]
    assert synthetic_meta_mismatches(meta, size=(640, 192)) == [
        'size: have [64, 32], want (640, 192)'
    ]
    assert synthetic_meta_mismatches(meta, label_dir='elsewhere/kitti_labels') == [
        "label_dir: have 'label_2', want 'kitti_labels'"
    ]
    assert synthetic_meta_mismatches({}, num=2) == ['num: have None, want 2']
    with pytest.raises(ValueError, match="unknown synthetic setting 'sigma'"):
        synthetic_meta_mismatches(meta, sigma=2.0)


@pytest.fixture(scope='module')
def pair() -> tuple[Config, Config]:
    return Config.fromfile(str(BASE)), Config.fromfile(str(MOGDE))


def test_synthetic_configs_have_the_benchmark_settings(pair) -> None:
    """What the benchmark relies on (docs/synthetic.md), read from the loaded config: flip
    but no synthetic camera rotation or shift-scale in training, one input size for training
    and testing, single-image test batches on the val infos, the distance-binned metric, an
    iteration-based loop whose LR drop sits inside the run, random init, no DCN."""
    base, _ = pair
    train = base.train_dataloader
    steps = [s.type for s in train.dataset.pipeline]
    assert 'MoGDERandomFlip3D' in steps
    assert 'RandomCameraPose' not in steps and 'RandomShiftScale' not in steps
    sizes = set()
    for loader in (train, base.val_dataloader, base.test_dataloader):
        resize = [s for s in loader.dataset.pipeline if s.type == 'MoGDEAffineResize']
        assert len(resize) == 1 and resize[0].down_ratio == 4
        sizes.add(tuple(resize[0].img_scale))
        assert loader.num_workers == 0
    assert len(sizes) == 1
    assert train.dataset.ann_file == 'kitti_infos_train.pkl'
    assert base.test_dataloader.batch_size == 1
    assert base.test_dataloader.dataset.ann_file == 'kitti_infos_val.pkl'
    assert base.test_evaluator.type == 'MoGDEDistanceKittiMetric'
    assert base.train_cfg.type == 'IterBasedTrainLoop'
    drop = next(s for s in base.param_scheduler if s.type == 'MultiStepLR')
    assert 0 < drop.milestones[0] < base.train_cfg.max_iters == drop.end
    assert base.default_hooks.checkpoint.interval == base.train_cfg.max_iters
    assert base.model.neck.use_dcn is False and base.model.backbone.init_cfg is None


def test_synthetic_models_build(pair) -> None:
    from mmdet3d.registry import MODELS
    from mmdet3d.utils import register_all_modules

    import mogde_plugin  # noqa: F401

    register_all_modules(init_default_scope=True)
    base = MODELS.build(pair[0].model)
    mogde = MODELS.build(pair[1].model)
    assert type(base).__name__ == 'SMOKEMono3D' and type(mogde).__name__ == 'MoGDEMono3D'


# --------------------------------------------------------------------------- the run


def test_tool_refuses_configs_that_are_not_a_pair(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, str(TOOL), '--work-dir', str(tmp_path), '--configs', str(BASE), str(BASE)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2
    err = done.stderr
    assert 'are not a baseline and its +MoGDE twin' in err and 'not a MoGDE detector' in err
    assert not (tmp_path / 'data').exists()


def test_run_refuses_a_missing_label_dir(tmp_path: Path) -> None:
    missing = tmp_path / 'no_labels'
    with pytest.raises(FileNotFoundError) as err:
        run.run_benchmark(run.BenchmarkSettings(work_dir=tmp_path, label_dir=missing))
    assert f'--label-dir {missing} does not exist' in str(err.value)
    empty = tmp_path / 'empty_labels'
    empty.mkdir()
    with pytest.raises(FileNotFoundError) as err:
        run.run_benchmark(run.BenchmarkSettings(work_dir=tmp_path, label_dir=empty))
    assert 'KITTI label files' in str(err.value) and str(empty) in str(err.value)


def test_settings_reject_bad_numbers() -> None:
    for bad in (dict(num_train=0), dict(iters=0), dict(sigmas=(-1.0,)), dict(jobs=0)):
        with pytest.raises(ValueError, match='must be'):
            run.BenchmarkSettings(work_dir=Path('w'), **bad)
    assert run.BenchmarkSettings(work_dir=Path('w'), sigmas=(2, 1)).sigmas == (0.0, 1.0, 2.0)


def test_run_reuses_a_matching_folder_and_regenerates_another(tmp_path: Path) -> None:
    folder = tmp_path / 'val_sigma2'
    asked = dict(
        num=2, first=4, val_fraction=1.0, pose_sigma=2.0, seed=0, size=(64, 32),
        label_dir=EMBEDDED / 'training' / 'label_2', workers=1,
    )  # fmt: skip
    first = run.prepare_folder(folder, 'val', **asked)
    assert not first['reused'] and first['generate_s'] > 0
    assert (folder / 'kitti_infos_val.pkl').is_file()
    assert (folder / 'ImageSets' / 'val.txt').read_text() == '000004\n000005\n'
    label = (folder / 'training' / 'label_2' / '000004.txt').read_text()
    again = run.prepare_folder(folder, 'val', **asked)
    assert again['reused'] and again['generate_s'] == 0.0 and again['convert_s'] == 0.0
    (folder / 'kitti_infos_val.pkl').unlink()  # converted again, not regenerated
    converted = run.prepare_folder(folder, 'val', **asked)
    assert converted['reused'] and converted['convert_s'] > 0
    (folder / 'training' / 'image_2' / 'stale.png').write_bytes(b'')
    other = run.prepare_folder(folder, 'val', **dict(asked, pose_sigma=0.0))
    assert not other['reused'] and not (folder / 'training' / 'image_2' / 'stale.png').exists()
    meta = json.loads((folder / 'synthetic_meta.json').read_text())
    assert meta['config']['pose_sigma'] == 0.0
    # the same scene (layout from (seed, id)), rendered under another pose
    assert (folder / 'training' / 'label_2' / '000004.txt').read_text() != label
    foreign = tmp_path / 'mine'
    foreign.mkdir()
    (foreign / 'notes.txt').write_text('keep me')
    with pytest.raises(FileExistsError, match='not a synthetic folder'):
        run.prepare_folder(foreign, 'val', **asked)
    assert (foreign / 'notes.txt').read_text() == 'keep me'


def test_run_reuses_only_the_final_checkpoint_of_the_same_training(tmp_path: Path) -> None:
    run_dir = tmp_path / 'run'
    run_dir.mkdir()
    text = "model = dict(type='X')\n"
    key = {'data': {'config': {'num': 4}}, 'commit': 'abc'}
    assert reusable_checkpoint(run_dir, text, 4, key) is None  # nothing trained yet
    (run_dir / 'train_config.py').write_text(text)
    (run_dir / REUSE_KEY_FILE).write_text(json.dumps(key))
    (run_dir / 'iter_4.pth').write_bytes(b'weights')
    (run_dir / 'last_checkpoint').write_text(str(run_dir / 'iter_4.pth'))
    assert reusable_checkpoint(run_dir, text, 4, key) == run_dir / 'iter_4.pth'
    assert reusable_checkpoint(run_dir, text + '# other\n', 4, key) is None  # another config
    assert reusable_checkpoint(run_dir, text, 8, key) is None  # not the final iteration
    assert reusable_checkpoint(run_dir, text, 4, dict(key, commit='def')) is None  # other code
    assert reusable_checkpoint(run_dir, text, 4, dict(key, commit=None)) is None  # no commit
    assert reusable_checkpoint(run_dir, text, 4) is None  # no key: never reused
    (run_dir / 'last_checkpoint').write_text(str(run_dir / 'gone.pth'))
    assert reusable_checkpoint(run_dir, text, 4, key) is None  # names a missing file


def test_changing_any_data_option_changes_the_reuse_key(tmp_path: Path) -> None:
    """The training data's generator options are in the key: the same config text over a
    folder regenerated with other options (the folder path is the same) does not reuse."""
    asked = dict(
        num=2, first=0, val_fraction=0.0, pose_sigma=1.0, seed=0, size=(64, 32),
        label_dir=EMBEDDED / 'training' / 'label_2', workers=1,
    )  # fmt: skip
    folder = tmp_path / 'train'
    run.prepare_folder(folder, 'train', **asked)
    base = reuse_key(folder, 'abc')
    assert base['data'] is not None and base == reuse_key(folder, 'abc')
    other_labels = tmp_path / 'other_labels'  # another label source: the frames in reverse
    other_labels.mkdir()
    for i, src in enumerate(sorted((EMBEDDED / 'training' / 'label_2').glob('*.txt'))[::-1]):
        (other_labels / f'{i:06d}.txt').write_text(src.read_text())
    changes = [('num', 3), ('pose_sigma', 3.0), ('seed', 1), ('size', (96, 32))]
    for option, value in [*changes, ('label_dir', other_labels)]:
        run.prepare_folder(folder, 'train', **dict(asked, **{option: value}))
        assert reuse_key(folder, 'abc') != base, option
    assert reuse_key(tmp_path / 'nothing', 'abc')['data'] is None


def test_run_pose_variant_switches_only_the_gde_pose(tmp_path: Path) -> None:
    plain = run.test_config(MOGDE, tmp_path / 'a', tmp_path, 0)
    for source in run.POSE_VARIANTS:
        cfg = run.test_config(MOGDE, tmp_path / 'a', tmp_path, 0, source)
        want = 'gt' if source == 'shuffled' else source  # another scene's true pose
        assert cfg.model.gde.pose_source == want != plain.model.gde.pose_source
        cfg.model.gde.pose_source = plain.model.gde.pose_source
        assert cfg.model == plain.model
        assert cfg.test_evaluator == plain.test_evaluator
        steps = [p['type'] for p in cfg.test_dataloader.dataset.pipeline]
        base_steps = [p['type'] for p in plain.test_dataloader.dataset.pipeline]
        if source == 'shuffled':
            at = base_steps.index('LoadGroundPose') + 1
            assert steps == base_steps[:at] + ['ShuffledGroundPose'] + base_steps[at:]
            shuffle = cfg.test_dataloader.dataset.pipeline[at]
            assert shuffle['ann_file'] == str(tmp_path / run.VAL_ANN)
        else:
            assert steps == base_steps
