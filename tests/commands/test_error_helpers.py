"""The helpers every command's bad-input handling rests on, on hand-made inputs:
:mod:`mogde_plugin.utils.command_line` (one error line, exit status 2),
:mod:`mogde_plugin.utils.atomic_output` (whole files or none),
:mod:`mogde_plugin.utils.config_checks` (keys and overrides),
:mod:`mogde_plugin.utils.checkpoint` (a checkpoint of the model or an error) and
:func:`mogde_plugin.datasets.kitti_io.check_image_size`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from mmengine.config import Config

from mogde_plugin.datasets.kitti_io import KittiFormatError, check_image_size
from mogde_plugin.utils.atomic_output import atomic_output
from mogde_plugin.utils.checkpoint import check_checkpoint_matches, read_checkpoint
from mogde_plugin.utils.command_line import TRACEBACK_ENV, error_message, run_command
from mogde_plugin.utils.config_checks import (
    ConfigKeyError,
    check_cfg_options,
    require_config_keys,
)


def test_run_command_turns_bad_input_into_one_line_and_status_2(
    capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    def missing(argv: object) -> int:
        raise FileNotFoundError('config not found: a.py')

    def key(argv: object) -> int:
        raise KeyError('Detector3000 is not in the model registry')

    def two_lines(argv: object) -> int:
        raise ValueError('a.txt: bad\n  expected 12 values')

    def bug(argv: object) -> int:
        raise RuntimeError('a bug keeps its traceback')

    assert run_command(missing) == 2
    assert capsys.readouterr().err == 'error: config not found: a.py\n'
    assert run_command(key) == 2  # unquoted, unlike str(KeyError(...))
    assert capsys.readouterr().err == 'error: Detector3000 is not in the model registry\n'
    assert run_command(two_lines) == 2
    assert capsys.readouterr().err == 'error: a.txt: bad; expected 12 values\n'
    assert run_command(lambda argv: None) == 0 and run_command(lambda argv: 1) == 1
    with pytest.raises(RuntimeError):
        run_command(bug)
    monkeypatch.setenv(TRACEBACK_ENV, '1')
    with pytest.raises(FileNotFoundError):
        run_command(missing)
    assert error_message(ConfigKeyError("c.py: no key 'model'")) == "c.py: no key 'model'"


def test_atomic_output_is_whole_or_nothing(tmp_path: Path) -> None:
    out = tmp_path / 'sub' / 'report.md'
    with atomic_output(out) as tmp:
        assert tmp.parent == out.parent and tmp.suffix == '.md' and tmp.name.startswith('.')
        tmp.write_text('first')
    assert out.read_text() == 'first'
    with pytest.raises(OSError, match='disk full'), atomic_output(out) as tmp:
        tmp.write_text('half of the sec')
        raise OSError('disk full')
    assert out.read_text() == 'first'  # the earlier file, untouched
    with pytest.raises(FileNotFoundError, match='nothing was written'), atomic_output(out):
        pass
    assert sorted(p.name for p in out.parent.iterdir()) == ['report.md']


CFG = dict(
    model=dict(type='X', backbone=dict(depth=18)),
    train_cfg=dict(max_epochs=1),
    val_dataloader=None,
    custom_hooks=[dict(type='H', a=1)],
)
#: override -> None (accepted) or a piece of the refusal
OPTIONS = {
    'model.backbone.depth': None,
    'model.backbone.frozen_stages': None,  # a new last key in a dict the config has
    'env_cfg.cudnn_benchmark': None,  # a Runner key the config leaves at its default
    'load_from': None,
    'custom_hooks.0.a': None,
    'foo.bar': "has no key 'foo'",
    'foo': "has no key 'foo'",
    'model.bakbone.depth': "no key 'model.bakbone'; did you mean 'model.backbone'?",
    'model.type.x': "'model.type' is 'X', not a dict",
    'val_dataloader.batch_size': "'val_dataloader' is None, not a dict",
    'custom_hooks.3.a': "no key 'custom_hooks.3'",
}


@pytest.mark.parametrize('option', OPTIONS)
def test_cfg_options_need_a_place_in_the_config(option: str) -> None:
    cfg = Config(CFG)
    refusal = OPTIONS[option]
    if refusal is None:
        check_cfg_options(cfg, {option: 1}, 'c.py')
        return
    with pytest.raises(ConfigKeyError) as err:
        check_cfg_options(cfg, {option: 1}, 'c.py')
    assert refusal in str(err.value) and f'--cfg-options {option}: ' in str(err.value)


def test_required_keys_name_the_file_the_key_and_the_closest_key() -> None:
    cfg = Config(dict(model=dict(type='X'), test_dataloadr=dict(dataset=dict())))
    require_config_keys(cfg, ['model', 'model.type'], 'c.py')
    with pytest.raises(ConfigKeyError) as err:
        require_config_keys(cfg, ['test_dataloader.dataset'], 'c.py', 'the test runs it')
    assert str(err.value) == (
        "c.py: no key 'test_dataloader' (of 'test_dataloader.dataset') (the test runs it); "
        "did you mean 'test_dataloadr'?"
    )


def test_checkpoints_of_the_model_or_an_error(tmp_path: Path) -> None:
    model = torch.nn.Linear(4, 3)
    good, other, junk = tmp_path / 'good.pth', tmp_path / 'other.pth', tmp_path / 'junk.pth'
    # a bare state dict saved from a DataParallel model: the 'module.' prefix goes
    torch.save({f'module.{k}': v for k, v in model.state_dict().items()}, good)
    state = read_checkpoint(good)['state_dict']
    assert sorted(state) == ['bias', 'weight']
    check_checkpoint_matches(model, state, good)
    torch.save({'meta': {}, 'state_dict': torch.nn.Linear(4, 2).state_dict()}, other)
    with pytest.raises(ValueError) as err:
        check_checkpoint_matches(model, read_checkpoint(other)['state_dict'], other, 'c.py')
    assert str(err.value) == (
        f'{other}: not a checkpoint of c.py: 2 of another shape (e.g. weight (2, 4) here, '
        '(3, 4) in the model); expected a checkpoint saved from this config'
    )
    junk.write_bytes(np.random.default_rng(0).bytes(512))
    with pytest.raises(ValueError, match='junk.pth: not a readable torch checkpoint'):
        read_checkpoint(junk)
    with pytest.raises(FileNotFoundError, match='checkpoint not found: .*none.pth'):
        read_checkpoint(tmp_path / 'none.pth')


def test_image_size_against_principal_point_and_boxes() -> None:
    P = np.array([[700.0, 0, 609.6, 0], [0, 700.0, 172.9, 0], [0, 0, 1, 0]])
    check_image_size('a.png', 375, 1242, P)
    check_image_size('a.png', 173, 610, P)  # the principal point is just inside
    with pytest.raises(KittiFormatError, match=r'a\.png: the image is 609x375, but the principal'):
        check_image_size('a.png', 375, 609, P)
    box = [dict(bbox=np.array([0.0, 0.0, 1241.0, 374.0]), line=3)]
    check_image_size('a.png', 375, 1242, objects=box)  # KITTI's boxes end at width - 1
    check_image_size('a.png', 375, 1241, objects=box)  # a pixel of rounding is allowed
    with pytest.raises(KittiFormatError, match=r'l\.txt, line 3 has a 2D box reaching \(1241'):
        check_image_size('a.png', 375, 1240, objects=box, label='l.txt')
