"""Broken inputs for the bad-input tests of every command, and the checks they all make.

The inputs are copies of an embedded KITTI frame (``demo/data/kitti/training``, frame
``000008``: 1242x375, P2 principal point (609.6, 172.9), labelled 2D boxes up to x2 = 1241)
broken one way each (:data:`FRAME_CASES`), a checkpoint of another model (a
``torch.nn.Linear(4, 2)`` saved in mmengine's ``{'meta': ..., 'state_dict': ...}`` layout:
two weights, ``weight`` and ``bias``; also with a ``meta['cfg']`` that claims a detector's
config), and a copy of a config with one top-level key misspelled.

A refusal is checked by :func:`check_refusal`: the message is one line and names the file or key
and what was expected, the exit status is 2 where a command line ran, and the outputs do not
exist afterwards, nor any temporary file beside them. :func:`run_tool` runs a tool in a
subprocess (each command's one subprocess case) and :func:`error_line` reads its one ``error:``
line.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import cv2
import numpy as np
import torch

from mogde_plugin.utils.data_paths import embedded_kitti_root, repo_root

REPO = repo_root()
EMBEDDED = embedded_kitti_root()
#: the frame that is broken
FRAME = '000008'
#: a second, intact frame (the other split of a two-split root)
GOOD_FRAME = '000021'
#: a small baseline and its +MoGDE twin (SMOKE, DLA-34 without DCN, 320x96 input)
SMOKE_BASE = (
    REPO / 'projects/SMOKE/configs/smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
)
SMOKE_MOGDE = (
    REPO / 'projects/SMOKE/configs/mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
)
#: a quarter of KITTI's 1242x375: frame 000008's principal point (609.6, 172.9) is outside it
QUARTER_SIZE = (310, 93)
#: half of KITTI's size: the principal point is inside, the labelled boxes reach beyond it
HALF_SIZE = (621, 187)
#: the ways a frame is broken (:func:`break_frame`)
FRAME_CASES = (
    'missing_calib',
    'calib_11_numbers',
    'calib_not_a_number',
    'image_quarter_size',
    'image_half_size',
    'image_random_bytes',
    'missing_image',
)
#: what the message of each frame case must say besides the file name (hand-written from the
#: KITTI format: P2 is 3x4, so 12 numbers; the sizes are the ones the copies are resized to)
FRAME_EXPECTED = {
    'missing_calib': ('not found',),
    'calib_11_numbers': ('P2 needs 12 values, got 11', 'line 3'),
    'calib_not_a_number': ("'abc' is not a number", 'line 3'),
    'image_quarter_size': ('310x93', 'principal point'),
    'image_half_size': ('621x187', '2D box'),
    'image_random_bytes': ('not a readable image',),
    'missing_image': ('not found',),
}


def copy_frame(root: Path, frame: str = FRAME, split: str = 'train') -> None:
    """Copy the calib, image and label of an embedded frame into the KITTI root ``root`` and
    list it in ``ImageSets/<split>.txt``."""
    for sub, ext in (('calib', 'txt'), ('image_2', 'png'), ('label_2', 'txt')):
        (root / 'training' / sub).mkdir(parents=True, exist_ok=True)
        shutil.copy(EMBEDDED / 'training' / sub / f'{frame}.{ext}', root / 'training' / sub)
    (root / 'ImageSets').mkdir(parents=True, exist_ok=True)
    listing = root / 'ImageSets' / f'{split}.txt'
    listing.write_text((listing.read_text() if listing.exists() else '') + f'{frame}\n')


def break_frame(root: Path, case: str, frame: str = FRAME) -> Path:
    """Break one frame of the KITTI root ``root`` as :data:`FRAME_CASES` names.

    Returns:
        the file the error must name (the calib or the image).
    """
    calib = root / 'training' / 'calib' / f'{frame}.txt'
    image = root / 'training' / 'image_2' / f'{frame}.png'
    lines = calib.read_text().splitlines()
    p2 = next(i for i, line in enumerate(lines) if line.startswith('P2:'))
    if case == 'missing_calib':
        calib.unlink()
        return calib
    if case == 'calib_11_numbers':
        lines[p2] = lines[p2].rsplit(' ', 1)[0]
        calib.write_text('\n'.join(lines) + '\n')
        return calib
    if case == 'calib_not_a_number':
        fields = lines[p2].split()
        fields[3] = 'abc'  # the principal point's x
        lines[p2] = ' '.join(fields)
        calib.write_text('\n'.join(lines) + '\n')
        return calib
    if case in ('image_quarter_size', 'image_half_size'):
        size = QUARTER_SIZE if case == 'image_quarter_size' else HALF_SIZE
        cv2.imwrite(str(image), cv2.resize(cv2.imread(str(image)), size))
        return image
    if case == 'image_random_bytes':
        image.write_bytes(np.random.default_rng(0).bytes(4096))
        return image
    if case == 'missing_image':
        image.unlink()
        return image
    raise ValueError(f'unknown frame case {case!r}')


def broken_root(tmp_path: Path, case: Optional[str], with_good_frame: bool = False) -> Path:
    """A KITTI root holding frame :data:`FRAME` (``train``), broken by ``case`` (None: intact),
    and, with ``with_good_frame``, the intact frame :data:`GOOD_FRAME` as ``val``."""
    root = tmp_path / 'kitti'
    copy_frame(root, FRAME, 'train')
    if with_good_frame:
        copy_frame(root, GOOD_FRAME, 'val')
    if case is not None:
        break_frame(root, case)
    return root


def other_model_checkpoint(path: Path) -> Path:
    """A checkpoint of another model: ``torch.nn.Linear(4, 2)`` (weights ``weight``, ``bias``)
    in mmengine's layout."""
    torch.manual_seed(0)
    state = torch.nn.Linear(4, 2).state_dict()
    torch.save({'meta': {'epoch': 1, 'iter': 1}, 'state_dict': state}, path)
    return path


