"""Synthetic-KITTI benchmark: does ground depth help when every frame has its own camera pose?

Renders KITTI-layout scenes from the real KITTI label layouts
(:func:`mogde_plugin.datasets.synthetic_kitti.write_synthetic_kitti`), trains a baseline and
its +MoGDE twin on the same training frames with the same seed, and tests both on the same
held-out scenes rendered at several pose spreads sigma (pitch and roll = sigma x the frame's
standard-normal draw, in degrees), scored by ``MoGDEDistanceKittiMetric`` (docs/synthetic.md).

Usage::

    python tools/analysis_tools/synthetic_benchmark.py [--work-dir work_dirs/synthetic_benchmark]
        [--configs BASE MOGDE] [--num-train 2000] [--num-val 100] [--train-sigma 1.0]
        [--sigmas 0 1 2 3] [--size 1242 375] [--seed 0] [--iters N] [--jobs 2] [--label-dir DIR]
        [--pose-variants gt nominal shuffled] [--reuse-checkpoints]
        [--out docs/reports/synthetic_run.md] [--json docs/reports/synthetic_run.json]

Steps:

1. ``WORK/data/train`` (frames 0 .. num_train - 1, all train, pose spread ``--train-sigma``)
   and ``WORK/data/val_sigma<s>`` for every sigma (frames num_train .. num_train + num_val - 1,
   all val), each converted with ``create_kitti_infos``; a folder whose
   ``synthetic_meta.json`` matches the requested settings is reused, any other regenerated.
2. Each config trains with mmengine's ``Runner`` in its own spawned process (``--jobs`` at
   once, one torch thread each), work dir ``WORK/runs/<config name>``; the console output
   goes to ``WORK/runs/<config name>/console.log``, the tool prints each mmengine log file
   as it appears.
3. In the same process the final checkpoint is tested on every ``val_sigma<s>`` folder
   (``WORK/runs/<config name>/test_sigma<s>``).
4. The tables of :func:`mogde_plugin.analysis.synthetic_benchmark.report_markdown` are printed;
   ``WORK/raw_metrics.json`` always gets every metric of every test; ``--out`` (markdown) and
   ``--json`` (settings, machine, timings, rows) are written only where given.

Exit status 2, with one ``error:`` line naming the file or key, for bad arguments (missing or
malformed label files, a missing config, configs that are not a baseline and its +MoGDE twin,
a config without the input size to read), raised before anything is generated or trained; 1
when a run fails. ``--out`` and ``--json`` are written whole or not at all. The run is
:func:`mogde_plugin.analysis.synthetic_run.run_benchmark`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

from mogde_plugin.analysis.records import write_text
from mogde_plugin.analysis.synthetic_run import (
    DEFAULT_CONFIGS,
    POSE_VARIANTS,
    BenchmarkSettings,
    run_benchmark,
)
from mogde_plugin.analysis.synthetic_workers import say
from mogde_plugin.utils.command_line import run_command
from mogde_plugin.utils.data_paths import repo_relative


def parse_args(
    argv: Optional[Sequence[str]] = None,
) -> tuple[argparse.Namespace, BenchmarkSettings]:
    """The command-line arguments and the run's settings (exit status 2 for bad values)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--work-dir', default='work_dirs/synthetic_benchmark')
    parser.add_argument(
        '--configs',
        nargs=2,
        metavar=('BASE', 'MOGDE'),
        default=[str(c) for c in DEFAULT_CONFIGS],
        help='a baseline and its +MoGDE twin (default: the SMOKE synthetic-kitti pair)',
    )
    parser.add_argument('--num-train', type=int, default=2000)
    parser.add_argument('--num-val', type=int, default=100)
    parser.add_argument(
        '--train-sigma', type=float, default=1.0, help='pose spread of the training frames (deg)'
    )
    parser.add_argument(
        '--sigmas', type=float, nargs='+', default=[0.0, 1.0, 2.0, 3.0], help='test spreads (deg)'
    )
    parser.add_argument(
        '--size',
        type=int,
        nargs=2,
        metavar=('W', 'H'),
        default=[1242, 375],
        help="render size (default KITTI's own, so that the KITTI difficulty levels, which "
        'count objects by their 2D box height in pixels, mean what they mean on KITTI; the '
        "configs' pipelines resize to the network input)",
    )
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--iters', type=int, default=None, help='iterations (default: config)')
    parser.add_argument('--jobs', type=int, default=2, help='processes at once (default: 2)')
    parser.add_argument(
        '--label-dir',
        default=None,
        help='KITTI label files (folder or archive) whose layouts are rendered '
        "(default: the resolver's kitti_labels)",
    )
    parser.add_argument(
        '--pose-variants',
        nargs='*',
        choices=POSE_VARIANTS,
        default=[],
        help="also test the trained +MoGDE model with its GDE's pose_source switched: 'gt' "
        "(the frame's exact pose: what a perfect pose head would give), 'nominal' (zero pitch "
        "and roll: the ground depth of a fixed camera), 'shuffled' (the exact pose of another "
        'scene: is the ground depth used at all?)',
    )
    parser.add_argument(
        '--reuse-checkpoints',
        action='store_true',
        help='skip a training whose work dir already holds the final checkpoint of the same '
        'training config, training data (its synthetic_meta.json) and code commit, and test '
        'that checkpoint',
    )
    parser.add_argument('--out', default=None, help='write the markdown report here')
    parser.add_argument('--json', default=None, help='write the JSON report here')
    args = parser.parse_args(argv)
    try:
        settings = BenchmarkSettings(
            work_dir=Path(args.work_dir),
            configs=tuple(Path(c) for c in args.configs),
            num_train=args.num_train,
            num_val=args.num_val,
            train_sigma=args.train_sigma,
            sigmas=tuple(args.sigmas),
            size=tuple(args.size),
            seed=args.seed,
            iters=args.iters,
            jobs=args.jobs,
            label_dir=Path(args.label_dir) if args.label_dir else None,
            pose_variants=tuple(args.pose_variants),
            reuse_checkpoints=args.reuse_checkpoints,
        )
    except ValueError as err:
        parser.error(str(err))
    return args, settings


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Generate, train, test, report; returns the exit status."""
    args, settings = parse_args(argv)
    try:
        result = run_benchmark(settings)
    except RuntimeError as err:  # a run failed: not a bad input
        print(f'error: {err}', file=sys.stderr)
        return 1
    print(result.markdown, flush=True)
    if args.out:
        write_text(args.out, result.markdown)
    if args.json:
        write_text(args.json, result.json_text())
    say(f'raw metrics: {repo_relative(result.raw_metrics)}')
    return 0


if __name__ == '__main__':
    sys.exit(run_command(main))
