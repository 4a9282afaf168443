"""Leave-one-out check of the LiDAR pose-label settings against KITTI's ``planes/`` files.

For every frame of ROOT/training with a ``velodyne/`` scan and a ``planes/`` file, the LiDAR
ground plane (``fit_lidar_ground``) is fitted under each setting of a small grid of
``LidarGroundConfig`` values (the product of the lists given below; unnamed fields keep their
defaults). For each frame in turn, the setting with the lowest ``--criterion`` (mean, median or
max normal angle) on the OTHER frames is chosen and scored on the held-out frame: angle between
normals (deg) and camera-height difference (cm, ours minus the planes file). The table lists
the chosen setting per frame; the summary gives the median and worst held-out angle and height
difference (``mogde_plugin.analysis.ground_planes.leave_one_out_report``).

Usage::

    python tools/analysis_tools/pose_label_loo.py [--root ../shared/kitti_mini] \
        [--x-max 8 20] [--z-max 30 40] [--threshold 0.1] [--robust-scale none 0.03 0.05 0.08] \
        [--weight-range none 20] [--criterion mean|median|max|goal] \
        [--tune-frames 000000,000001,...] [--out loo.json]

With ``--tune-frames`` the setting is chosen on those frames only and scored on every other
frame, which it never saw (``split_report``); ``--criterion goal`` chooses by the worst
frame's larger of angle / 1 degree and |height| / 5 cm (both goals at once).

``none`` turns the robust refinement (``--robust-scale``) or the range weighting
(``--weight-range``) off. ``--out`` writes the per-frame rows, the summary, the grid and the
full (setting x frame) matrices of angles and height differences as JSON.
"""

from __future__ import annotations

import sys
from typing import List, Optional

from mogde_plugin.analysis.cli import kitti_report_parser, run_report
from mogde_plugin.analysis.ground_planes import (
    SELECTION_CRITERIA,
    format_loo_table,
    format_split_table,
    leave_one_out_report,
    load_lidar_plane_frames,
    split_report,
)

#: Grid fields settable from the command line: option -> (field, value type, default values).
GRID_OPTIONS = {
    'x_max': (float, ['8', '20']),
    'z_max': (float, ['30', '40']),
    'threshold': (float, ['0.1']),
    'robust_scale': (float, ['none', '0.03', '0.05', '0.08']),
    'weight_range': (float, ['none', '20']),
}


def _value(text: str, kind: type) -> Optional[float]:
    return None if text.lower() == 'none' else kind(text)


def main(argv: Optional[List[str]] = None) -> int:
    """Print the per-frame leave-one-out table and its median / worst."""
    parser = kitti_report_parser(
        __doc__, 'KITTI root with training/velodyne and training/planes (default: kitti_mini)'
    )
    for field, (_, default) in GRID_OPTIONS.items():
        parser.add_argument(
            '--' + field.replace('_', '-'),
            nargs='+',
            default=default,
            help=f'values of LidarGroundConfig.{field} (default: {" ".join(default)})',
        )
    parser.add_argument(
        '--criterion',
        choices=list(SELECTION_CRITERIA),
        default='mean',
        help="how a setting is chosen: an angle statistic, or 'goal' (the worst frame's "
        'larger of angle / 1 deg and |height| / 5 cm)',
    )
    parser.add_argument(
        '--tune-frames',
        default=None,
        help='comma-separated frame ids: choose the setting on these only and score it on '
        'every other frame (instead of leave-one-out)',
    )
    parser.add_argument('--out', help='also write the rows and summary to this JSON file')
    args = parser.parse_args(argv)
    values = {
        f: [_value(v, kind) for v in getattr(args, f)] for f, (kind, _) in GRID_OPTIONS.items()
    }
    if args.tune_frames:
        tune = [f.strip() for f in args.tune_frames.split(',') if f.strip()]
        return run_report(
            lambda: split_report(load_lidar_plane_frames(args.root), values, tune, args.criterion),
            format_split_table,
            out=args.out,
        )
    return run_report(
        lambda: leave_one_out_report(load_lidar_plane_frames(args.root), values, args.criterion),
        format_loo_table,
        out=args.out,
    )


if __name__ == '__main__':
    sys.exit(main())
