"""Bad input to ``tools/misc/sweep.py``: the package functions it checks its input with before
any run starts, :func:`mogde_plugin.analysis.sweep.plan_sweep` (the configs, seeds and options)
and :func:`mogde_plugin.utils.config_checks.load_config` (each config with the sweep's
``--cfg-options`` and the keys a training reads, :data:`~mogde_plugin.utils.config_checks.
TRAINING_KEYS`).

Cases that apply (no run folder in ``--work-dir`` afterwards, no ``--out`` report):

- a missing config;
- a config whose ``train_dataloader`` is misspelled;
- a ``--cfg-options`` key the config has no place for: ``foo.bar=1`` (no ``foo`` in the config
  nor among the keys mmengine's Runner reads) and ``model.bakbone.depth=18`` (a misspelled
  ``backbone``); mmengine would add either as a new key and train as if it had not been given.
  ``foo.bar=1`` is also the one command-line case (``--dry-run``: exit status 2, one stderr
  line).

Cases that do not apply: a calib or image file and a checkpoint (the sweep trains the configs
on their own info files, which ``create_kitti_infos`` writes and checks; a failure inside a run
is a run failure, exit status 1, with the run's log named: tests/analysis/test_sweep.py).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from bad_input import (
    SMOKE_MOGDE,
    Refusal,
    check_refusal,
    misspelled_config,
    raised,
    run_tool,
)

from mogde_plugin.analysis.sweep import parse_cfg_options, plan_sweep
from mogde_plugin.utils.config_checks import TRAINING_KEYS, ConfigKeyError, load_config

TOOL = 'tools/misc/sweep.py'
CASES = [
    'missing_config',
    'misspelled_config_key',
    'unknown_option_key',
    'misspelled_option_key',
    'command_line',
]


def _check(config: Path, work_dir: Path, options: list[str]) -> None:
    """The tool's checks, in its order."""
    for run in plan_sweep([config], [0], work_dir, options):
        load_config(run.config, TRAINING_KEYS, parse_cfg_options(options))


@pytest.mark.parametrize('case', CASES)
def test_bad_input(case: str, tmp_path: Path) -> None:
    work_dir, report = tmp_path / 'sweep', tmp_path / 'summary.md'
    config, options = SMOKE_MOGDE, ['train_cfg.max_epochs=1']
    error: type[BaseException] = ConfigKeyError
    if case == 'missing_config':
        config, error = tmp_path / 'no_such_config.py', FileNotFoundError
        names: tuple[str, ...] = (str(config), 'does not exist')
    elif case == 'misspelled_config_key':
        key, typo = 'train_dataloader', 'train_dataloadr'
        config = misspelled_config(SMOKE_MOGDE, tmp_path / 'misspelled.py', key, typo)
        names = (str(config), f"no key '{key}'", f"did you mean '{typo}'?")
    elif case in ('unknown_option_key', 'command_line'):
        options = [*options, 'foo.bar=1']
        names = ('--cfg-options foo.bar', str(config), "no key 'foo'")
    else:
        options = [*options, 'model.bakbone.depth=18']
        names = ('model.bakbone.depth', "no key 'model.bakbone'", "did you mean 'model.backbone'?")
    if case == 'command_line':
        argv = [str(config), '--work-dir', str(work_dir), '--out', str(report), '--dry-run']
        refusal = run_tool(TOOL, *argv, '--cfg-options', *options)
        refusal = dataclasses.replace(refusal, names=names, outputs=(work_dir, report))
    else:
        message = raised(lambda: _check(config, work_dir, options), error)
        refusal = Refusal(message, names, (work_dir, report))
    check_refusal(refusal)
