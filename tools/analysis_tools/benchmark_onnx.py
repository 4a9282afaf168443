"""onnxruntime against PyTorch eager on CPU: same exported network, same input, rounds interleaved.

    python tools/analysis_tools/benchmark_onnx.py CONFIG [CONFIG ...] [--checkpoint CKPT]
        [--img-scale W H] [--rounds 20] [--threads 1 2] [--graph-optimization all]
        [--profile-ops] [--out report.json]

The input is a real frame (default: the first embedded KITTI frame, demo/data/kitti) through the
config's test pipeline. For each config and thread count: the median of the per-round ratios
PyTorch / onnxruntime (the speed-up of onnxruntime) with min-max spread and a bootstrap
interval, whether the 1.5x goal is met (the whole interval above it), the largest absolute
difference of each raw output and, with ``--profile-ops``, onnxruntime's time per operator type
(``mogde_plugin.analysis.onnx_benchmark``). ``--out`` writes every run as one JSON report.
"""

from __future__ import annotations

import argparse
import json
import sys

from mogde_plugin.analysis.onnx_benchmark import (
    GRAPH_OPTIMIZATIONS,
    compare_runtimes,
    summary_lines,
)
from mogde_plugin.analysis.records import tool_command, write_text
from mogde_plugin.utils.data_paths import embedded_kitti_root


def main(argv: list[str] | None = None) -> int:
    """Export, time both runtimes, print (and with --out write) the figures."""
    frame = embedded_kitti_root() / 'training'
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('configs', nargs='+', help='configs (DCN is exported through MoGDEDCNv2)')
    p.add_argument(
        '--checkpoint', default=None, help='weights of a single config (default: random)'
    )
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
    p.add_argument('--threads', type=int, nargs='+', default=[2], help='threads of both runtimes')
    p.add_argument(
        '--graph-optimization',
        choices=sorted(GRAPH_OPTIMIZATIONS),
        default='all',
        help="onnxruntime's graph optimisation level (default: all)",
    )
    p.add_argument(
        '--profile-ops', action='store_true', help="onnxruntime's time per operator type"
    )
    p.add_argument('--out', default=None, help='JSON report to write')
    args = p.parse_args(argv)
    if args.checkpoint and len(args.configs) > 1:
        p.error('--checkpoint needs exactly one config')
    runs = []
    for config in args.configs:
        for threads in args.threads:
            report = compare_runtimes(
                config,
                checkpoint=args.checkpoint,
                image=args.image,
                calib=args.calib,
                img_scale=args.img_scale,
                rounds=args.rounds,
                warmup=args.warmup,
                threads=threads,
                graph_optimization=args.graph_optimization,
                profile_ops=args.profile_ops,
            )
            print(f'{config}:')
            print('\n'.join(summary_lines(report, args.rounds)), flush=True)
            runs.append(report)
    if args.out:
        command = tool_command(
            'tools/analysis_tools/benchmark_onnx.py', sys.argv[1:] if argv is None else argv
        )
        write_text(args.out, json.dumps(dict(command=command, runs=runs), indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
