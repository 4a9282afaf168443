"""Bad input to ``tools/dataset_converters/make_synthetic_kitti.py`` (the package function
:func:`mogde_plugin.datasets.synthetic_kitti.write_synthetic_kitti`).

Cases that apply: the ``--calib`` file missing, with 11 numbers in P2 or a non-numeric value;
the image beside the calib (``../image_2/<stem>.png``, whose size the P2 is rescaled from) of an
unexpected size or of random bytes; the ``--label-dir`` missing or holding a label with a
non-numeric field. Every one is refused before anything is written: the output root does not
exist afterwards. The command line is run once (the 11-number calib).

Cases that do not apply: a checkpoint and a config key (the tool reads neither); an image of
the data set (the tool renders the images, it reads none but the one beside the calib).
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
from bad_input import (
    EMBEDDED,
    FRAME_EXPECTED,
    Refusal,
    broken_root,
    check_refusal,
    raised,
    run_tool,
)

from mogde_plugin.datasets.synthetic_kitti import write_synthetic_kitti

TOOL = 'tools/dataset_converters/make_synthetic_kitti.py'
CALIB_CASES = (
    'missing_calib',
    'calib_11_numbers',
    'calib_not_a_number',
    'image_quarter_size',
    'image_random_bytes',
)
CASES = [*CALIB_CASES, 'missing_label_dir', 'label_not_a_number', 'command_line']


def _labels(tmp_path: Path, broken: bool) -> Path:
    """A label folder: the six embedded label files, the first one broken if asked."""
    folder = tmp_path / 'labels'
    shutil.copytree(EMBEDDED / 'training' / 'label_2', folder)
    if broken:
        label = folder / '000008.txt'
        lines = label.read_text().splitlines()
        fields = lines[1].split()
        fields[9] = 'abc'  # the width of the second object
        lines[1] = ' '.join(fields)
        label.write_text('\n'.join(lines) + '\n')
    return folder


@pytest.mark.parametrize('case', CASES)
def test_bad_input(case: str, tmp_path: Path) -> None:
    out = tmp_path / 'synthetic'
    labels = _labels(tmp_path, broken=case == 'label_not_a_number')
    root = broken_root(tmp_path, case if case in CALIB_CASES else None)
    calib = root / 'training' / 'calib' / '000008.txt'
    image = root / 'training' / 'image_2' / '000008.png'

    def render(label_dir: Path = labels) -> None:
        write_synthetic_kitti(out, 2, 0, label_dir=label_dir, calib_file=calib, progress=False)

    if case in CALIB_CASES:
        error = FileNotFoundError if case.startswith('missing') else ValueError
        named = str(calib) if 'calib' in case else str(image)
        refusal = Refusal(raised(render, error), (named, *FRAME_EXPECTED[case]), (out,))
    elif case == 'missing_label_dir':
        missing = tmp_path / 'no_labels'
        message = raised(lambda: render(missing), FileNotFoundError)
        refusal = Refusal(message, (str(missing), 'not found'), (out,))
    elif case == 'label_not_a_number':
        message = raised(render, ValueError)
        refusal = Refusal(
            message, (str(labels / '000008.txt'), 'line 2', "'abc' is not a number"), (out,)
        )
    else:
        broken = broken_root(tmp_path / 'cli', 'calib_11_numbers')
        bad_calib = broken / 'training' / 'calib' / '000008.txt'
        refusal = run_tool(
            TOOL, '--out', str(out), '--num', '2', '--label-dir', str(labels),
            '--calib', str(bad_calib), '--no-progress',
        )  # fmt: skip
        refusal = dataclasses.replace(
            refusal, names=(str(bad_calib), 'P2 needs 12 values, got 11'), outputs=(out,)
        )
    check_refusal(refusal)
