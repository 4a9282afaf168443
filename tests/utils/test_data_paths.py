"""The data resolver: MOGDE_DATA, then ../shared beside the checkout, then the embedded frames."""

from __future__ import annotations

import argparse
import tarfile
from pathlib import Path

import pytest

from mogde_plugin.utils import data_paths

REPO = Path(__file__).resolve().parents[2]


def _label(folder: Path, name: str = '000000.txt') -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text('Car 0.00 0 0.0 0 0 10 10 1.5 1.6 3.9 1.0 1.7 20.0 0.1\n')


def test_environment_variable_comes_first(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv('MOGDE_DATA', str(tmp_path))
    assert data_paths.shared_root() == tmp_path
    # nothing there: None for both sets, the embedded frames as the KITTI root
    assert data_paths.kitti_mini_root() is None and data_paths.kitti_labels_dir() is None
    assert data_paths.kitti_root() == REPO / 'demo' / 'data' / 'kitti'
    assert (data_paths.kitti_root() / 'training' / 'label_2' / '000008.txt').is_file()
    # a kitti_mini folder without training/ is not the set
    (tmp_path / 'kitti_mini' / 'ImageSets').mkdir(parents=True)
    assert data_paths.kitti_mini_root() is None
    (tmp_path / 'kitti_mini' / 'training').mkdir()
    assert data_paths.kitti_mini_root() == tmp_path / 'kitti_mini' == data_paths.kitti_root()
    assert 'kitti_mini: ' + str(tmp_path / 'kitti_mini') in data_paths.describe()


@pytest.mark.parametrize('layout', ['files', 'label_2', 'training/label_2', 'tar.gz', 'tgz'])
def test_label_layouts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, layout: str):
    monkeypatch.setenv('MOGDE_DATA', str(tmp_path))
    labels = tmp_path / 'kitti_labels'
    labels.mkdir()
    (labels / 'README.md').write_text('not a label file\n')
    assert data_paths.kitti_labels_dir() is None
    if layout in ('tar.gz', 'tgz'):
        _label(tmp_path / 'src')
        with tarfile.open(labels / f'labels.{layout}', 'w:gz') as tar:
            tar.add(tmp_path / 'src' / '000000.txt', 'training/label_2/000000.txt')
    else:
        _label(labels if layout == 'files' else labels / layout)
    assert data_paths.kitti_labels_dir() == labels


def test_bad_environment_variable_is_an_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv('MOGDE_DATA', str(tmp_path / 'typo'))
    with pytest.raises(FileNotFoundError, match=r"MOGDE_DATA='.*typo' is not a directory"):
        data_paths.kitti_mini_root()


def test_shared_beside_the_checkout(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv('MOGDE_DATA', raising=False)
    beside = REPO.parent / 'shared'
    assert data_paths.repo_root() == REPO
    assert data_paths.shared_root() == (beside if beside.is_dir() else None)


def test_require_names_the_option_and_where_it_looked(tmp_path: Path, monkeypatch):
    monkeypatch.setenv('MOGDE_DATA', str(tmp_path))
    assert data_paths.require(tmp_path, '--root', 'x') == tmp_path
    with pytest.raises(FileNotFoundError) as exc:
        data_paths.require(None, '--label-dir', 'the KITTI label files')
    msg = str(exc.value)
    assert msg.startswith('--label-dir: not given, and the KITTI label files were not found')
    assert 'kitti_labels: not found' in msg and 'MOGDE_DATA' in msg


def test_kitti_mini_root_argument(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """``--root`` defaults to kitti_mini where there is one, else it must be given."""
    monkeypatch.setenv('MOGDE_DATA', str(tmp_path))
    (tmp_path / 'kitti_mini' / 'training').mkdir(parents=True)
    parser = argparse.ArgumentParser()
    data_paths.add_kitti_mini_root_argument(parser, 'a KITTI root')
    assert parser.parse_args([]).root == str(tmp_path / 'kitti_mini')
    assert parser.parse_args(['--root', 'elsewhere']).root == 'elsewhere'
    monkeypatch.setenv('MOGDE_DATA', str(tmp_path / 'kitti_mini'))  # holds no kitti_mini/
    parser = argparse.ArgumentParser()
    data_paths.add_kitti_mini_root_argument(parser, 'a KITTI root')
    with pytest.raises(SystemExit) as exc:
        parser.parse_args([])
    assert exc.value.code == 2
    assert parser.parse_args(['--root', 'r']).root == 'r'
