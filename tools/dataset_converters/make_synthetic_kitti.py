"""Render a KITTI-format synthetic data set from real KITTI object layouts.

Usage::

    python tools/dataset_converters/make_synthetic_kitti.py --out DIR --num N --seed S \
        [--pose-sigma DEG] [--pose-dist normal|uniform] [--first F] [--val-fraction 0.2] \
        [--size W H] [--label-dir DIR_OR_TAR] [--calib FILE] [--workers 2] [--convert]

Writes ``DIR/training/{image_2,label_2,calib,planes,velodyne}``, ``DIR/ImageSets`` and
``DIR/synthetic_meta.json`` (mogde_plugin.datasets.synthetic_kitti and the scene and render
modules it names document the scenes, the camera and the labels); ``--convert`` also writes the
mmdet3d info files (``DIR/kitti_infos_{train,val,trainval}.pkl``) with the package's
converter, which is what ``tools/dataset_converters/create_kitti_infos.py --root DIR`` does.
Defaults: the labels of the data resolver's ``kitti_labels`` (all 7481 files), the calibration
of its KITTI frame 000008. Missing or malformed labels or calibration (or an image beside the
calibration whose size is not the calibration's) stop it with one ``error:`` line naming the
file and exit status 2, before anything is written.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Optional, Sequence

from mogde_plugin.datasets.synthetic_kitti import write_synthetic_kitti
from mogde_plugin.datasets.synthetic_scene import POSE_DISTRIBUTIONS
from mogde_plugin.utils.command_line import run_command


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """Command-line arguments."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', required=True, help='output KITTI root')
    parser.add_argument('--num', type=int, required=True, help='number of frames')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--pose-sigma', type=float, default=1.0, help='degrees (default 1)')
    parser.add_argument('--pose-dist', choices=POSE_DISTRIBUTIONS, default='normal')
    parser.add_argument('--first', type=int, default=0, help='id of the first frame')
    parser.add_argument('--val-fraction', type=float, default=0.2)
    parser.add_argument(
        '--size', type=int, nargs=2, metavar=('W', 'H'), default=(1242, 375), help='image size'
    )
    parser.add_argument('--label-dir', help='KITTI label files (folder or .tar.gz)')
    parser.add_argument('--calib', help='KITTI calibration file of the camera')
    parser.add_argument('--workers', type=int, default=1)
    parser.add_argument('--convert', action='store_true', help='also write the info files')
    parser.add_argument('--no-progress', action='store_true')
    return parser.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Render (and convert) the data set; returns the exit status."""
    args = parse_args(argv)
    t0 = time.perf_counter()
    meta = write_synthetic_kitti(
        args.out,
        args.num,
        args.seed,
        first=args.first,
        val_fraction=args.val_fraction,
        pose_sigma=args.pose_sigma,
        pose_dist=args.pose_dist,
        size=args.size,
        label_dir=args.label_dir,
        calib_file=args.calib,
        workers=args.workers,
        progress=not args.no_progress,
    )
    seconds = time.perf_counter() - t0
    objects = sum(f['num_objects'] for f in meta['frames'])
    print(
        f'\n{args.out}: {meta["num"]} frames ({meta["splits"]}), {objects} labelled objects, '
        f'{seconds:.1f} s'
    )
    if args.convert:
        from mogde_plugin.datasets.kitti_converter import create_kitti_infos

        for split, path in create_kitti_infos(args.out, args.out, workers=args.workers).items():
            print(f'{split}: {path}')
    return 0


if __name__ == '__main__':
    sys.exit(run_command(main))
