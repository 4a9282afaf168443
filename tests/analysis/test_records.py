"""What reports record about their run (mogde_plugin.analysis.records), against the machine
itself: os.cpu_count, os.getloadavg, the platform module, the imported libraries, git."""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import shutil
import subprocess

import mmcv
import mmdet
import mmdet3d
import mmengine
import pytest
import torch

from mogde_plugin.analysis.records import (
    MACHINE_KEYS,
    git_commit,
    git_uncommitted,
    load_average,
    machine_info,
    tool_command,
    write_text,
)
from mogde_plugin.utils.data_paths import repo_root


def test_machine_info_has_every_key_with_real_values() -> None:
    info = machine_info()
    assert tuple(info) == MACHINE_KEYS
    assert info['cpu_count'] == os.cpu_count()
    assert info['python'] == platform.python_version()
    assert info['platform'] == platform.platform()
    versions = dict(torch=torch, mmcv=mmcv, mmengine=mmengine, mmdet=mmdet, mmdet3d=mmdet3d)
    for key, module in versions.items():
        assert info[key] == module.__version__, key
    assert isinstance(info['cpu_model'], str) and info['cpu_model']
    # three non-negative numbers, two decimals each
    assert all(float(v) >= 0 and len(v.split('.')[1]) == 2 for v in info['loadavg_start'].split())
    assert len(info['loadavg_start'].split()) == 3
    stamp = datetime.datetime.strptime(info['date'], '%Y-%m-%d %H:%M UTC')
    now = datetime.datetime.now(datetime.timezone.utc).replace(tzinfo=None)
    assert abs((now - stamp).total_seconds()) < 600


def test_load_average_is_the_os_one() -> None:
    before = os.getloadavg()
    got = [float(v) for v in load_average().split()]
    after = os.getloadavg()
    for g, lo, hi in zip(got, before, after):
        assert min(lo, hi) - 0.01 <= g <= max(lo, hi) + 0.01


def test_git_commit_of_the_checkout_and_outside_one(tmp_path) -> None:
    if shutil.which('git') is None:
        pytest.skip('git is not installed')
    head = subprocess.run(
        ['git', 'rev-parse', 'HEAD'], cwd=repo_root(), capture_output=True, text=True
    )
    if head.returncode != 0:
        pytest.skip('not a git checkout')
    assert git_commit() == head.stdout.strip()
    assert len(git_commit()) == 40
    assert machine_info()['git_commit'] == head.stdout.strip()
    assert git_commit(tmp_path) is None  # a folder outside any checkout


def test_tool_command_round_trips_through_the_shell() -> None:
    argv = ['--out', 'a b.md', '--threads', '1,2']
    text = tool_command('tools/analysis_tools/benchmark.py', argv)
    assert text == "python tools/analysis_tools/benchmark.py --out 'a b.md' --threads 1,2"
    assert shlex.split(text) == ['python', 'tools/analysis_tools/benchmark.py', *argv]


def test_write_text_makes_the_folder(tmp_path) -> None:
    path = write_text(tmp_path / 'a' / 'b' / 'report.md', 'x\n')
    assert path.read_text() == 'x\n' and path == tmp_path / 'a' / 'b' / 'report.md'


def test_git_uncommitted_lists_changed_code_files(tmp_path) -> None:
    """A throw-away repository: clean, then one modified, one untracked and one file outside
    the code folders (not listed)."""
    if shutil.which('git') is None:
        pytest.skip('git is not installed')
    assert git_uncommitted(tmp_path) is None  # not a checkout
    run = dict(cwd=tmp_path, capture_output=True, check=True)
    subprocess.run(['git', 'init', '-q'], **run)
    (tmp_path / 'mogde_plugin').mkdir()
    (tmp_path / 'mogde_plugin' / 'a.py').write_text('x = 1\n')
    (tmp_path / 'notes.txt').write_text('n\n')
    subprocess.run(['git', 'add', '.'], **run)
    subprocess.run(
        ['git', '-c', 'user.name=t', '-c', 'user.email=t@t', 'commit', '-q', '-m', 'c'], **run
    )
    assert git_uncommitted(tmp_path) == []
    (tmp_path / 'mogde_plugin' / 'a.py').write_text('x = 2\n')
    (tmp_path / 'configs').mkdir()
    (tmp_path / 'configs' / 'new.py').write_text('y = 1\n')
    (tmp_path / 'notes.txt').write_text('changed\n')
    assert git_uncommitted(tmp_path) == ['configs/new.py', 'mogde_plugin/a.py']


def test_write_text_is_all_or_nothing(tmp_path, monkeypatch) -> None:
    path = write_text(tmp_path / 'report.json', 'old\n')

    def fail(*args, **kwargs):
        raise OSError('disk full')

    monkeypatch.setattr(os, 'replace', fail)
    with pytest.raises(OSError, match='disk full'):
        write_text(path, 'new\n')
    assert path.read_text() == 'old\n'  # the old content, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ['report.json']  # no temporary left
