"""The pose-robustness benchmark's model specs, comparison labels, fairness check and report
(mogde_plugin.analysis.robustness). References: figures and drops written out by hand, the
CSV read back with the csv module, the paper's Table 3 typed from its LaTeX, and the project
configs whose file names say what they are."""

from __future__ import annotations

import csv
import io

import pytest
from mmengine.config import Config

from mogde_plugin.analysis.robustness import (
    COMPARISON_LABELS,
    benchmark_rows,
    check_same_test_data,
    column_names,
    comparison_label,
    evaluation_data_key,
    has_mogde,
    parse_model_spec,
    rows_to_csv,
    rows_to_markdown,
    sigma_list,
    train_pipeline_of,
    trains_with_pose_aug,
)
from mogde_plugin.utils.data_paths import repo_root

PROJECTS = repo_root() / 'projects'
#: each project's baseline full config (the three-way comparison's configs derive from it)
BASELINES = {
    'SMOKE': 'smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d',
    'GUPNet': 'gupnet_dla34_dlaneck-nodcn_bn_4xb8-140e_kitti-mono3d',
    'MonoPair': 'monopair_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d',
    'M3DRPN': 'm3drpn_dla34_dlaneck-s16_gn-all_1xb2-50ki_kitti-mono3d',
}


def test_model_spec() -> None:
    assert parse_model_spec('base=a/b.py:w/epoch_1.pth') == ('base', 'a/b.py', 'w/epoch_1.pth')
    assert parse_model_spec('m+1.x=c.py:k') == ('m+1.x', 'c.py', 'k')
    for bad in ('a/b.py:c.pth', 'n=a/b.py', 'n=:c.pth', 'n=a.py:', '=a.py:c', 'a b=x.py:c'):
        with pytest.raises(ValueError, match='model'):
            parse_model_spec(bad)


def test_pose_aug_and_mogde_detection() -> None:
    assert trains_with_pose_aug([dict(type='LoadGroundPose'), dict(type='RandomCameraPose')])
    assert trains_with_pose_aug([dict(type='RandomCameraPose', pitch=0.0, roll=2.0, prob=0.5)])
    assert not trains_with_pose_aug([dict(type='RandomCameraPose', prob=0.0)])
    assert not trains_with_pose_aug([dict(type='RandomCameraPose', pitch=0.0, roll=0.0)])
    assert not trains_with_pose_aug([dict(type='MoGDERandomFlip3D')])
    assert has_mogde(dict(type='MoGDEMono3D', gde=dict(type='X')))
    assert not has_mogde(dict(type='MoGDEMono3D'))  # the MonoPair-style baseline
    assert not has_mogde(dict(type='SMOKEMono3D', gde=dict(type='X')))
    wrapped = dict(
        train_dataloader=dict(dataset=dict(type='RepeatDataset', dataset=dict(pipeline=[1, 2])))
    )
    assert train_pipeline_of(wrapped) == [1, 2]
    with pytest.raises(ValueError, match='a.py: no train_dataloader'):
        train_pipeline_of(dict(test_dataloader={}), 'a.py')


@pytest.mark.parametrize('project', sorted(BASELINES))
def test_comparison_labels_of_the_project_configs(project: str) -> None:
    """The four configs of every project get the label their file name promises."""
    stem = BASELINES[project]
    expected = {
        stem: 'baseline (no pose aug)',
        f'{stem}_pose-aug': 'baseline + pose aug',
        f'mogde-{stem}_pose-aug': 'MoGDE',
        f'mogde-{stem}': 'MoGDE (no pose aug)',
    }
    assert sorted(expected.values()) == sorted(COMPARISON_LABELS.values())
    for name, label in expected.items():
        cfg = Config.fromfile(str(PROJECTS / project / 'configs' / f'{name}.py'))
        assert comparison_label(cfg, name) == label, name


def _data_cfg(root: str, ann: str, evaluator_ann: str) -> dict:
    return dict(
        test_dataloader=dict(
            dataset=dict(data_root=root, ann_file=ann, data_prefix=dict(img='training/image_2'))
        ),
        test_evaluator=dict(type='MoGDEKittiMetric', ann_file=evaluator_ann),
    )


def test_same_test_data_check() -> None:
    a = evaluation_data_key(_data_cfg('data/kitti/', 'kitti_infos_val.pkl', 'data/kitti/v.pkl'))
    assert a == (
        'data/kitti/kitti_infos_val.pkl',
        'data/kitti/training/image_2',
        'data/kitti/v.pkl',
    )
    b = evaluation_data_key(_data_cfg('data/./kitti', 'kitti_infos_val.pkl', 'data/kitti//v.pkl'))
    check_same_test_data(dict(first=a, second=b))  # the same files, spelled differently
    c = evaluation_data_key(_data_cfg('data/kitti/', 'kitti_infos_train.pkl', 'data/kitti/v.pkl'))
    with pytest.raises(ValueError, match="'first' and 'third'.*test ann_file"):
        check_same_test_data(dict(first=a, second=b, third=c))
    with pytest.raises(ValueError, match='x.py: test_dataloader.dataset has no ann_file'):
        evaluation_data_key(dict(test_dataloader=dict(dataset=dict())), 'x.py')


def test_sigma_list() -> None:
    assert sigma_list([0, 1, 2, 3]) == [0.0, 1.0, 2.0, 3.0]
    assert sigma_list([3, 1, 1.0, 0]) == [0.0, 3.0, 1.0]
    assert sigma_list([2.5]) == [0.0, 2.5]  # the drop needs sigma 0
    for bad in (-1.0, float('nan'), float('inf')):
        with pytest.raises(ValueError, match='sigma'):
            sigma_list([bad])


