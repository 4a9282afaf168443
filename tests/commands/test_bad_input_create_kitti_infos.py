"""Bad input to ``tools/dataset_converters/create_kitti_infos.py`` (the package function
:func:`mogde_plugin.datasets.kitti_converter.create_kitti_infos`).

Cases that apply: a missing file (the calib, the image, the whole ``ImageSets``), a malformed
calib (11 numbers in P2, a non-numeric value), an image of an unexpected size (a quarter of the
size: the principal point is outside it; half the size: the labelled boxes reach beyond it) or
of random bytes, and an info file whose writing fails half-way. Each root holds the broken
frame in ``train`` and an intact frame in ``val``: no info file may be written, not even the
intact split's. The command line is run once (the 11-number calib) for the exit status and its
one stderr line.

Cases that do not apply: a checkpoint (the converter reads none) and a config key (it reads no
config; its options are argparse's, whose errors are argparse's own).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mmengine
import pytest
from bad_input import (
    FRAME_CASES,
    FRAME_EXPECTED,
    Refusal,
    broken_root,
    check_refusal,
    raised,
    run_tool,
)

from mogde_plugin.datasets.kitti_converter import create_kitti_infos

TOOL = 'tools/dataset_converters/create_kitti_infos.py'
CASES = [*FRAME_CASES, 'no_imagesets', 'write_fails', 'command_line']
#: the files a conversion of the two-split root would write
OUTPUTS = ('kitti_infos_train.pkl', 'kitti_infos_val.pkl', 'kitti_infos_trainval.pkl')


def _convert(root: Path, out: Path) -> None:
    create_kitti_infos(root, out, progress=False)


@pytest.mark.parametrize('case', CASES)
def test_bad_input(case: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / 'out'
    outputs = [out / name for name in OUTPUTS]
    if case in FRAME_CASES:
        root = broken_root(tmp_path, case, with_good_frame=True)
        sub = 'calib' if 'calib' in case else 'image_2'
        named = str(root / 'training' / sub / ('000008.txt' if sub == 'calib' else '000008.png'))
        message = raised(
            lambda: _convert(root, out), ValueError if 'missing' not in case else FileNotFoundError
        )
        refusal = Refusal(message, (named, *FRAME_EXPECTED[case]), outputs)
    elif case == 'no_imagesets':
        root = tmp_path / 'nothing_here'
        root.mkdir()
        message = raised(lambda: _convert(root, out), FileNotFoundError)
        refusal = Refusal(message, (str(root / 'ImageSets'), 'train.txt'), outputs)
    elif case == 'write_fails':
        root = broken_root(tmp_path, None, with_good_frame=True)

        def dump_half(obj: object, file: str) -> None:
            Path(file).write_bytes(b'\x80\x04 half a pickle')
            raise OSError(28, 'No space left on device', file)

        monkeypatch.setattr(mmengine, 'dump', dump_half)
        message = raised(lambda: _convert(root, out), OSError)
        # the first split's file failed while being written: it is not there, nor its draft
        refusal = Refusal(message, ('No space left on device',), outputs)
    else:
        root = broken_root(tmp_path, 'calib_11_numbers', with_good_frame=True)
        refusal = run_tool(TOOL, '--root', str(root), '--out-dir', str(out))
        named = str(root / 'training' / 'calib' / '000008.txt')
        refusal = dataclasses.replace(
            refusal, names=(named, 'P2 needs 12 values, got 11'), outputs=outputs
        )
    check_refusal(refusal)
