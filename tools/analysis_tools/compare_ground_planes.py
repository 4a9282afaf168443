"""Compare the converter's ground planes with KITTI's third-party ``planes/`` files.

On every frame of ROOT/training that has both ``velodyne/`` and ``planes/`` files, three planes
(rectified camera frame) are compared pairwise:

* ``lidar``: the converter's LiDAR plane (``fit_lidar_ground``, default ``LidarGroundConfig``);
* ``objects``: the converter's least-squares plane through the bottom centres of the frame's
  labelled objects (``fit_objects_ground``; needs >= 3 objects spread over a plane);
* ``planes``: the ``planes/NNNNNN.txt`` file (a third party's LiDAR estimate, NOT ground truth).

For each pair: the angle between the normals (degrees) and the camera-height difference
(first minus second, cm); the summary gives the median angle and the median |height
difference| over the frames where both planes exist
(``mogde_plugin.analysis.ground_planes.compare_planes``).

Usage::

    python tools/analysis_tools/compare_ground_planes.py [--root ../shared/kitti_mini] [--json]
        [--near]

``--near`` prints instead how far each planes file lies from the LiDAR ground right in front
of the camera (``near_ground_heights``: the LiDAR normal, offset from the scan points within
10-20 m of the camera): a lower bound of the height difference any fit can reach.
"""

from __future__ import annotations

import sys
from typing import List, Optional

from mogde_plugin.analysis.cli import kitti_report_parser, run_report
from mogde_plugin.analysis.ground_planes import (
    compare_planes,
    format_comparison,
    format_near_heights,
    load_lidar_plane_frames,
    near_ground_heights,
)


def main(argv: Optional[List[str]] = None) -> int:
    """Print the per-frame table and the medians (or JSON)."""
    parser = kitti_report_parser(__doc__)
    parser.add_argument('--json', action='store_true', help='print JSON instead of a table')
    parser.add_argument(
        '--near', action='store_true', help='the planes files against the near-camera ground'
    )
    args = parser.parse_args(argv)
    if args.near:
        return run_report(
            lambda: near_ground_heights(load_lidar_plane_frames(args.root)),
            format_near_heights,
            args.json,
        )
    return run_report(lambda: compare_planes(args.root), format_comparison, args.json)


if __name__ == '__main__':
    sys.exit(main())
