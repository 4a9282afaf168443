"""Run configs x seeds through mmengine and summarise the metrics over seeds.

Usage::

    python tools/misc/sweep.py CONFIG [CONFIG ...] --seeds 0 1 2 --work-dir work_dirs/sweep \
        [--cfg-options key=value ...] [--gpus 0] [--no-test] [--keep-going] [--dry-run] \
        [--table-metrics PATTERN ...] [--digits 2] \
        [--out runs.csv] [--out summary.md] [--out runs.json]

Each (config, seed) is one run in ``WORK_DIR/<config stem>/seed<seed>``: ``mim train
mmdet3d`` (one process, ``randomness.seed=<seed>`` plus ``--cfg-options``), then, when the
config has a test loop and ``--no-test`` is not given, ``mim test mmdet3d`` on the checkpoint
the training saved last (a second process, working in ``.../test``). Each process's output
goes to ``sweep_train.log`` / ``sweep_test.log`` in the run's work dir. The run's metrics are
the test metrics (else those of its last validation); they and a completion marker are written
to the work dir when the run succeeded, and a later sweep over the same work dir skips those
runs (an interrupted run is run again from the start).

A failing run stops the sweep with exit status 1 and the path of its log (``--keep-going``
runs the others first). The summary (mean +- std over seeds per config, rows chosen by
``--table-metrics`` fnmatch patterns) is printed; ``--out`` writes the runs as CSV (``.csv``),
the summary table (``.md``) or everything (``.json``); nothing is written without it.
A bad input stops the sweep before any run starts, with one ``error:`` line naming the file or
key and exit status 2: a missing config, a config without the keys a training reads
(``model``, ``train_dataloader.dataset``, ``train_cfg``, ``optim_wrapper``), or a
``--cfg-options`` key with no place in the config (``foo.bar=1``, where the config has no
``foo``; mmengine would add it and the run would ignore it;
:func:`mogde_plugin.utils.config_checks.check_cfg_options`).
Relative paths in the configs (``data_root``) resolve against the current directory, as for
``mim train``. The numbers are computed by ``mogde_plugin.analysis.sweep``, the runs run by
``mogde_plugin.analysis.sweep_run``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

from mogde_plugin.analysis.sweep import (
    DEFAULT_TABLE_METRICS,
    format_markdown,
    load_run_result,
    mim_train_command,
    parse_cfg_options,
    plan_sweep,
    run_is_finished,
    summarize,
)
from mogde_plugin.analysis.sweep_run import OUT_SUFFIXES, run_runs, write_reports
from mogde_plugin.utils.command_line import run_command
from mogde_plugin.utils.config_checks import TRAINING_KEYS, load_config


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """Command-line arguments."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument('configs', nargs='+', help='config files')
    parser.add_argument('--seeds', nargs='+', type=int, default=[0], help='seeds (default: 0)')
    parser.add_argument('--work-dir', required=True, help='the sweep folder (one dir per run)')
    parser.add_argument(
        '--cfg-options',
        nargs='+',
        default=[],
        metavar='KEY=VALUE',
        help='overrides for every run, in mmengine --cfg-options syntax',
    )
    parser.add_argument('--gpus', type=int, default=0, help='GPUs per run (default 0: CPU)')
    parser.add_argument('--no-test', action='store_true', help='skip the test step')
    parser.add_argument(
        '--keep-going', action='store_true', help='run the other runs after a failure'
    )
    parser.add_argument('--dry-run', action='store_true', help='print the plan and stop')
    parser.add_argument(
        '--table-metrics',
        nargs='+',
        default=list(DEFAULT_TABLE_METRICS),
        metavar='PATTERN',
        help='fnmatch patterns of the metrics in the summary table',
    )
    parser.add_argument('--digits', type=int, default=2, help='decimals in the summary table')
    parser.add_argument(
        '--out',
        action='append',
        default=[],
        help=f'report file ({", ".join(OUT_SUFFIXES)}); repeatable',
    )
    args = parser.parse_args(argv)
    for out in args.out:
        if Path(out).suffix not in OUT_SUFFIXES:
            parser.error(f'--out {out}: the suffix must be one of {OUT_SUFFIXES}')
    return args


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the sweep; the exit status (0 all runs finished, 1 a run failed, 2 bad input)."""
    args = parse_args(argv)
    runs = plan_sweep(args.configs, args.seeds, args.work_dir, args.cfg_options)
    options = parse_cfg_options(args.cfg_options)
    for config in dict.fromkeys(run.config for run in runs):
        load_config(config, TRAINING_KEYS, options, purpose='the sweep trains it')
    finished = {run: run_is_finished(run) for run in runs}
    print(
        f'[sweep] {len(runs)} runs, {sum(finished.values())} finished before, in '
        f'{Path(args.work_dir).resolve()}',
        flush=True,
    )
    if args.dry_run:
        for run in runs:
            state = 'finished' if finished[run] else 'to run'
            print(f'{run.describe()}: {state}: {" ".join(mim_train_command(run, gpus=args.gpus))}')
        return 0
    failures, stopped = run_runs(
        runs, finished, gpus=args.gpus, test=not args.no_test, keep_going=args.keep_going
    )
    if stopped:
        return 1
    done = [r for r in runs if run_is_finished(r)]
    loaded = [(r, *load_run_result(r)) for r in done]
    summary = summarize([(r, m) for r, m, _ in loaded])
    table = format_markdown(summary, args.table_metrics, args.digits)
    print(table)
    write_reports(args.out, loaded, summary, table)
    if failures:
        print(f'sweep: {len(failures)} of {len(runs)} runs failed:', file=sys.stderr)
        for message in failures:
            print(f'  {message}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(run_command(main))
