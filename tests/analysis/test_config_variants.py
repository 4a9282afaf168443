"""Run variants derived from a config (mogde_plugin.analysis.config_variants) and the command
that writes them (tools/misc/derive_config.py).

References are stated by hand: a small schedule moved to another length (milestones worked
out here), the overfit settings as docs/overfit.md describes them (no augmentation, Adam 1e-3,
50-iteration warm-up, x0.1 for the last fifth, train = evaluation set), the pose-robustness
test step as docs/robustness.md describes it, and the demo config's own schedule.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from mmengine.config import Config

from mogde_plugin.analysis.config_variants import (
    overfit_variant,
    perturbed_config,
    perturbed_pose_variant,
    set_max_iters,
)
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
PROJECTS = REPO / 'projects'
TOOL = REPO / 'tools' / 'misc' / 'derive_config.py'
DEMO = REPO / 'configs' / 'mogde' / 'mogde_kitti-mini-demo.py'

#: every core's kitti-mini CPU configs (baseline, +MoGDE) and the resize step of its pipelines
KITTI_MINI = {
    'SMOKE': ('smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu', 'MoGDEAffineResize'),
    'GUPNet': ('gupnet_dla34_dlaneck-nodcn_bn_1xb2-2e_kitti-mini-cpu', 'MoGDEAffineResize'),
    'M3DRPN': ('m3drpn_dla34_dlaneck-s16_gn-all_1xb2-2e_kitti-mini-cpu', 'MoGDEResize3D'),
    'MonoPair': ('monopair_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu', 'MoGDEAffineResize'),
}
CPU_CONFIGS = [
    (project, prefix + stem, resize)
    for project, (stem, resize) in KITTI_MINI.items()
    for prefix in ('', 'mogde-')
]
#: the full configs the pose-robustness benchmark tests (baseline and +MoGDE)
ROBUSTNESS_CONFIGS = [
    ('SMOKE', 'smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d'),
    ('SMOKE', 'mogde-smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d'),
    ('GUPNet', 'gupnet_dla34_dlaneck-nodcn_bn_4xb8-140e_kitti-mono3d'),
    ('GUPNet', 'mogde-gupnet_dla34_dlaneck-nodcn_bn_4xb8-140e_kitti-mono3d'),
]
SIGMAS = (0.0, 1.0, 2.0, 3.0)

# the overfit run as docs/overfit.md states it
OVERFIT_ANN = 'kitti_infos_train.pkl'
EMBEDDED_ROOT = 'demo/data/kitti/'
OVERFIT_OPTIM = dict(
    type='OptimWrapper',
    optimizer=dict(type='Adam', lr=1e-3),
    clip_grad=dict(max_norm=35, norm_type=2),
)
OVERFIT_SCHEDULE = [
    dict(type='LinearLR', start_factor=0.1, by_epoch=False, begin=0, end=50),
    dict(type='MultiStepLR', by_epoch=False, begin=0, end=1000, milestones=[800], gamma=0.1),
]
AUGMENTING = ('MoGDERandomFlip3D', 'RandomCameraPose', 'RandomShiftScale', 'RandomCropScale')


def _load(project: str, stem: str) -> Config:
    return Config.fromfile(str(PROJECTS / project / 'configs' / f'{stem}.py'))


def _plain(value: Any) -> Any:
    """A config value as plain JSON data (tuples as lists, mmengine's dicts as dicts)."""
    return json.loads(json.dumps(value, default=repr, sort_keys=True))


def _types(pipeline: list) -> list[str]:
    return [p['type'] for p in pipeline]


# --------------------------------------------------------------------------- set_max_iters
def _schedule(max_iters: int = 60) -> Config:
    return Config(
        dict(
            train_cfg=dict(type='IterBasedTrainLoop', max_iters=max_iters, val_interval=20),
            param_scheduler=[
                dict(type='LinearLR', begin=0, end=5),
                dict(type='MultiStepLR', begin=0, end=max_iters, milestones=[30, 45]),
            ],
            default_hooks=dict(
                checkpoint=dict(type='CheckpointHook', interval=max_iters),
                logger=dict(type='LoggerHook', interval=60),
            ),
        )
    )


def test_set_max_iters_moves_the_schedule_and_leaves_the_input() -> None:
    cfg = _schedule()
    before = copy.deepcopy(cfg.to_dict())
    new = set_max_iters(cfg, 20)
    assert cfg.to_dict() == before
    assert new.train_cfg == dict(type='IterBasedTrainLoop', max_iters=20, val_interval=20)
    warmup, drop = new.param_scheduler
    assert warmup.end == 5  # the warm-up keeps its length
    assert drop.end == 20 and drop.milestones == [10, 15]  # 1/2 and 3/4 of the run, as before
    assert new.default_hooks.checkpoint.interval == 20  # saved at the end, as before
    assert new.default_hooks.logger.interval == 60  # not a checkpoint: unchanged
    assert set_max_iters(cfg, 8).param_scheduler[1].milestones == [4, 6]
    assert set_max_iters(cfg, 1000).param_scheduler[1].milestones == [500, 750]


def test_set_max_iters_refuses_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='>= 1'):
        set_max_iters(_schedule(), 0)
    path = tmp_path / 'e.py'
    path.write_text("train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=2)\n")
    with pytest.raises(ValueError, match='e.py: train_cfg must be an IterBasedTrainLoop'):
        set_max_iters(Config.fromfile(str(path)), 10)


