"""Bad input to ``tools/deployment/export_onnx.py``: the package functions it runs in turn,
:func:`~mogde_plugin.visualization.inputs.build_detector`,
:func:`~mogde_plugin.visualization.inputs.load_camera`,
:func:`~mogde_plugin.visualization.inputs.prepare_sample` and
:func:`mogde_plugin.deployment.export_onnx`.

Cases that apply (no ``.onnx`` file at ``--out`` afterwards, nor a temporary one beside it):

- a missing config, checkpoint, image (``--image``) or calib (``--calib``);
- a calib with 11 numbers in P2 or a non-numeric value;
- an example image of an unexpected size (a quarter: the calib's principal point is outside
  it; the example fixes the graph's input size) or of random bytes;
- a checkpoint of another model;
- a config whose ``test_dataloader`` is misspelled (the example goes through the test
  pipeline);
- an export that fails half-way through writing the graph (the file being written is removed).

The command line is run once (the misspelled config key) for exit status 2 and its one stderr
line. A labelled box beyond the image does not apply: the export reads no labels.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from bad_input import (
    FRAME_EXPECTED,
    SMOKE_MOGDE,
    Refusal,
    broken_root,
    check_refusal,
    misspelled_config,
    other_model_checkpoint,
    raised,
    run_tool,
)

from mogde_plugin.deployment import export_onnx
from mogde_plugin.visualization import build_detector, load_camera, prepare_sample

TOOL = 'tools/deployment/export_onnx.py'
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
    'export_fails',
    'command_line',
]


def _export(config: Path, checkpoint: Path | None, image: Path, calib: Path, out: Path) -> None:
    """What the tool does, step by step."""
    model = build_detector(config, checkpoint)
    data = prepare_sample(model, image, load_camera(calib))
    img = data['inputs']['imgs']
    cam2img = torch.as_tensor(data['data_samples'][0].metainfo['input_cam2img'])[None, :3]
    export_onnx(model, out, img, cam2img.float())


@pytest.mark.parametrize('case', CASES)
def test_bad_input(case: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / 'graphs' / 'model.onnx'
    root = broken_root(tmp_path, case if case in FRAME_CASES else None)
    image = root / 'training' / 'image_2' / '000008.png'
    calib = root / 'training' / 'calib' / '000008.txt'
    config, checkpoint = SMOKE_MOGDE, None
    if case in FRAME_CASES:
        named = calib if 'calib' in case else image
        error = FileNotFoundError if case.startswith('missing') else ValueError
        message = raised(lambda: _export(config, checkpoint, image, calib, out), error)
        refusal = Refusal(message, (str(named), *FRAME_EXPECTED[case]), (out,))
    elif case in ('missing_config', 'missing_checkpoint'):
        if case == 'missing_config':
            config = named = tmp_path / 'no_such_config.py'
        else:
            checkpoint = named = tmp_path / 'no_such_weights.pth'
        message = raised(lambda: _export(config, checkpoint, image, calib, out), FileNotFoundError)
        refusal = Refusal(message, (str(named), 'not found'), (out,))
    elif case == 'other_model_checkpoint':
        checkpoint = other_model_checkpoint(tmp_path / 'other_model.pth')
        message = raised(lambda: _export(config, checkpoint, image, calib, out), ValueError)
        names = (str(checkpoint), 'not a checkpoint of', '2 unexpected (e.g. weight)')
        refusal = Refusal(message, names, (out,))
    elif case == 'misspelled_config_key':
        config = misspelled_config(SMOKE_MOGDE, tmp_path / 'misspelled.py')
        message = raised(lambda: _export(config, checkpoint, image, calib, out), KeyError)
        names = (str(config), "no key 'test_dataloader'", "did you mean 'test_dataloadr'?")
        refusal = Refusal(message, names, (out,))
    elif case == 'export_fails':

        def export_half(model: object, args: object, f: str, **kwargs: object) -> None:
            Path(f).write_bytes(b'\x08\x07 half a graph')
            raise RuntimeError('the exporter stopped half-way')

        monkeypatch.setattr(torch.onnx, 'export', export_half)
        message = raised(lambda: _export(config, checkpoint, image, calib, out), RuntimeError)
        refusal = Refusal(message, ('half-way',), (out,))
    else:
        config = misspelled_config(SMOKE_MOGDE, tmp_path / 'misspelled.py')
        args = [str(config), '--out', str(out), '--image', str(image), '--calib', str(calib)]
        names = (str(config), "no key 'test_dataloader'", "did you mean 'test_dataloadr'?")
        refusal = dataclasses.replace(run_tool(TOOL, *args), names=names, outputs=(out,))
    check_refusal(refusal)