def linear_with_training_config(config: Path, path: Path) -> Path:
    """The weights of ``torch.nn.Linear(4, 2)`` in a checkpoint whose meta says it was trained
    from ``config`` (``meta['cfg']``, the config's text, as mmengine's Runner saves it)."""
    from mmengine.config import Config

    torch.manual_seed(0)
    state = torch.nn.Linear(4, 2).state_dict()
    meta = {'cfg': Config.fromfile(str(config)).pretty_text, 'epoch': 1, 'iter': 1}
    torch.save({'meta': meta, 'state_dict': state}, path)
    return path


def misspelled_config(
    config: Path, path: Path, key: str = 'test_dataloader', typo: str = 'test_dataloadr'
) -> Path:
    """``config`` flattened into one file with the top-level ``key`` renamed ``typo``."""
    from mmengine.config import Config

    data = Config.fromfile(str(config)).to_dict()
    data[typo] = data.pop(key)
    Config(data).dump(str(path))
    return path


def flattened_config(config: Path, path: Path) -> Path:
    """``config`` flattened into one file, unchanged (the twin of a `misspelled_config`)."""
    from mmengine.config import Config

    Config(Config.fromfile(str(config)).to_dict()).dump(str(path))
    return path


@dataclass
class Refusal:
    """What a command did with a bad input.

    Attributes:
        message: the error it gave (the exception's text, or the ``error:`` line without the
            prefix).
        names: what the message must contain: the file name or key, and what was expected.
        outputs: files or folders that must not exist afterwards.
        status: the exit status, where a command line ran (else None).
    """

    message: str
    names: Sequence[str]
    outputs: Sequence[Path] = field(default_factory=tuple)
    status: Optional[int] = None


def temporary_files(folder: Path) -> list[str]:
    """Names in ``folder`` that look like a temporary output (``.tmp`` in them)."""
    return sorted(p.name for p in folder.iterdir() if '.tmp' in p.name) if folder.is_dir() else []


def check_refusal(refusal: Refusal) -> None:
    """The checks of every bad-input case (module docstring)."""
    message = refusal.message
    assert message.strip(), 'no error message'
    assert '\n' not in message.strip(), f'not one line: {message!r}'
    assert 'Traceback' not in message
    for name in refusal.names:
        assert name in message, f'{name!r} not in {message!r}'
    if refusal.status is not None:
        assert refusal.status == 2, f'exit status {refusal.status}: {message}'
    for out in refusal.outputs:
        assert not out.exists(), f'{out} was written'
        assert temporary_files(out.parent) == [], f'temporary files left in {out.parent}'


def raised(call: Callable[[], Any], error: type[BaseException]) -> str:
    """The text of the ``error`` that ``call()`` raises (fails if it raises nothing)."""
    try:
        call()
    except error as err:
        return str(err)
    raise AssertionError(f'{call} raised no {error.__name__}')


def call_main(main: Callable[[list[str]], int], argv: Sequence[str]) -> tuple[int, str]:
    """``main(argv)`` in this process: ``(exit status, stderr)``."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(list(argv))
    return status, err.getvalue()


def only_error_line(stderr: str) -> str:
    """The one line of ``stderr``, without its ``error: `` prefix; fails on anything else
    (another line, a traceback)."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith('error: '), f'stderr: {stderr[-3000:]}'
    return lines[0][len('error: ') :]


def run_tool(tool: str, *args: str, cwd: Path = REPO, timeout: int = 300) -> Refusal:
    """Run ``python <tool> <args>`` (a path relative to the repository) in a subprocess.

    Returns:
        a `Refusal` with the exit status and the ``error:`` line (:func:`only_error_line`);
        the caller adds the names and outputs.
    """
    env = dict(os.environ, OMP_NUM_THREADS='1', PYTHONWARNINGS='ignore')
    done = subprocess.run(
        [sys.executable, str(REPO / tool), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return Refusal(only_error_line(done.stderr), (), (), done.returncode)
