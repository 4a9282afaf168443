"""Ground-depth prior against the depth of LiDAR ground points (KITTI frames with velodyne).

For every frame of ROOT/training with a ``velodyne/`` scan:

1. Ground points: the scan is moved to the rectified camera frame and the converter's LiDAR
   ground plane is fitted to its ground candidate region (``LidarGroundConfig``) extended to
   ``--max-depth`` (80 m) so that every depth bin has points; its inliers (within 0.1 m) are the
   ground points. They are projected with ``K`` (the 3x3 part of P2) and kept where the pixel
   lies inside image 2 (``0 <= u <= W - 1``, ``0 <= v <= H - 1``). Their true depth is ``z``.
2. At each such pixel the ground depth ``ground_depth_at(K, n, EL, uv)`` of a ground pose is
   compared with ``z``: relative error ``|z_hat - z| / z``, median per depth bin (bins by true
   depth), pooled over frames. A ray that misses the plane (``z_hat = inf``) counts as an
   infinite error.

Poses (columns):

* ``nominal``: pitch = roll = 0, EL = 1.65 m.
* ``lidar``: the per-frame plane the converter stores (``fit_lidar_ground``, candidates up to
  40 m). IN-SAMPLE: it is fitted to (nearly) the same LiDAR points it is scored on, so it shows
  how far a single plane is from the LiDAR ground, not how well a pose can be predicted.
* ``objects``: the pose the converter stores when there is no LiDAR: the least-squares plane of
  the frame's labelled objects where there are >= 3 spread over a plane, else nominal.
  OUT-OF-SAMPLE with respect to the LiDAR.
* ``planes``: the third-party ``planes/`` file where present (also LiDAR-derived, by another
  method), else nominal.

Bias to keep in mind: ground points are those within 0.1 m of ONE plane, so non-planar ground
(crests, dips far away) is left out; every column's far-range error is understated alike.

Projecting with K from the rectified frame (not with the full P2, whose last column is camera
2's 6 cm offset) makes the result depend only on the planes; with P2 the pixels move by about
``f * 0.06 / z`` px, which would add an error that no ground pose could remove. The numbers
come from ``mogde_plugin/analysis/lidar_ground_depth.py``.

Usage::

    python tools/analysis_tools/lidar_ground_depth.py [--root ../shared/kitti_mini] [--json]
"""

from __future__ import annotations

import sys
from typing import List, Optional

from mogde_plugin.analysis.cli import kitti_report_parser, run_report
from mogde_plugin.analysis.lidar_ground_depth import depth_report, format_depth_report


def main(argv: Optional[List[str]] = None) -> int:
    """Print the per-bin table (or JSON)."""
    parser = kitti_report_parser(__doc__)
    parser.add_argument('--max-depth', type=float, default=80.0, help='ground points up to (m)')
    parser.add_argument('--json', action='store_true', help='print JSON instead of a table')
    args = parser.parse_args(argv)
    return run_report(
        lambda: depth_report(args.root, args.max_depth), format_depth_report, args.json
    )


if __name__ == '__main__':
    sys.exit(main())