# ------------------------------------------------------------------------- overfit_variant
@pytest.fixture(scope='module')
def cpu_configs() -> dict[str, Config]:
    return {stem: _load(project, stem) for project, stem, _ in CPU_CONFIGS}


@pytest.mark.parametrize(
    'project,stem,resize', CPU_CONFIGS, ids=[stem for _, stem, _ in CPU_CONFIGS]
)
def test_overfit_variant(project: str, stem: str, resize: str, cpu_configs) -> None:
    cfg = cpu_configs[stem]
    before = copy.deepcopy(cfg.to_dict())
    run = overfit_variant(cfg)
    assert cfg.to_dict() == before
    # training: the frames as they are, no augmentation, drawn without end
    loader = run.train_dataloader
    steps = loader.dataset.pipeline
    expected = ['LoadImageFromFileMono3D', 'LoadAnnotations3D', 'LoadGroundPose', resize]
    if project == 'GUPNet':  # GUPNet's object filter follows the annotations
        expected.insert(2, 'MoGDEGUPNetObjectFilter')
    if project == 'M3DRPN':  # so do M3D-RPN's ignore regions
        expected.insert(2, 'MoGDEM3DRPNIgnoreRegions')
    assert _types(steps) == [*expected, 'MoGDEPack3DDetInputs']
    assert not set(_types(steps)) & set(AUGMENTING)
    kept = [p for p in cfg.train_dataloader.dataset.pipeline if p['type'] not in AUGMENTING]
    assert list(steps) == kept  # the kitti-mini input size and every other step as they were
    assert list(run.train_pipeline) == list(steps)
    assert loader.sampler.type == 'InfiniteSampler' and loader.sampler.shuffle is True
    assert loader.dataset.ann_file == OVERFIT_ANN
    assert loader.batch_size == cfg.train_dataloader.batch_size == 2
    # evaluation on the training frames, one image at a time
    for split in ('val', 'test'):
        evaluation = run[f'{split}_dataloader']
        assert evaluation.batch_size == 1 and evaluation.dataset.ann_file == OVERFIT_ANN
        assert evaluation.dataset.data_root == EMBEDDED_ROOT
        assert list(evaluation.dataset.pipeline) == list(cfg.test_dataloader.dataset.pipeline)
        assert run[f'{split}_evaluator'].ann_file == EMBEDDED_ROOT + OVERFIT_ANN
        assert run[f'{split}_evaluator'].type == 'MoGDEKittiMetric'
    # the schedule: Adam with clipping (nothing of the core's optimizer left), 1000 iterations
    assert _plain(run.optim_wrapper) == _plain(OVERFIT_OPTIM)
    assert run.train_cfg == dict(type='IterBasedTrainLoop', max_iters=1000, val_interval=1000)
    assert _plain(run.param_scheduler) == _plain(OVERFIT_SCHEDULE)
    checkpoint = run.default_hooks.checkpoint
    assert (checkpoint.interval, checkpoint.by_epoch, checkpoint.max_keep_ckpts) == (1000, False, 1)
    assert run.default_hooks.logger.interval == 10
    assert (run.log_processor.window_size, run.log_processor.by_epoch) == (10, False)
    # the detector and the rest of the run as the kitti-mini config has them
    for key in ('model', 'test_pipeline', 'env_cfg', 'randomness', 'custom_hooks'):
        assert _plain(run.get(key)) == _plain(cfg.get(key)), key


