"""Bad input to ``tools/analysis_tools/benchmark.py``: the package functions that read its
inputs, :func:`mogde_plugin.analysis.benchmark.load_config` (each config of ``--pairs``) and
:func:`mogde_plugin.analysis.benchmark.write_frame_info` (the ``--frame`` of ``--root``, before
any model runs).

Cases that apply (nothing is written: the reports come after the measuring, and the frame's
info file is not written):

- a missing config;
- a frame whose calib is missing, has 11 numbers in P2 or a non-numeric value;
- a frame whose image is missing, of an unexpected size (a quarter: the principal point is
  outside it; half: the labelled boxes reach beyond it) or of random bytes;
- a config whose ``test_dataloader`` is misspelled (the benchmark runs the test pipeline):
  refused by the tool before any model is built, run as the one command-line case (exit
  status 2, one stderr line, no ``--out`` / ``--json`` report).

A checkpoint does not apply: the benchmark times models with random weights.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from bad_input import (
    FRAME_CASES,
    FRAME_EXPECTED,
    SMOKE_BASE,
    Refusal,
    broken_root,
    check_refusal,
    flattened_config,
    misspelled_config,
    raised,
    run_tool,
)

from mogde_plugin.analysis.benchmark import load_config, write_frame_info

TOOL = 'tools/analysis_tools/benchmark.py'
CASES = [*FRAME_CASES, 'missing_config', 'command_line']


@pytest.mark.parametrize('case', CASES)
def test_bad_input(case: str, tmp_path: Path) -> None:
    info_dir = tmp_path / 'infos'
    info_dir.mkdir()
    info = info_dir / 'kitti_000008_infos.pkl'
    if case in FRAME_CASES:
        root = broken_root(tmp_path, case)
        sub = 'calib' if 'calib' in case else 'image_2'
        named = root / 'training' / sub / ('000008.txt' if sub == 'calib' else '000008.png')
        error = FileNotFoundError if case.startswith('missing') else ValueError
        message = raised(lambda: write_frame_info(root, '000008', info_dir), error)
        refusal = Refusal(message, (str(named), *FRAME_EXPECTED[case]), (info,))
    elif case == 'missing_config':
        missing = tmp_path / 'no_such_config.py'
        message = raised(lambda: load_config(missing), FileNotFoundError)
        refusal = Refusal(message, (str(missing), 'not found'))
    else:
        root = broken_root(tmp_path, None)
        # the second config of the pair: the baseline again, with its test_dataloader misspelled
        base = flattened_config(SMOKE_BASE, tmp_path / 'base.py')
        broken = misspelled_config(SMOKE_BASE, tmp_path / 'misspelled.py')
        report, raw = tmp_path / 'reports' / 'bench.md', tmp_path / 'reports' / 'bench.json'
        refusal = run_tool(
            TOOL, '--pairs', f'{base}:{broken}', '--root', str(root), '--repeats', '1',
            '--threads', '1', '--boot', '10', '--out', str(report), '--json', str(raw),
        )  # fmt: skip
        names = (str(broken), "no key 'test_dataloader'", "did you mean 'test_dataloadr'?")
        refusal = dataclasses.replace(refusal, names=names, outputs=(report, raw))
    check_refusal(refusal)
