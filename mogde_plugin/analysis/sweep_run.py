"""Running a sweep planned by :mod:`mogde_plugin.analysis.sweep`: one process per step.

``tools/misc/sweep.py`` is the command line over `run_runs` and `write_reports`. Each run is
``mim train`` (its output in ``sweep_train.log``), then, when the config has a test loop and
testing is on, ``mim test`` on the checkpoint the training saved last (``sweep_test.log``, in
the run's ``test`` folder); the run's metrics and its completion marker are written when both
succeeded (`run_one`).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

from mogde_plugin.analysis.records import write_text
from mogde_plugin.analysis.sweep import (
    TEST_LOG_NAME,
    TEST_SUBDIR,
    TRAIN_LOG_NAME,
    SweepRun,
    collect_run_metrics,
    format_csv,
    has_test_loop,
    last_checkpoint,
    mim_test_command,
    mim_train_command,
    timestamp_dirs,
    write_run_result,
)

__all__ = ['OUT_SUFFIXES', 'execute', 'run_one', 'run_runs', 'sweep_json', 'write_reports']

#: report files: the runs as CSV, the summary table as markdown, everything as JSON
OUT_SUFFIXES = ('.csv', '.md', '.json')


def execute(command: list[str], log_path: Path) -> int:
    """Run one process with its output (after a ``$ command`` line) in ``log_path``; its exit
    status."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, 'w') as log:
        log.write('$ ' + ' '.join(command) + '\n')
        log.flush()
        return subprocess.call(command, stdout=log, stderr=subprocess.STDOUT)


def run_one(run: SweepRun, gpus: int = 0, test: bool = True) -> Optional[str]:
    """Train (and test) one run and record it; None on success, else the failure message
    (naming the log to read)."""
    started = time.time()
    ignore_train = timestamp_dirs(run.work_dir)
    ignore_test = timestamp_dirs(run.work_dir / TEST_SUBDIR)
    commands = [mim_train_command(run, gpus=gpus)]
    log = run.work_dir / TRAIN_LOG_NAME
    print(f'[sweep] {run.describe()}: training (log: {log})', flush=True)
    rc = execute(commands[0], log)
    if rc:
        return f'{run.describe()} failed in training (exit status {rc}); log: {log}'
    if test and has_test_loop(run.config, run.cfg_options):
        try:
            ckpt = last_checkpoint(run.work_dir, newer_than=started)
        except FileNotFoundError as err:
            return f'{run.describe()}: cannot test: {err}; log: {log}'
        commands.append(mim_test_command(run, ckpt, gpus=gpus))
        log = run.work_dir / TEST_LOG_NAME
        print(f'[sweep] {run.describe()}: testing {ckpt.name} (log: {log})', flush=True)
        rc = execute(commands[1], log)
        if rc:
            return f'{run.describe()} failed in testing (exit status {rc}); log: {log}'
    metrics, source = collect_run_metrics(run.work_dir, ignore_train, ignore_test)
    if not metrics:
        return (
            f'{run.describe()}: finished but no validation or test metrics were found in '
            f'{run.work_dir}; log: {log}'
        )
    write_run_result(run, metrics, source, commands)
    print(f'[sweep] {run.describe()}: done ({len(metrics)} {source} metrics)', flush=True)
    return None


def run_runs(
    runs: Sequence[SweepRun],
    finished: Mapping[SweepRun, bool],
    *,
    gpus: int = 0,
    test: bool = True,
    keep_going: bool = False,
) -> tuple[list[str], bool]:
    """`run_one` for every run not ``finished`` before, in order; each failure message is
    printed to stderr as it happens.

    Returns:
        ``(failures, stopped)``: the failure messages, and whether the sweep stopped at the
        first failure (``keep_going`` off).
    """
    failures = []
    for run in runs:
        if finished[run]:
            print(f'[sweep] {run.describe()}: finished before, skipped', flush=True)
            continue
        message = run_one(run, gpus, test)
        if message:
            print(f'sweep: {message}', file=sys.stderr, flush=True)
            failures.append(message)
            if not keep_going:
                return failures, True
    return failures, False


def sweep_json(
    loaded: Sequence[tuple[SweepRun, Mapping[str, float], str]],
    summary: Mapping[str, Mapping[str, tuple[float, float, int]]],
) -> dict[str, Any]:
    """The JSON report: every run (settings, work dir, metric source, metrics) and the summary
    (``{config: {metric: {mean, std, n}}}``)."""
    return dict(
        runs=[
            dict(**r.settings(), work_dir=str(r.work_dir), source=s, metrics=m)
            for r, m, s in loaded
        ],
        summary={
            c: {k: dict(mean=v[0], std=v[1], n=v[2]) for k, v in per.items()}
            for c, per in summary.items()
        },
    )


def write_reports(
    paths: Sequence[Path],
    loaded: Sequence[tuple[SweepRun, Mapping[str, float], str]],
    summary: Mapping[str, Mapping[str, tuple[float, float, int]]],
    table: str,
) -> None:
    """Each path by its suffix (`OUT_SUFFIXES`): the runs as CSV (`format_csv`), ``table``
    (markdown), or `sweep_json`; each written whole or not at all (`write_text`)."""
    for out in paths:
        path = Path(out)
        if path.suffix == '.csv':
            write_text(path, format_csv(loaded))
        elif path.suffix == '.md':
            write_text(path, table + '\n')
        else:
            write_text(path, json.dumps(sweep_json(loaded, summary), indent=1) + '\n')
        print(f'[sweep] wrote {path}')