@pytest.mark.parametrize('project', KITTI_MINI)
def test_overfit_twins_differ_only_in_the_model(project: str, cpu_configs) -> None:
    stem = KITTI_MINI[project][0]
    base, mogde = (overfit_variant(cpu_configs[p + stem]).to_dict() for p in ('', 'mogde-'))
    mogde_only = {'model', 'mogde_gde', 'mogde_fusion'}
    assert set(mogde) - set(base) == {'mogde_gde', 'mogde_fusion'}
    for key in set(base) - mogde_only:
        assert _plain(mogde[key]) == _plain(base[key]), key
    assert mogde['model']['type'] == 'MoGDEMono3D' and mogde['model'].get('gde')
    assert base['model'].get('gde') is None


def test_overfit_variant_length_and_learning_rate(cpu_configs) -> None:
    cfg = cpu_configs['mogde-' + KITTI_MINI['SMOKE'][0]]
    run = overfit_variant(cfg, iters=300, lr=5e-4)
    assert run.train_cfg.max_iters == run.train_cfg.val_interval == 300
    warmup, drop = run.param_scheduler
    assert warmup.end == 50 and drop.end == 300 and drop.milestones == [240]
    assert run.default_hooks.checkpoint.interval == 300
    assert run.optim_wrapper.optimizer == dict(type='Adam', lr=5e-4)
    with pytest.raises(ValueError, match='>= 1'):
        overfit_variant(cfg, iters=0)


def test_overfit_variant_needs_the_augmentation_list(tmp_path: Path) -> None:
    plain = tmp_path / 'x.py'
    plain.write_text(
        "train_dataloader = dict(dataset=dict(pipeline=[dict(type='LoadGroundPose')]))\n"
    )
    with pytest.raises(ValueError, match='x.py: no ground_pose_augmentations'):
        overfit_variant(Config.fromfile(str(plain)))
    wrapped = tmp_path / 'w.py'
    wrapped.write_text(
        f'ground_pose_augmentations = {AUGMENTING!r}\n'
        "train_dataloader = dict(dataset=dict(type='RepeatDataset', dataset=dict()))\n"
    )
    with pytest.raises(ValueError, match='w.py: train_dataloader.dataset has no pipeline'):
        overfit_variant(Config.fromfile(str(wrapped)))


def test_demo_config_is_the_gupnet_overfit_run_shortened(cpu_configs) -> None:
    """The demo: the MoGDE-GUPNet overfit run at 300 iterations, with its own warm-up (30),
    score threshold (0.05), log interval (20), torch's fused Adam and no validation."""
    demo = Config.fromfile(str(DEMO)).to_dict()
    ref = overfit_variant(cpu_configs['mogde-' + KITTI_MINI['GUPNet'][0]], iters=300).to_dict()
    assert demo['train_cfg'] == dict(type='IterBasedTrainLoop', max_iters=300, val_interval=300)
    assert demo['param_scheduler'][0]['end'] == 30
    assert demo['param_scheduler'][1]['milestones'] == [240]
    ref['param_scheduler'][0]['end'] = 30
    ref['model']['test_cfg']['score_thr'] = 0.05
    ref['default_hooks']['logger']['interval'] = 20
    ref['optim_wrapper']['optimizer']['fused'] = True
    ref.update(val_cfg=None, val_dataloader=None, val_evaluator=None)
    named_values = {k for k in demo if k.startswith(('demo_', 'overfit_'))}
    assert set(demo) - set(ref) == named_values
    for key in ref:
        assert _plain(demo[key]) == _plain(ref[key]), key


