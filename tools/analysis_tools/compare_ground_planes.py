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
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import List, Optional

import torch

from mogde_plugin.analysis.ground_planes import compare_planes, format_comparison
from mogde_plugin.utils.data_paths import add_kitti_mini_root_argument


def main(argv: Optional[List[str]] = None) -> int:
    """Print the per-frame table and the medians (or JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    add_kitti_mini_root_argument(
        parser, 'KITTI root with training/ (default: kitti_mini from the data resolver)'
    )
    parser.add_argument('--json', action='store_true', help='print JSON instead of a table')
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        report = compare_planes(args.root)
    except FileNotFoundError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    print(json.dumps(report, indent=2) if args.json else format_comparison(report))
    return 0


if __name__ == '__main__':
    sys.exit(main())
