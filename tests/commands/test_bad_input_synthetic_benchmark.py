"""Bad input to ``tools/analysis_tools/synthetic_benchmark.py`` (the package function
:func:`mogde_plugin.analysis.synthetic_run.run_benchmark`, which checks its input before it
generates or trains anything).

Cases that apply (no ``--work-dir`` afterwards, no ``--out`` / ``--json`` report):

- a missing config;
- a +MoGDE twin whose ``test_dataloader`` is misspelled: the pair check names both files and
  the key that differs;
- a missing ``--label-dir``, or one holding a label file with a non-numeric field (also the
  one command-line case: exit status 2, one stderr line);
- both configs with the same misspelled ``test_dataloader``: the pair check passes, and
  ``checked_configs`` names the missing key (``require_config_keys`` with the training and test
  pipeline keys) before anything is generated.

Cases that do not apply: a calib or image file (the tool renders its frames with the
resolver's calibration: tests/commands/test_bad_input_make_synthetic_kitti.py has the broken
ones) and a checkpoint (it trains its own; reusing one is keyed on the config, the data and the
commit: tests/analysis/test_synthetic_benchmark.py).
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
from bad_input import (
    EMBEDDED,
    Refusal,
    check_refusal,
    flattened_config,
    misspelled_config,
    raised,
    run_tool,
)

from mogde_plugin.analysis.synthetic_run import DEFAULT_CONFIGS, BenchmarkSettings, run_benchmark
from mogde_plugin.utils.config_checks import ConfigKeyError

TOOL = 'tools/analysis_tools/synthetic_benchmark.py'
CASES = [
    'missing_config',
    'misspelled_twin',
    'missing_label_dir',
    'label_not_a_number',
    'both_misspelled',
    'command_line',
]
SMALL = dict(num_train=2, num_val=1, sigmas=(0.0,), iters=1, jobs=1, size=(320, 96))


def _labels(tmp_path: Path) -> Path:
    """The six embedded label files, the second object of 000008 with a non-numeric width."""
    folder = tmp_path / 'labels'
    shutil.copytree(EMBEDDED / 'training' / 'label_2', folder)
    label = folder / '000008.txt'
    lines = label.read_text().splitlines()
    fields = lines[1].split()
    fields[9] = 'abc'
    lines[1] = ' '.join(fields)
    label.write_text('\n'.join(lines) + '\n')
    return folder


@pytest.mark.parametrize('case', CASES)
def test_bad_input(case: str, tmp_path: Path) -> None:
    work = tmp_path / 'work'
    report, raw = tmp_path / 'reports' / 'synthetic.md', tmp_path / 'reports' / 'synthetic.json'
    configs = tuple(DEFAULT_CONFIGS)
    labels = EMBEDDED / 'training' / 'label_2'
    error: type[BaseException] = ValueError
    if case == 'missing_config':
        configs = (configs[0], tmp_path / 'no_such_config.py')
        error, names = FileNotFoundError, (str(configs[1]), 'does not exist')
    elif case == 'misspelled_twin':
        base = flattened_config(configs[0], tmp_path / 'base.py')
        configs = (base, misspelled_config(configs[1], tmp_path / 'misspelled.py'))
        names = (
            'base.py',
            'misspelled.py',
            'not a baseline and its +MoGDE twin',
            'test_dataloader',
        )
    elif case == 'both_misspelled':
        base = misspelled_config(configs[0], tmp_path / 'base.py')
        configs = (base, misspelled_config(configs[1], tmp_path / 'misspelled.py'))
        error, names = ConfigKeyError, ('base.py', "no key 'test_dataloader'")
    elif case == 'missing_label_dir':
        labels = tmp_path / 'no_labels'
        error, names = FileNotFoundError, (str(labels), 'does not exist')
    else:
        labels = _labels(tmp_path)
        names = (str(labels / '000008.txt'), 'line 2', "'abc' is not a number")
    if case == 'command_line':
        argv = ['--work-dir', str(work), '--configs', *map(str, configs), '--label-dir']
        argv += [str(labels), '--num-train', '2', '--num-val', '1', '--sigmas', '0']
        argv += ['--iters', '1', '--jobs', '1', '--out', str(report), '--json', str(raw)]
        refusal = dataclasses.replace(run_tool(TOOL, *argv), names=names)
    else:
        settings = BenchmarkSettings(work_dir=work, configs=configs, label_dir=labels, **SMALL)
        refusal = Refusal(raised(lambda: run_benchmark(settings), error), names)
    check_refusal(dataclasses.replace(refusal, outputs=(work, report, raw)))
