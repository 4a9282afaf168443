"""Bad input to ``demo/mono_det_demo.py`` (the package's
:func:`mogde_plugin.visualization.demo.main`, run in this process).

Cases that apply, all with exit status 2, one ``error:`` line naming the file or key, and no
picture at ``--out`` (nor a temporary one beside it):

- a missing image, calib, config or checkpoint;
- a calib with 11 numbers in P2 or a non-numeric value;
- an image of an unexpected size (a quarter of the size: the calib's principal point is outside
  it) or of random bytes;
- a checkpoint of another model (mmdet3d's ``init_model`` alone would load it and draw the
  boxes of random weights);
- a config whose ``test_dataloader`` is misspelled (the demo runs the test pipeline).

The command line itself is run once (the checkpoint of another model).

A labelled box beyond the image (the converter's other size check) does not apply: the demo
reads no labels.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from bad_input import (
    FRAME_EXPECTED,
    SMOKE_MOGDE,
    Refusal,
    broken_root,
    call_main,
    check_refusal,
    misspelled_config,
    only_error_line,
    other_model_checkpoint,
    run_tool,
)

from mogde_plugin.visualization.demo import main

TOOL = 'demo/mono_det_demo.py'
FRAME_CASES = (
    'missing_calib',
    'calib_11_numbers',
    'calib_not_a_number',
    'image_quarter_size',
    'image_random_bytes',
    'missing_image',
)
CASES = [
    *FRAME_CASES,
    'missing_config',
    'missing_checkpoint',
    'other_model_checkpoint',
    'misspelled_config_key',
    'command_line',
]


@pytest.mark.parametrize('case', CASES)
def test_bad_input(case: str, tmp_path: Path) -> None:
    out = tmp_path / 'pictures' / 'demo.png'
    root = broken_root(tmp_path, case if case in FRAME_CASES else None)
    image = root / 'training' / 'image_2' / '000008.png'
    calib = root / 'training' / 'calib' / '000008.txt'
    config, checkpoint = SMOKE_MOGDE, tmp_path / 'other_model.pth'
    names: tuple[str, ...] = ()
    if case in FRAME_CASES:
        named = calib if 'calib' in case else image
        names = (str(named), *FRAME_EXPECTED[case])
    elif case == 'missing_config':
        config = tmp_path / 'no_such_config.py'
        names = (str(config), 'not found')
    elif case == 'missing_checkpoint':
        names = (str(checkpoint), 'not found')
    elif case in ('other_model_checkpoint', 'command_line'):
        other_model_checkpoint(checkpoint)
        # the Linear's two weights are unexpected, and none of the detector's is there
        names = (str(checkpoint), 'not a checkpoint of', '2 unexpected (e.g. weight)')
    else:
        other_model_checkpoint(checkpoint)
        config = misspelled_config(SMOKE_MOGDE, tmp_path / 'misspelled.py')
        names = (str(config), "no key 'test_dataloader'", "did you mean 'test_dataloadr'?")
    args = [str(image), str(config), str(checkpoint), '--calib', str(calib), '--out', str(out)]
    if case in FRAME_CASES:
        del args[2]  # without weights: the image and the calib are all that is read
    if case == 'command_line':
        refusal = dataclasses.replace(run_tool(TOOL, *args), names=names, outputs=(out,))
    else:
        status, stderr = call_main(main, args)
        refusal = Refusal(only_error_line(stderr), names, (out,), status)
    check_refusal(refusal)
