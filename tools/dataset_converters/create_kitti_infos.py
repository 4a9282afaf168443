"""Write mmdet3d 1.4 (v2-format) KITTI info files with a per-frame ``ground_pose``.

Usage::

    python tools/dataset_converters/create_kitti_infos.py --root data/kitti \
        --out-dir data/kitti [--prefix kitti] [--workers 4] [--with-plane]

Writes ``OUT_DIR/{prefix}_infos_{split}.pkl`` for every split listed in ``ROOT/ImageSets/``
(``train``, ``val``, ``trainval`` (= train + val when there is no trainval.txt), ``test``).
The files are what mmdet3d's ``tools/create_data.py kitti`` would write, plus ``ground_pose``
(``mogde_plugin/datasets/ground_pose_labels.py``; docs/pose_labels.md). LiDAR is optional.
``--root`` defaults to the data resolver's KITTI root (``mogde_plugin/utils/data_paths.py``).
A missing or malformed calib / label / image file, or an image whose size contradicts its
calib or labels, stops with one ``error:`` line naming the file (and the line) and exit status
2; every frame is read before an info file is written, and each is written whole or not at all.
"""

from __future__ import annotations

import argparse
import logging
import sys

import torch

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.utils.command_line import run_command
from mogde_plugin.utils.data_paths import kitti_root


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line arguments."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--root',
        default=str(kitti_root()),
        help='KITTI root (ImageSets/, training/); default: kitti_mini if found, else the '
        'embedded frames',
    )
    parser.add_argument('--out-dir', required=True, help='where the .pkl files go')
    parser.add_argument('--prefix', default='kitti', help='file name prefix (default: kitti)')
    parser.add_argument('--workers', type=int, default=1, help='processes (default: 1)')
    parser.add_argument(
        '--with-plane',
        action='store_true',
        help="also store training/planes/NNNNNN.txt as 'plane' (mmdet3d's --with-plane)",
    )
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the conversion; returns the exit status."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format='%(levelname)s %(name)s: %(message)s')
    torch.set_num_threads(1)  # the RANSAC is small; parallelism comes from --workers
    written = create_kitti_infos(
        args.root,
        args.out_dir,
        prefix=args.prefix,
        workers=args.workers,
        with_plane=args.with_plane,
    )
    for split, path in written.items():
        print(f'{split}: {path}')
    return 0


if __name__ == '__main__':
    sys.exit(run_command(main))
