"""Bad input to the main command, ``bash tools/demo_kitti_mini.sh``.

The script converts ``demo/data/kitti`` (``create_kitti_infos.py --root demo/data/kitti
--out-dir demo/data/kitti``), trains with ``mim train mmdet3d``, tests with ``mim test mmdet3d``
and draws frame 000008 with ``demo/mono_det_demo.py``. Its own input is the data folder; the
config and the checkpoint are its own (the checkpoint is the one the training just saved), so
the cases that apply are the broken data folder and a broken image at the demo step:

- ``convert_calib_11_numbers``: the conversion of a data folder whose 000008 calib has 11
  numbers in P2 (the script's first step, in this process): refused naming the calib, and the
  info files already in the folder are left as they were;
- ``demo_image_random_bytes``: the demo step on an image of random bytes (in this process);
- ``script``: the script itself, on a copy of the repository layout whose data folder has that
  calib, with ``mim`` replaced by a stub that records any call: the script must stop at the
  conversion with its exit status 2 and its one ``error:`` line (it runs under
  ``set -euo pipefail``, checked to be its first command), train nothing and leave the info
  files as they were. No training runs.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from bad_input import (
    GOOD_FRAME,
    REPO,
    SMOKE_MOGDE,
    Refusal,
    break_frame,
    call_main,
    check_refusal,
    copy_frame,
    only_error_line,
    raised,
)

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.visualization.demo import main as demo_main

SCRIPT = REPO / 'tools' / 'demo_kitti_mini.sh'
CONVERTER = REPO / 'tools' / 'dataset_converters' / 'create_kitti_infos.py'
CASES = ['convert_calib_11_numbers', 'demo_image_random_bytes', 'script']
#: what a previous conversion left in the data folder (must stay as it is)
OLD_INFO = b'an info file of an earlier conversion'


def _data_folder(repo: Path) -> Path:
    """``<repo>/demo/data/kitti`` with frames 000008 (calib with 11 numbers in P2) and 000021,
    and an info file of an earlier conversion."""
    data = repo / 'demo' / 'data' / 'kitti'
    copy_frame(data, '000008', 'train')
    copy_frame(data, GOOD_FRAME, 'val')
    break_frame(data, 'calib_11_numbers')
    (data / 'kitti_infos_train.pkl').write_bytes(OLD_INFO)
    return data


def _run_script(repo: Path, tmp_path: Path) -> tuple[subprocess.CompletedProcess, Path]:
    """The main command on the repository copy ``repo``; ``(the process, mim's call log)``."""
    (repo / 'tools' / 'dataset_converters').mkdir(parents=True)
    shutil.copy(SCRIPT, repo / 'tools' / SCRIPT.name)
    shutil.copy(CONVERTER, repo / 'tools' / 'dataset_converters' / CONVERTER.name)
    stubs, calls = tmp_path / 'bin', tmp_path / 'mim_calls.txt'
    stubs.mkdir()
    (stubs / 'python').symlink_to(sys.executable)
    mim = stubs / 'mim'
    mim.write_text(f'#!/usr/bin/env bash\necho "mim $*" >> {calls}\n')
    mim.chmod(0o755)
    env = dict(os.environ, PATH=f'{stubs}{os.pathsep}{os.environ["PATH"]}')
    env.update(PYTHONWARNINGS='ignore', WORK_DIR=str(tmp_path / 'work'))
    done = subprocess.run(
        ['bash', str(repo / 'tools' / SCRIPT.name)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return done, calls


def _first_command(script: Path) -> str:
    """The first line of ``script`` that is neither blank nor a comment."""
    return next(
        line.strip()
        for line in script.read_text().splitlines()
        if line.strip() and not line.lstrip().startswith('#')
    )


@pytest.mark.parametrize('case', CASES)
def test_bad_input(case: str, tmp_path: Path) -> None:
    repo = tmp_path / 'repo'
    data = _data_folder(repo)
    calib = data / 'training' / 'calib' / '000008.txt'
    names = (str(calib), 'P2 needs 12 values, got 11')
    new_infos = [data / f'kitti_infos_{s}.pkl' for s in ('val', 'trainval')]
    if case == 'convert_calib_11_numbers':
        message = raised(lambda: create_kitti_infos(data, data, progress=False), ValueError)
        refusal = Refusal(message, names, new_infos)
    elif case == 'demo_image_random_bytes':
        image = data / 'training' / 'image_2' / f'{GOOD_FRAME}.png'
        image.write_bytes(os.urandom(2048))
        out = tmp_path / 'work' / f'demo_{GOOD_FRAME}.png'
        good_calib = data / 'training' / 'calib' / f'{GOOD_FRAME}.txt'
        argv = [str(image), str(SMOKE_MOGDE), '--calib', str(good_calib), '--out', str(out)]
        status, stderr = call_main(demo_main, argv)
        refusal = Refusal(only_error_line(stderr), (str(image), 'not a readable image'), (out,))
        refusal = dataclasses.replace(refusal, status=status)
    else:
        assert _first_command(SCRIPT) == 'set -euo pipefail'
        done, calls = _run_script(repo, tmp_path)
        assert not calls.exists(), f'the script went on after the failed conversion: {calls}'
        # the script names its data folder relative to the repository
        names = (str(calib.relative_to(repo)), names[1])
        refusal = Refusal(only_error_line(done.stderr), names, new_infos, done.returncode)
    check_refusal(refusal)
    assert (data / 'kitti_infos_train.pkl').read_bytes() == OLD_INFO
