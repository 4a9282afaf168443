"""Score KITTI ground truth fed back as predictions through MoGDEKittiMetric's evaluation.

Every label but DontCare becomes a detection (each with a distinct score), optionally with
Gaussian noise; the AP40 figures (IoU 0.7 Car, 0.5 Pedestrian / Cyclist) are printed
(:mod:`mogde_plugin.analysis.check_eval`). With exact ground truth they must equal the official
KITTI devkit's on the same files (100.00 wherever a difficulty has at least 40 objects, fewer
recall points otherwise).

Usage::

    python tools/analysis_tools/check_eval.py [--root ../shared/kitti_mini] [--split trainval] \
        [--json]
    python tools/analysis_tools/check_eval.py --label-dir ../shared/kitti_labels [--first 3769] \
        [--noise-loc 0.1 --noise-dim 0.05 --noise-rot 0.05 --noise-bbox 2] [--json]

``--root`` is a KITTI root with ``training/label_2`` and ``ImageSets``; without ``--root`` and
``--label-dir`` it is the one ``mogde_plugin.utils.data_paths`` finds (kitti_mini under
``$MOGDE_DATA`` or ``../shared``, else the embedded ``demo/data/kitti``). ``--label-dir``
takes a folder of label files, a folder holding ``training/label_2`` or ``label_2``, or a
``.tar.gz`` of label files (or a folder holding exactly one). Timing goes to stderr, so
``--json`` prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Dict, Optional, Sequence

from mogde_plugin.analysis.check_eval import (
    evaluate,
    format_table,
    labels_as_predictions,
    load_labels,
)


def main(argv: Optional[Sequence[str]] = None) -> Dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--root',
        help='KITTI root (training/label_2, ImageSets); default: kitti_mini of $MOGDE_DATA or '
        '../shared, else the embedded demo/data/kitti',
    )
    parser.add_argument('--split', default='trainval', help='ImageSets split (with --root)')
    parser.add_argument('--label-dir', help='label files only (folder or .tar.gz)')
    parser.add_argument('--ids', help='file of frame ids to use')
    parser.add_argument('--first', type=int, help='keep only the first N frames')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--noise-loc', type=float, default=0.0, help='std of location noise, m')
    parser.add_argument('--noise-dim', type=float, default=0.0, help='std of size noise, m')
    parser.add_argument('--noise-rot', type=float, default=0.0, help='std of ry noise, rad')
    parser.add_argument('--noise-bbox', type=float, default=0.0, help='std of 2D box noise, px')
    parser.add_argument(
        '--backend',
        choices=('mogde', 'mmdet3d'),
        default='mogde',
        help="'mmdet3d': mmdet3d's own KittiMetric, for comparison (needs CUDA or "
        'NUMBA_ENABLE_CUDASIM=1)',
    )
    parser.add_argument(
        '--repeat', type=int, default=1, help='evaluate N times (the first includes numba JIT)'
    )
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    try:
        ids, gt_annos = load_labels(args.root, args.split, args.label_dir, args.ids)
    except (FileNotFoundError, ValueError) as err:
        raise SystemExit(str(err)) from None
    if args.first is not None:
        ids, gt_annos = ids[: args.first], gt_annos[: args.first]
    dt_annos = labels_as_predictions(
        gt_annos, args.seed, args.noise_loc, args.noise_dim, args.noise_rot, args.noise_bbox
    )
    t1 = time.perf_counter()
    print(f'{len(ids)} images: labels read in {t1 - t0:.2f} s', file=sys.stderr)
    for run in range(max(args.repeat, 1)):
        t1 = time.perf_counter()
        result = evaluate(gt_annos, dt_annos, args.backend)
        t2 = time.perf_counter()
        print(
            f'evaluation {run + 1}: {t2 - t1:.2f} s ({1000 * (t2 - t1) / len(ids):.1f} ms/image)',
            file=sys.stderr,
        )
    print(f'total {t2 - t0:.2f} s ({1000 * (t2 - t0) / len(ids):.1f} ms/image)', file=sys.stderr)
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        print(f'AP40, {len(ids)} images, ground truth as predictions')
        print(format_table(result, 'AP40'))
    return result


if __name__ == '__main__':
    main()
