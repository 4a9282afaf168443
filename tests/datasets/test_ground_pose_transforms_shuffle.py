"""ShuffledGroundPose: each sample gets the pose of the sample ``offset`` on (hand-made infos)."""

from __future__ import annotations

from pathlib import Path

import mmengine
import pytest

from mogde_plugin.datasets.transforms import ShuffledGroundPose


def _infos(path: Path, n: int = 3) -> Path:
    data = [
        dict(sample_idx=10 + k, ground_pose=dict(pitch=0.1 * k, roll=-0.2 * k, height=1.6 + k))
        for k in range(n)
    ]
    mmengine.dump(dict(metainfo={}, data_list=data), str(path))
    return path


def test_each_sample_gets_the_next_ones_pose(tmp_path: Path) -> None:
    shuffle = ShuffledGroundPose(str(_infos(tmp_path / 'infos.pkl')))
    out = [
        shuffle(dict(sample_idx=i, ground_pose=dict(pitch=9.0)))['ground_pose']
        for i in (10, 11, 12)
    ]
    # 10 <- 11, 11 <- 12, 12 <- 10: the poses of sample k = 1, 2, 0
    assert [p['height'] for p in out] == pytest.approx([2.6, 3.6, 1.6])
    assert out[0]['pitch'] == pytest.approx(0.1) and out[2]['roll'] == pytest.approx(0.0)
    two = ShuffledGroundPose(str(_infos(tmp_path / 'infos.pkl')), offset=2)
    assert two(dict(sample_idx=10))['ground_pose_shuffled_from'] == 12


def test_refuses_what_cannot_be_shuffled(tmp_path: Path) -> None:
    infos = _infos(tmp_path / 'infos.pkl')
    with pytest.raises(ValueError, match='its own pose'):
        ShuffledGroundPose(str(infos), offset=3)
    with pytest.raises(ValueError, match='>= 2 samples'):
        ShuffledGroundPose(str(_infos(tmp_path / 'one.pkl', n=1)))
    with pytest.raises(FileNotFoundError, match='missing.pkl'):
        ShuffledGroundPose(str(tmp_path / 'missing.pkl'))
    with pytest.raises(KeyError, match='sample 99'):
        ShuffledGroundPose(str(infos))(dict(sample_idx=99))
