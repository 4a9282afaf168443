"""Benchmark the ground depth fusion (GDF) alone: linear-cost attention and fusion options.

Two sections (both by default), each timed round-robin in this one process (medians of the
rounds) with peak tensor memory from ``torch.profiler`` (``mogde_plugin.analysis.gdf_benchmark``):

- ``scaling``: the blocked window attention (``window_attention``, C = 64 in 2 heads, window 7,
  block 8) against the dense ``N x N`` masked reference at growing token grids (the dense one
  only where its estimated peak stays below ``--dense-limit-gb``), with their largest
  difference: time and memory per token stay flat for the window attention;
- ``options``: ``MoGDEGroundAwareFusion`` options and ``MoGDEConvFusion`` on features of SMOKE's
  size at 1280 x 384 (1 x 64 x 96 x 320) and the GDE's ground depth map of a KITTI camera at the
  nominal pose, at inference and forward + backward (the fusion's share of a training step).

Usage::

    python tools/analysis_tools/benchmark_gdf.py                      # print only
    python tools/analysis_tools/benchmark_gdf.py --threads 1 --rounds 5 \\
        --out docs/reports/benchmarks_gdf.md
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Dict, Optional, Sequence

import torch

from mogde_plugin.analysis.gdf_benchmark import markdown, run_options, run_scaling
from mogde_plugin.analysis.records import machine_info, tool_command, write_text

TOOL = 'tools/analysis_tools/benchmark_gdf.py'


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--sections', default='scaling,options', help='scaling,options')
    parser.add_argument('--threads', type=int, default=1, help='torch.set_num_threads')
    parser.add_argument('--rounds', type=int, default=5, help='timed rounds')
    parser.add_argument('--sizes', default='24x80,48x160,96x320,192x640', help='token grids HxW')
    parser.add_argument('--dense-limit-gb', type=float, default=4.0)
    parser.add_argument('--out', help='write the markdown report here')
    parser.add_argument('--json', help='write the measurements here')
    args = parser.parse_args(argv)
    sections = {s.strip() for s in args.sections.split(',') if s.strip()}
    if not sections or sections - {'scaling', 'options'}:
        raise SystemExit(f'--sections takes scaling, options; got {args.sections!r}')
    try:
        sizes = [tuple(int(v) for v in s.split('x')) for s in args.sizes.split(',')]
    except ValueError as err:
        raise SystemExit(f'--sizes looks like 24x80,48x160; got {args.sizes!r}') from err
    if args.rounds < 1 or args.threads < 1:
        raise SystemExit('--rounds and --threads must be >= 1')
    torch.set_num_threads(args.threads)
    given = list(sys.argv[1:] if argv is None else argv)
    meta = dict(command=tool_command(TOOL, given), **machine_info())
    result: Dict[str, Any] = dict(meta=dict(meta, threads=args.threads, rounds=args.rounds))
    if 'scaling' in sections:
        result['scaling'] = run_scaling(sizes, args.rounds, args.dense_limit_gb)
    if 'options' in sections:
        result['options'] = run_options(args.rounds)
    text = markdown(result)
    if args.out:
        write_text(args.out, text)
    if args.json:
        write_text(args.json, json.dumps(result, indent=1))
    print(text)


if __name__ == '__main__':
    main()
