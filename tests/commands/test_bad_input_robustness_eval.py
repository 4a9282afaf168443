"""Bad input to ``tools/analysis_tools/robustness_eval.py`` (the package's
:func:`mogde_plugin.analysis.robustness_run.main`; its checks are
:func:`~mogde_plugin.analysis.robustness_run.plan_runs`, which runs before any test loop and
writes nothing).

Cases that apply (no ``--out-dir`` report, no ``--work-dir`` afterwards):

- a missing config or checkpoint;
- a checkpoint of another model without a training config (a ``torch.nn.Linear``'s weights,
  no ``meta['cfg']``): refused, as nothing says what it was trained as;
- a config whose ``test_dataloader`` is misspelled (the benchmark perturbs and runs the test
  set-up), also run as the one command-line case (exit status 2, one stderr line);
- a ``--cfg-options`` key the config has no place for (``foo.bar=1``: refused by
  :func:`mogde_plugin.utils.config_checks.load_config`) and a checkpoint whose ``meta['cfg']`` is
  the tested config but whose weights are another model's (refused by
  :func:`mogde_plugin.utils.checkpoint.check_checkpoint_file`: mmengine's ``Runner`` would load
  them non-strictly and test random weights).

The cases other than the checkpoint ones use a checkpoint whose ``meta['cfg']`` is the tested
config, so that the plan's checkpoint check passes and the case's own error is the one raised.

Cases that do not apply: a calib or image file (the test images and calibrations come from
the configs' info files, which ``create_kitti_infos`` writes and checks).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from bad_input import (
    SMOKE_MOGDE,
    Refusal,
    check_refusal,
    linear_with_training_config,
    misspelled_config,
    other_model_checkpoint,
    raised,
    run_tool,
)

from mogde_plugin.analysis.robustness_run import parse_args, plan_runs
from mogde_plugin.utils.config_checks import ConfigKeyError

TOOL = 'tools/analysis_tools/robustness_eval.py'
CASES = [
    'missing_config',
    'missing_checkpoint',
    'checkpoint_without_training_config',
    'other_model_weights',
    'misspelled_config_key',
    'unknown_cfg_option',
    'command_line',
]


@pytest.mark.parametrize('case', CASES)
def test_bad_input(case: str, tmp_path: Path) -> None:
    import mogde_plugin  # noqa: F401  (main imports it before planning: the registries)

    out_dir, work_dir = tmp_path / 'report', tmp_path / 'runs'
    outputs = (out_dir / 'robustness.csv', out_dir / 'robustness.md', work_dir)
    config, checkpoint = SMOKE_MOGDE, tmp_path / 'weights.pth'
    options: list[str] = []
    error: type[BaseException] = ValueError
    if case != 'missing_checkpoint':
        linear_with_training_config(SMOKE_MOGDE, checkpoint)
    if case == 'missing_config':
        config, error = tmp_path / 'no_such_config.py', FileNotFoundError
        names: tuple[str, ...] = (str(config), 'does not exist')
    elif case == 'missing_checkpoint':
        error = FileNotFoundError
        names = (str(checkpoint), 'does not exist')
    elif case == 'checkpoint_without_training_config':
        other_model_checkpoint(checkpoint)
        names = (str(checkpoint), 'no training config', 'cannot check that it is the tested model')
    elif case == 'other_model_weights':
        names = (str(checkpoint), 'not a checkpoint of', '2 unexpected (e.g. weight)')
    elif case in ('misspelled_config_key', 'command_line'):
        config = misspelled_config(SMOKE_MOGDE, tmp_path / 'misspelled.py')
        names = (str(config), 'test_dataloader')
    else:
        options, error = ['--cfg-options', 'foo.bar=1'], ConfigKeyError
        names = ('foo.bar', str(config), "no key 'foo'")
    argv = ['--models', f'a={config}:{checkpoint}', '--out-dir', str(out_dir)]
    argv += ['--work-dir', str(work_dir), *options]
    if case == 'command_line':
        refusal = dataclasses.replace(run_tool(TOOL, *argv), names=names, outputs=outputs)
    else:
        message = raised(lambda: plan_runs(parse_args(argv)), error)
        refusal = Refusal(message, names, outputs)
    check_refusal(refusal)
