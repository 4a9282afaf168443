"""onnxruntime against PyTorch eager on CPU: same exported network, same input, rounds interleaved.

    python tools/analysis_tools/benchmark_onnx.py CONFIG [--checkpoint CKPT] [--img-scale W H]
        [--rounds 20] [--threads 2] [--out report.json]

The input is a real frame (default: the first embedded KITTI frame, demo/data/kitti) through the
config's test pipeline. Reports the median of the per-round ratios PyTorch / onnxruntime (the
speed-up of onnxruntime) with min-max spread and a bootstrap interval, and the largest absolute
difference of each raw output (``mogde_plugin.analysis.onnx_benchmark``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mogde_plugin.analysis.onnx_benchmark import compare_runtimes, summary_lines
from mogde_plugin.utils.data_paths import embedded_kitti_root


def main(argv: list[str] | None = None) -> int:
    """Export, time both runtimes, print (and with --out write) the figures."""
    frame = embedded_kitti_root() / 'training'
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config', help='a config without DCN (e.g. a kitti-mini CPU config)')
    p.add_argument('--checkpoint', default=None)
    p.add_argument('--image', default=str(frame / 'image_2' / '000008.png'))
    p.add_argument('--calib', default=str(frame / 'calib' / '000008.txt'))
    p.add_argument(
        '--img-scale',
        nargs=2,
        type=int,
        metavar=('W', 'H'),
        default=None,
        help="override the test pipeline's AffineResize size",
    )
    p.add_argument('--rounds', type=int, default=20)
    p.add_argument('--warmup', type=int, default=3)
    p.add_argument('--threads', type=int, default=2, help='threads of both runtimes')
    p.add_argument('--out', default=None, help='JSON report to write')
    args = p.parse_args(argv)
    report = compare_runtimes(
        args.config,
        checkpoint=args.checkpoint,
        image=args.image,
        calib=args.calib,
        img_scale=args.img_scale,
        rounds=args.rounds,
        warmup=args.warmup,
        threads=args.threads,
    )
    print('\n'.join(summary_lines(report, args.rounds)))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
