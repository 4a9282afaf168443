"""Overfit detectors on a few KITTI frames on CPU and score them before and after.

"Does it learn?": the frames are both the training and the evaluation set, so a detector
that learns must end near the highest AP the frames allow. Every config given (a detector's
kitti-mini CPU config, made an overfit run: no augmentation, iteration-based schedule) runs on
the same frames with the same seed and the same overrides, one after the other in this
process, through mmengine's ``Runner`` (progress through mmengine's logger). A hook scores the
frames right after the weights are initialised (BEFORE) and after the last iteration (AFTER)
with ``MoGDEKittiMetric``. The run is :func:`mogde_plugin.analysis.overfit_run.run_overfit`.

Usage::

    python tools/analysis_tools/overfit_kitti_mini.py [--configs CFG [CFG ...]] \
        [--root KITTI_ROOT] [--frames 000038,000010,...] [--iters N] [--img-scale W H] \
        [--lr LR] [--seed 0] [--threads 1] [--eval-interval N] [--work-dir D] \
        [--also-score KEY=VALUE] [--draw-iters 8] [--out report.json] [--out report.md]

The configs must differ only in the MoGDE parts (a baseline and its +MoGDE twin): others are
refused before training. Each run records the sample ids and augmentation draws of its first
``--draw-iters`` iterations; a run whose record differs from the first run's stops with an
error. ``--also-score adjust_locations=False`` scores the trained model once more with that
head test setting (here: MonoPair's locations without the pair adjustment).

Defaults: the SMOKE baseline and SMOKE + MoGDE kitti-mini CPU configs of
``projects/SMOKE/configs`` (overfit run: 1000 iterations, 320x96, no DCN, random init); the
KITTI root of ``mogde_plugin.utils.data_paths.kitti_root()`` (kitti_mini if found, else the
embedded frames); the six frames of ``overfit_run.PREFERRED_FRAMES`` when the root has them
all, else every labelled frame of the root; one torch thread.

Printed: one table per IoU level (0.7, 0.5) with a row for the ceiling and a BEFORE and an
AFTER row per config: Car AP40 3D / BEV easy / moderate / hard, depth error of the matched
cars, pitch / roll error where the model predicts a pose (`mogde_plugin.analysis.overfit`
defines every figure). ``--out`` writes the full report: JSON for ``.json``, the tables as
markdown for ``.md``; nothing is written without it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

from mogde_plugin.analysis.overfit_run import (
    DEFAULT_CONFIGS,
    PREFERRED_FRAMES,
    OverfitSettings,
    exit_status,
    parse_also_score,
    report_markdown,
    run_overfit,
    write_reports,
)
from mogde_plugin.analysis.records import tool_command
from mogde_plugin.utils import data_paths
from mogde_plugin.utils.command_line import run_command


def parse_args(argv: Optional[List[str]] = None) -> OverfitSettings:
    """The run's settings from the command line (exit status 2 for bad values)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--configs',
        nargs='+',
        default=[str(c) for c in DEFAULT_CONFIGS],
        help='kitti-mini CPU configs to compare, each run on the same frames and settings '
        '(default: the SMOKE and SMOKE + MoGDE ones)',
    )
    parser.add_argument(
        '--root',
        default=str(data_paths.kitti_root()),
        help='KITTI root to take the frames from (default: %(default)s)',
    )
    parser.add_argument(
        '--frames',
        default=None,
        help='comma-separated KITTI frame ids (default: '
        f'{",".join(PREFERRED_FRAMES)} if the root has them, else all its labelled frames)',
    )
    parser.add_argument('--iters', type=int, default=None, help='iterations (default: config)')
    parser.add_argument(
        '--img-scale',
        type=int,
        nargs=2,
        metavar=('W', 'H'),
        default=None,
        help='network input size (default: config)',
    )
    parser.add_argument('--lr', type=float, default=None, help='learning rate (default: config)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default: 0)')
    parser.add_argument('--work-dir', default=None, help='logs and data root (default: a temp dir)')
    parser.add_argument(
        '--threads',
        type=int,
        default=1,
        help='torch CPU threads (default: 1; 2 threads on 2 busy cores ran ~10x slower)',
    )
    parser.add_argument(
        '--eval-interval', type=int, default=0, help='also score every N iterations (0: off)'
    )
    parser.add_argument(
        '--also-score',
        action='append',
        default=[],
        metavar='KEY=VALUE',
        help='after training, also score under this head test setting (repeatable; e.g. '
        "MonoPair's adjust_locations=False)",
    )
    parser.add_argument(
        '--draw-iters',
        type=int,
        default=8,
        help='iterations whose sample ids and augmentation draws are recorded and must be '
        'equal across the runs (default: 8)',
    )
    parser.add_argument(
        '--out',
        action='append',
        default=[],
        help='write the report here: JSON for .json, markdown tables for .md (repeatable)',
    )
    args = parser.parse_args(argv)
    frames = None
    if args.frames is not None:
        frames = tuple(f.strip() for f in args.frames.split(',') if f.strip())
    try:
        return OverfitSettings(
            configs=tuple(Path(c) for c in args.configs),
            root=Path(args.root),
            frames=frames,
            iters=args.iters,
            img_scale=None if args.img_scale is None else tuple(args.img_scale),
            lr=args.lr,
            seed=args.seed,
            work_dir=None if args.work_dir is None else Path(args.work_dir),
            threads=args.threads,
            eval_interval=args.eval_interval,
            out=tuple(Path(o) for o in args.out),
            also_score=tuple(parse_also_score(t) for t in args.also_score),
            draw_iters=args.draw_iters,
        )
    except ValueError as err:
        parser.error(str(err))


def main(argv: Optional[List[str]] = None) -> int:
    """Train and score every config, print the tables; 1 when a loss ended non-finite."""
    settings = parse_args(argv)
    report = run_overfit(settings)
    report['command'] = tool_command(
        'tools/analysis_tools/overfit_kitti_mini.py', sys.argv[1:] if argv is None else argv
    )
    print(report_markdown(report))
    write_reports(report, settings.out)
    return exit_status(report)


if __name__ == '__main__':
    sys.exit(run_command(main))