AP = {
    'base': {
        0.0: {'3D': [10.0, 8.0, 6.0], 'BEV': [20.0, 16.0, 12.0], '2D': [0.0, 0.0, 0.0]},
        3.0: {'3D': [4.0, 3.5, 1.0], 'BEV': [15.0, 10.0, 12.5], '2D': [0.0, 0.0, 0.0]},
    },
    'mogde': {
        0.0: {'3D': [11.0, 9.0, 7.0], 'BEV': [21.0, 17.0, 13.0], '2D': [0.0, 0.0, 0.0]},
        3.0: {'3D': [10.5, 9.0, 6.25], 'BEV': [20.0, 16.0, 12.0], '2D': [0.0, 0.0, 0.0]},
    },
}
MODELS = {
    'base': dict(comparison='baseline + pose aug', config='b.py', checkpoint='b.pth'),
    'mogde': dict(comparison='MoGDE', config='m.py', checkpoint='m.pth', trained_commit='abc'),
}


def test_rows_and_drops() -> None:
    rows = benchmark_rows(AP, MODELS, seed=4)
    assert [(r['model'], r['sigma']) for r in rows] == [
        ('base', 0.0),
        ('base', 3.0),
        ('mogde', 0.0),
        ('mogde', 3.0),
    ]
    assert all(list(r) == column_names() for r in rows)
    base3, mogde3 = rows[1], rows[3]
    # drop = AP at sigma 0 minus AP at sigma, by hand
    assert [base3[f'drop_3d_{d}'] for d in ('easy', 'moderate', 'hard')] == [6.0, 4.5, 5.0]
    assert [base3[f'drop_bev_{d}'] for d in ('easy', 'moderate', 'hard')] == [5.0, 6.0, -0.5]
    assert [mogde3[f'drop_3d_{d}'] for d in ('easy', 'moderate', 'hard')] == [0.5, 0.0, 0.75]
    assert base3['ap_bev_hard'] == 12.5 and mogde3['ap_3d_hard'] == 6.25
    assert all(rows[0][f'drop_{k}'] == 0.0 for k in ('3d_easy', 'bev_hard'))
    assert base3['comparison'] == 'baseline + pose aug' and base3['checkpoint'] == 'b.pth'
    assert base3['seed'] == 4
    with pytest.raises(KeyError, match="'base' has no sigma-0"):
        benchmark_rows({'base': {3.0: AP['base'][3.0]}}, MODELS, 0)


def test_csv_reads_back() -> None:
    rows = benchmark_rows(AP, MODELS, seed=0)
    back = list(csv.DictReader(io.StringIO(rows_to_csv(rows))))
    assert list(back[0]) == column_names() and len(back) == 4
    assert back[1]['model'] == 'base' and float(back[1]['sigma']) == 3.0
    assert float(back[1]['ap_3d_moderate']) == 3.5 and float(back[1]['drop_3d_moderate']) == 4.5
    assert float(back[3]['drop_3d_hard']) == 0.75 and back[3]['config'] == 'm.py'
    assert back[3]['trained_commit'] == 'abc' and back[1]['trained_commit'] == 'not recorded'


def _cells(lines: list[str]) -> list[list[str]]:
    """The cells of every markdown table row."""
    return [[c.strip() for c in line.strip('|').split('|')] for line in lines if line[:1] == '|']


def test_markdown_report() -> None:
    md = rows_to_markdown(benchmark_rows(AP, MODELS, seed=0), seed=0)
    lines = md.splitlines()
    ap_part = _cells(lines[lines.index('## AP40') : lines.index('## Drop from sigma 0')])
    paper_at = next(i for i, line in enumerate(lines) if line.startswith("## The paper's"))
    drop_part = _cells(lines[lines.index('## Drop from sigma 0') : paper_at])
    paper_part = _cells(lines[paper_at:])
    header = ['3D Easy', '3D Mod.', '3D Hard', 'BEV Easy', 'BEV Mod.', 'BEV Hard']
    assert ap_part[0] == ['model', 'comparison', 'sigma', *header]
    base = ['base', 'baseline + pose aug', '3 (large)']
    assert base + ['4.00', '3.50', '1.00', '15.00', '10.00', '12.50'] in ap_part
    assert ['mogde', 'MoGDE', '3 (large)', '0.50', '0.00', '0.75', '1.00', '1.00', '1.00'] in (
        drop_part
    )
    assert not any(row[2] == '0 (none)' for row in drop_part)  # no drop row at sigma 0
    assert ['mogde', 'MoGDE', '`m.py`', '`m.pth`', 'abc'] in _cells(lines)
    assert ['base', 'baseline + pose aug', '`b.py`', '`b.pth`', 'not recorded'] in _cells(lines)
    # the paper's Table 3, 'Large' rows, and Table 2 (a) for sigma 0 (typed from the paper)
    large = '3 (large)'
    paper = [
        [large, 'baseline (w/o MoGDE)', '13.29', '9.60', '8.05', '18.05', '13.34', '11.57'],
        [large, 'MoGDE (w/ MoGDE)', '21.10', '18.35', '16.10', '28.33', '22.98', '22.06'],
        ['0 (none)', 'baseline (w/o MoGDE)', '22.76', '16.46', '13.72', '-', '-', '-'],
    ]
    assert all(row in paper_part for row in paper)
    assert 'NOT reproduced' in md


def test_configs_exist_for_every_project() -> None:
    for project, stem in BASELINES.items():
        for name in (stem, f'{stem}_pose-aug', f'mogde-{stem}', f'mogde-{stem}_pose-aug'):
            assert (PROJECTS / project / 'configs' / f'{name}.py').is_file(), name
    assert sorted(p.name for p in PROJECTS.iterdir() if (p / 'configs').is_dir()) == sorted(
        BASELINES
    ), 'a project without its pose-aug configs'
