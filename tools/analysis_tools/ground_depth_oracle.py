"""Ground-depth prior at the true ground-contact pixel of KITTI Car labels (docs/ground_depth.md).

The numbers come from :mod:`mogde_plugin.analysis.ground_depth_oracle` (fixed pose against a
leave-one-out per-frame plane fitted to the other Car labels; median relative depth error per
depth bin); this command line reads the label (and calibration) files and prints the table.

Projection: each label's bottom centre is projected with the 3x3 K of the frame's P2 and the
ground depth is read at that pixel through the same K, so the result does not depend on K
(another K changes the medians by ~1e-15). Projecting with the full P2 ``P2 [X; 1]`` instead
(its last column is camera 2's small offset from the reference camera) changes each median by
at most 0.0005. Without calibration files the P2 of KITTI training frame 000000 is used
(f = 721.5377, c = (609.5593, 172.854)).

Which labels: the Car labels whose bottom centre is more than 0.3 m below the camera
(``y > 0.3``; 190 of the 28,742 KITTI training Cars are not, among them 5 with y = 0.30
exactly) and whose z lies in a bin ``[lo, hi)``; ``n`` counts them. The ``plane`` median is over
those of them with at least 3 other Cars in the frame (``n_plane``); the plane is fitted to ALL
other Car labels of the frame (whatever their y). This reproduces docs/reports/ground_depth.md.

Usage::

    python tools/analysis_tools/ground_depth_oracle.py [--label-dir ../shared/kitti_labels] [--json]
    python tools/analysis_tools/ground_depth_oracle.py --label-dir data/kitti/training/label_2 \
        --calib-dir data/kitti/training/calib

``--label-dir`` is a directory of ``NNNNNN.txt`` label files, or one holding a ``.tar.gz`` /
``.tgz`` archive of them (every ``*.txt`` member is a label file); its default is the
``kitti_labels`` folder found by ``mogde_plugin.utils.data_paths`` (``$MOGDE_DATA``, then
``../shared``). Files are read with ``mogde_plugin.datasets.kitti_io``
(strict: a malformed file raises an error naming it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from mogde_plugin.analysis.ground_depth_oracle import collect, format_table, oracle_table
from mogde_plugin.utils import data_paths


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--label-dir',
        type=Path,
        help='label_2 dir, or a dir holding a .tar.gz of it (default: the kitti_labels folder '
        'of $MOGDE_DATA or ../shared)',
    )
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--calib', type=Path, help='one KITTI calib file whose P2 all frames use')
    group.add_argument('--calib-dir', type=Path, help='per-frame calib dir (NNNNNN.txt)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    args = parser.parse_args(argv)
    try:
        label_dir = args.label_dir or data_paths.require(
            data_paths.kitti_labels_dir(), '--label-dir', 'the KITTI label files'
        )
    except FileNotFoundError as err:  # nothing found, or MOGDE_DATA is not a directory
        parser.error(str(err))
    torch.set_num_threads(1)
    table = oracle_table(**collect(label_dir, args.calib, args.calib_dir))
    print(json.dumps(table) if args.json else format_table(table))
    return 0


if __name__ == '__main__':
    sys.exit(main())
