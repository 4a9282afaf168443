"""A comparison is fair by construction: same settings outside MoGDE, same samples and draws.

- `config_pairs`: the project's SMOKE synthetic pair passes; a planted optimiser or neck change,
  and configs of two detectors, are named key by key.
- `draw_record`: hand-built sample metainfo; the hook's record and its comparison.
- The overfit run refuses two detectors before training, records the draws of a real run and
  stops a run whose draws differ from the first run's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from data_helpers import EMBEDDED
from mmdet3d.structures import Det3DDataSample
from mmengine.config import Config

from mogde_plugin.analysis.config_pairs import (
    comparison_differences,
    config_pair_differences,
    outside_mogde_differences,
)
from mogde_plugin.analysis.draw_record import DrawRecordHook, draw_differences, sample_draws
from mogde_plugin.analysis.overfit_run import (
    OverfitSettings,
    build_config,
    make_data_root,
    parse_also_score,
    run_config,
    run_overfit,
)
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
SMOKE = REPO / 'projects' / 'SMOKE' / 'configs'
SYN_BASE = SMOKE / 'smoke_r18-w32_dlaneck-nodcn_gn-all_1xb4-2000i_synthetic-kitti.py'
SYN_MOGDE = SMOKE / 'mogde-smoke_r18-w32_dlaneck-nodcn_gn-all_1xb4-2000i_synthetic-kitti.py'
MINI_BASE = SMOKE / 'smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
MINI_MOGDE = SMOKE / 'mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
GUPNET_MOGDE = (
    REPO
    / 'projects'
    / 'GUPNet'
    / 'configs'
    / 'mogde-gupnet_dla34_dlaneck-nodcn_bn_1xb2-2e_kitti-mini-cpu.py'
)


@pytest.fixture(scope='module')
def pair() -> tuple[Config, Config]:
    return Config.fromfile(str(SYN_BASE)), Config.fromfile(str(SYN_MOGDE))


def test_pair_differences(pair) -> None:
    base, mogde = pair
    assert config_pair_differences(base, mogde) == []
    assert config_pair_differences(mogde, base) == [
        'the baseline is a MoGDE detector (it has a gde)',
        'the +MoGDE config is not a MoGDE detector (MoGDEMono3D with a gde)',
    ]
    changed = mogde.copy()
    changed.optim_wrapper = dict(changed.optim_wrapper, clip_grad=None)
    changed.model = dict(changed.model, neck=dict(changed.model.neck, use_dcn=True))
    assert config_pair_differences(base, changed) == ['optim_wrapper differs', 'model.neck differs']
    assert outside_mogde_differences(base, changed) == [
        'optim_wrapper differs',
        'model.neck differs',
    ]
    assert comparison_differences([base, mogde, changed], ['b', 'm', 'c']) == [
        'c: optim_wrapper differs from b',
        'c: model.neck differs from b',
    ]
    with pytest.raises(ValueError, match='3 configs but 2 names'):
        comparison_differences([base, mogde, changed], ['b', 'm'])


def test_two_detectors_are_not_a_comparison() -> None:
    smoke, gupnet = Config.fromfile(str(MINI_BASE)), Config.fromfile(str(GUPNET_MOGDE))
    why = outside_mogde_differences(smoke, gupnet)
    # GUPNet's recipe has its own pipeline, optimiser and head: each is named
    for key in ('train_dataloader', 'optim_wrapper', 'model.bbox_head differs'):
        assert any(line.startswith(key) for line in why), (key, why)


def _sample(idx: int, flip: bool, warp: np.ndarray) -> Det3DDataSample:
    s = Det3DDataSample()
    s.set_metainfo(dict(sample_idx=idx, flip=flip, img_warp=warp, img_path=f'{idx:06d}.png'))
    return s


def test_sample_draws_hand_worked() -> None:
    warp = np.array([[0.25, 0.0, 1.0 / 3.0], [0.0, 0.25, 0.0], [0.0, 0.0, 1.0]])
    draws = sample_draws(_sample(7, True, warp).metainfo)
    # img_path is not a draw; the float 1/3 is kept to six decimals
    assert draws == dict(
        sample_idx=7,
        flip=True,
        img_warp=[[0.25, 0.0, 0.333333], [0.0, 0.25, 0.0], [0.0, 0.0, 1.0]],
    )
    same = sample_draws(_sample(7, True, warp + 1e-9).metainfo)
    assert draw_differences([[draws]], [[same]]) == []
    other = sample_draws(_sample(7, False, warp).metainfo)
    assert draw_differences([[draws]], [[other]]) == ['iteration 0, sample 0: flip True != False']
    assert draw_differences([[draws, draws]], [[draws]]) == ['iteration 0: 2 samples != 1']


def test_hook_records_and_stops_on_a_difference() -> None:
    eye = np.eye(3)
    batches = [dict(data_samples=[_sample(i, i % 2 == 1, eye)]) for i in range(4)]
    first = DrawRecordHook(num_iters=3)
    for i, batch in enumerate(batches):
        first.before_train_iter(None, i, batch)
    assert [[d['sample_idx'] for d in b] for b in first.record] == [[0], [1], [2]]  # 3 kept
    same = DrawRecordHook(num_iters=3, reference=first.record, name='twin')
    for i, batch in enumerate(batches):
        same.before_train_iter(None, i, batch)
    same.after_train(None)  # equal: no error
    shifted = DrawRecordHook(num_iters=3, reference=first.record, name='twin')
    shifted.before_train_iter(None, 0, batches[1])
    shifted.before_train_iter(None, 1, batches[0])
    with pytest.raises(RuntimeError, match=r'twin does not train on .*sample_idx 0 != 1'):
        shifted.before_train_iter(None, 2, batches[2])
    short = DrawRecordHook(num_iters=3, reference=first.record, name='short')
    short.before_train_iter(None, 0, batches[0])
    with pytest.raises(RuntimeError, match='3 recorded iterations != 1'):
        short.after_train(None)


def test_parse_also_score() -> None:
    assert parse_also_score('adjust_locations=False') == ('adjust_locations', False)
    assert parse_also_score(' score_thr = 0.3') == ('score_thr', 0.3)
    assert parse_also_score('mode=fast') == ('mode', 'fast')
    with pytest.raises(ValueError, match='expected KEY=VALUE'):
        parse_also_score('adjust_locations')


def test_overfit_run_refuses_two_detectors(tmp_path: Path) -> None:
    settings = OverfitSettings(
        configs=(MINI_BASE, GUPNET_MOGDE),
        root=EMBEDDED,
        frames=('000038',),
        iters=1,
        img_scale=(128, 64),
        work_dir=tmp_path,
    )
    with pytest.raises(
        ValueError, match=r'outside the MoGDE parts.*mogde-gupnet: .*model\.bbox_head'
    ):
        run_overfit(settings)
    assert not list(tmp_path.glob('*_*/*'))  # refused before any run wrote a log


def test_overfit_run_records_draws_and_refuses_other_ones(tmp_path: Path) -> None:
    """One SMOKE iteration on embedded frame 000038 (the only sample: id 0, no flip in the
    overfit run), then the same run against a reference that saw sample 5."""
    data = make_data_root(['000038'], EMBEDDED, tmp_path / 'data')

    def cfg(i: int) -> Config:
        return build_config(MINI_BASE, data, tmp_path / f'{i}_run', 1, (128, 64), None, 0)

    run, _ = run_config('smoke', MINI_BASE, cfg(0), 0, draw_iters=4)
    assert len(run['draws']) == 1  # one iteration, fewer than draw_iters
    (batch,) = run['draws']
    assert [d['sample_idx'] for d in batch] == [0, 0]  # batch 2 of the one frame
    assert all(d.get('flip', False) is False for d in batch)
    other = [[dict(d, sample_idx=5) for d in batch]]
    with pytest.raises(RuntimeError, match='sample_idx 5 != 0'):
        run_config('again', MINI_BASE, cfg(1), 0, draw_iters=4, reference_draws=other)


def test_synthetic_benchmark_refuses_trainings_with_other_draws() -> None:
    """The synthetic benchmark's check of its two trainings' records (the records as
    `DrawRecordHook` makes them: per iteration, per sample)."""
    from mogde_plugin.analysis.synthetic_run import check_same_draws

    first = [[dict(sample_idx=0, flip=False)], [dict(sample_idx=3, flip=True)]]
    check_same_draws({'smoke': first, 'mogde-smoke': [list(b) for b in first]})
    check_same_draws({'smoke': first, 'mogde-smoke': None})  # reused, unrecorded: not compared
    flipped = [[dict(sample_idx=0, flip=False)], [dict(sample_idx=3, flip=False)]]
    with pytest.raises(RuntimeError, match=r'mogde-smoke did not train .* of smoke: iteration 1'):
        check_same_draws({'smoke': first, 'mogde-smoke': flipped})
    with pytest.raises(RuntimeError, match='2 recorded iterations != 1'):
        check_same_draws({'smoke': first, 'mogde-smoke': first[:1]})


def test_overfit_run_also_scores_under_a_head_setting(tmp_path: Path) -> None:
    """One SMOKE iteration scored again with ``topK=5`` (a key of SMOKE's test_cfg): a second
    AFTER stage with the same figures, at most 5 detections on the one frame; an unknown key
    stops the run before its first iteration."""
    data = make_data_root(['000038'], EMBEDDED, tmp_path / 'data')
    cfg = build_config(MINI_BASE, data, tmp_path / '0_run', 1, (128, 64), None, 0)
    run, _ = run_config('smoke', MINI_BASE, cfg, 0, also_score=(('topK', 5),))
    (tag,) = run['also_scored']
    assert tag == 'after:topK=5'
    assert set(run['also_scored'][tag]) == set(run['after'])
    assert run['also_scored'][tag]['num_detections'] <= 5
    bad = build_config(MINI_BASE, data, tmp_path / '1_run', 1, (128, 64), None, 0)
    with pytest.raises(KeyError, match='also_score nope: not a test setting'):
        run_config('smoke', MINI_BASE, bad, 0, also_score=(('nope', 1),))
    assert not (tmp_path / '1_run' / 'epoch_1.pth').exists()