# ------------------------------------------------------------------ perturbed_pose_variant
@pytest.fixture(scope='module')
def full_configs() -> dict[str, Config]:
    return {stem: _load(project, stem) for project, stem in ROBUSTNESS_CONFIGS}


@pytest.mark.parametrize('sigma', SIGMAS)
@pytest.mark.parametrize('stem', [s for _, s in ROBUSTNESS_CONFIGS])
def test_perturbed_pose_variant(stem: str, sigma: float, full_configs) -> None:
    cfg = full_configs[stem]
    before = copy.deepcopy(cfg.to_dict())
    test = perturbed_pose_variant(cfg, sigma)
    assert cfg.to_dict() == before
    steps = list(test.test_dataloader.dataset.pipeline)
    assert _types(steps) == [
        'LoadImageFromFileMono3D',
        'LoadGroundPose',
        'RandomCameraPose',
        'MoGDEAffineResize',
        'MoGDEPack3DDetInputs',
    ]
    assert steps[2] == dict(type='RandomCameraPose', pitch=sigma, roll=sigma, dist='normal', seed=0)
    assert steps[:2] + steps[3:] == list(cfg.test_dataloader.dataset.pipeline)
    assert list(test.test_pipeline) == steps
    expected_metric = dict(cfg.test_evaluator, undo_camera_perturbation=True)
    assert _plain(test.test_evaluator) == _plain(expected_metric)
    assert test.test_evaluator.type == 'MoGDEKittiMetric'
    changed = {'test_dataloader', 'test_pipeline', 'test_evaluator'}
    after = test.to_dict()
    assert set(after) == set(before)
    for key in set(before) - changed:
        assert _plain(after[key]) == _plain(before[key]), key
    rest = {k: v for k, v in after['test_dataloader'].items() if k != 'dataset'}
    assert _plain(rest) == _plain(
        {k: v for k, v in before['test_dataloader'].items() if k != 'dataset'}
    )


def test_perturbed_pose_variant_seed_lists_and_refusals(full_configs) -> None:
    cfg = full_configs[ROBUSTNESS_CONFIGS[0][1]]
    assert perturbed_pose_variant(cfg, 1.5, seed=7).test_pipeline[2]['seed'] == 7
    several = copy.deepcopy(cfg)
    several.test_evaluator = [dict(type='MoGDEKittiMetric'), dict(type='MoGDEKittiMetric')]
    metrics = perturbed_pose_variant(several, 1.0).test_evaluator
    assert [m['undo_camera_perturbation'] for m in metrics] == [True, True]
    with pytest.raises(ValueError, match='finite number >= 0'):
        perturbed_pose_variant(cfg, -1.0)
    stock = copy.deepcopy(cfg)
    stock.test_evaluator = dict(type='KittiMetric')
    with pytest.raises(ValueError, match='s.py: test_evaluator is KittiMetric'):
        perturbed_pose_variant(stock, 1.0, where='s.py')


def test_perturbed_config_is_the_variant_as_a_test_run(full_configs) -> None:
    cfg = full_configs[ROBUSTNESS_CONFIGS[1][1]]
    run = perturbed_config(cfg, 2.0, 3, 'ckpt.pth', 'work/s2', 'run_s2', 'p.py')
    variant = perturbed_pose_variant(cfg, 2.0, seed=3).to_dict()
    fields = dict(
        load_from='ckpt.pth',
        resume=False,
        work_dir='work/s2',
        launcher='none',
        experiment_name='run_s2',
    )
    assert _plain(run.to_dict()) == _plain({**variant, **fields})


# ------------------------------------------------------------------ tools/misc/derive_config.py
def _derive(*args: str) -> subprocess.CompletedProcess:
    """``python tools/misc/derive_config.py ARGS`` in a process of its own."""
    return subprocess.run(
        [sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=600
    )


def test_derived_variants_round_trip_through_a_config_file(
    tmp_path: Path, cpu_configs, full_configs
) -> None:
    """The file the tool writes (``Config.dump`` of the variant) loads back to the variant."""
    cpu_stem = 'mogde-' + KITTI_MINI['MonoPair'][0]
    out = tmp_path / 'overfit.py'
    overfit_variant(cpu_configs[cpu_stem], iters=40).dump(str(out))
    written = Config.fromfile(str(out))
    assert written.train_cfg.max_iters == 40 and written.param_scheduler[1].milestones == [32]
    assert 'RandomCameraPose' not in _types(written.train_dataloader.dataset.pipeline)
    expected = overfit_variant(cpu_configs[cpu_stem], iters=40).to_dict()
    assert _plain(written.to_dict()) == _plain(expected)

    stem = ROBUSTNESS_CONFIGS[2][1]
    out = tmp_path / 'sigma2.py'
    perturbed_pose_variant(full_configs[stem], 2.0).dump(str(out))
    written = Config.fromfile(str(out))
    step = written.test_dataloader.dataset.pipeline[2]
    assert (step.type, step.pitch, step.roll, step.seed) == ('RandomCameraPose', 2.0, 2.0, 0)
    expected = perturbed_pose_variant(full_configs[stem], 2.0).to_dict()
    assert _plain(written.to_dict()) == _plain(expected)


def test_derive_config_writes_the_variant(tmp_path: Path, cpu_configs) -> None:
    """The tool, run as a command: the overfit variant of a kitti-mini CPU config, 40 iterations."""
    cpu_stem = 'mogde-' + KITTI_MINI['MonoPair'][0]
    cpu = PROJECTS / 'MonoPair' / 'configs' / f'{cpu_stem}.py'
    out = tmp_path / 'overfit.py'
    done = _derive(str(cpu), '--variant', 'overfit', '--iters', '40', '--out', str(out))
    assert done.returncode == 0, done.stderr
    written = Config.fromfile(str(out))
    assert written.train_cfg.max_iters == 40 and written.param_scheduler[1].milestones == [32]
    assert 'RandomCameraPose' not in _types(written.train_dataloader.dataset.pipeline)
    expected = overfit_variant(cpu_configs[cpu_stem], iters=40).to_dict()
    assert _plain(written.to_dict()) == _plain(expected)


@pytest.mark.parametrize(
    'args,message',
    [
        (['--variant', 'pose-sigma'], 'takes --sigma'),
        (['--variant', 'pose-sigma', '--sigma', '1', '--iters', '9'], 'takes --sigma'),
        (['--variant', 'overfit', '--sigma', '1'], 'takes --iters / --lr, not --sigma'),
        (['--variant', 'overfit', '--json'], 'must end in .py'),
        (['--variant', 'overfit', '--missing'], 'does not exist'),
        (['--variant', 'pose-sigma', '--sigma', '-1'], 'finite number >= 0'),
    ],
    ids=['no-sigma', 'sigma-and-iters', 'overfit-sigma', 'json-out', 'no-config', 'negative'],
)
def test_derive_config_refuses_bad_arguments(tmp_path: Path, args: list, message: str) -> None:
    """Each refusal: exit status 2, the reason on stderr, nothing written."""
    cpu = str(PROJECTS / 'SMOKE' / 'configs' / f'{KITTI_MINI["SMOKE"][0]}.py')
    out = str(tmp_path / 'd.py')
    config = str(tmp_path / 'none.py') if '--missing' in args else cpu
    target = str(tmp_path / 'd.json') if '--json' in args else out
    flags = [a for a in args if a not in ('--missing', '--json')]
    done = _derive(config, *flags, '--out', target)
    assert done.returncode == 2
    assert message in done.stderr
    assert not Path(out).exists()
