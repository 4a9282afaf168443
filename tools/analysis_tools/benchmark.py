"""Benchmark (baseline, +MoGDE) config pairs: latency, peak memory and parameters.

For each pair, both models are built from their configs (random weights, the same seed) and
run on one real KITTI frame through their own pipelines (1280 x 384 for the full configs),
batch 1, ``use_dcn=False`` unless ``--use-dcn``: inference (``test_step``) and one training step
(``train_step``: forward with losses, backward, optimizer step), timed round-robin in this one
process at each ``--threads`` value; peak tensor memory of one call of each, at the first.
The measuring is ``mogde_plugin.analysis.benchmark.measure_pair``, the figures
``mogde_plugin.analysis.benchmark_stats.summarise_pair``, the report
``mogde_plugin.analysis.benchmark_report``.

Usage::

    python tools/analysis_tools/benchmark.py                       # SMOKE pair, print only
    python tools/analysis_tools/benchmark.py --repeats 7 --threads 1,2 \\
        --out docs/reports/benchmarks.md --json docs/reports/benchmarks.json
    python tools/analysis_tools/benchmark.py --pairs BASE_CFG:MOGDE_CFG [...] --root KITTI_ROOT
    python tools/analysis_tools/benchmark.py --render docs/reports/benchmarks.json \\
        --out docs/reports/benchmarks.md

A bad input (a missing config, a config without the keys the benchmark reads, a KITTI root
without the frame, a malformed calib or image of the frame, a --render file that is not the
JSON of a run) stops it with one ``error:`` line naming the file or key and exit status 2,
before anything is written; the reports are written whole or not at all.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from typing import List, Optional, Sequence

from mogde_plugin.analysis.benchmark import DEFAULT_FRAME, LOGGER, SMOKE_PAIR
from mogde_plugin.analysis.benchmark_report import (
    MODES,
    markdown,
    measure_pairs,
    plain,
    resummarise,
)
from mogde_plugin.analysis.records import tool_command, write_text
from mogde_plugin.utils import data_paths
from mogde_plugin.utils.command_line import run_command
from mogde_plugin.utils.config_checks import load_config

TOOL = 'tools/analysis_tools/benchmark.py'


def _pairs(texts: Optional[Sequence[str]]) -> List[List[str]]:
    if not texts:
        return [[str(data_paths.repo_root() / p) for p in SMOKE_PAIR]]
    out = []
    for t in texts:
        parts = t.split(':')
        if len(parts) != 2 or not all(parts):
            raise ValueError(f'--pairs takes BASE_CFG:MOGDE_CFG, got {t!r}')
        for p in parts:
            if not os.path.isfile(p):
                raise FileNotFoundError(f'--pairs: config not found: {p}')
        out.append(parts)
    return out


def _ints(text: str, what: str) -> List[int]:
    try:
        values = [int(v) for v in text.split(',') if v.strip()]
    except ValueError as err:
        raise ValueError(f'{what} takes comma separated integers, got {text!r}') from err
    if not values or min(values) < 1:
        raise ValueError(f'{what} takes integers >= 1, got {text!r}')
    return values


def _check_configs(pairs: Sequence[Sequence[str]], modes: Sequence[str]) -> None:
    """Every config holds the keys the measuring reads (the model, the test data, and for
    the training step the training data and the optimiser)."""
    keys = ('model', 'test_dataloader.dataset')
    if 'train' in modes:
        keys += ('train_dataloader.dataset', 'optim_wrapper')
    for config in dict.fromkeys(c for pair in pairs for c in pair):
        load_config(config, keys, purpose='the benchmark builds the model and runs its pipelines')


def _render(path: str, boot: int) -> dict:
    """The figures of a ``--json`` file, made again."""
    with open(path) as f:
        try:
            raw = json.load(f)
        except json.JSONDecodeError as err:
            raise ValueError(f'--render {path}: not JSON ({err})') from None
    return resummarise(raw, boot)


def _write(path: Optional[str], text: str) -> None:
    if path:
        write_text(path, text)
        LOGGER.info('written %s', path)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Measure (or render) and write the reports; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument(
        '--pairs', nargs='+', metavar='BASE_CFG:MOGDE_CFG', help='default: the SMOKE pair'
    )
    parser.add_argument('--root', help="KITTI root (default: the data resolver's kitti_root)")
    parser.add_argument('--frame', default=DEFAULT_FRAME, help='KITTI training frame id')
    parser.add_argument('--threads', default='1,2', help='torch threads, comma separated')
    parser.add_argument('--repeats', type=int, default=7, help='timed inference rounds')
    parser.add_argument('--train-repeats', type=int, help='timed training rounds (= --repeats)')
    parser.add_argument('--modes', default='inference,train', help='inference and / or train')
    parser.add_argument('--use-dcn', action='store_true', help="keep DLANeck's DCN (slow on CPU)")
    parser.add_argument('--boot', type=int, default=10000, help='bootstrap resamples')
    parser.add_argument('--out', help='write the markdown report here')
    parser.add_argument('--json', help='write the raw measurements and figures here')
    parser.add_argument(
        '--render', metavar='JSON', help='no measuring: the figures of a --json file, again'
    )
    args = parser.parse_args(argv)
    if args.render:
        result = _render(args.render, args.boot)  # the figures as the code makes them
    else:
        modes = [m.strip() for m in args.modes.split(',') if m.strip()]
        if not modes or set(modes) - set(MODES):
            raise ValueError(f'--modes takes {", ".join(MODES)}, got {args.modes!r}')
        threads = _ints(args.threads, '--threads')
        if args.repeats < 1 or (args.train_repeats is not None and args.train_repeats < 1):
            raise ValueError('--repeats and --train-repeats must be >= 1')
        pairs = _pairs(args.pairs)
        root = args.root if args.root is not None else str(data_paths.kitti_root())
        if not os.path.isdir(os.path.join(root, 'training')):
            raise FileNotFoundError(f'--root {root}: no training/ folder (a KITTI root is needed)')
        _check_configs(pairs, modes)
        logging.basicConfig(
            level=logging.INFO, format='[%(asctime)s] %(message)s', stream=sys.stderr
        )
        LOGGER.setLevel(logging.INFO)
        result = measure_pairs(
            pairs,
            command=tool_command(TOOL, list(sys.argv[1:] if argv is None else argv)),
            root=root,
            frame=args.frame,
            threads=threads,
            rounds=args.repeats,
            train_rounds=args.train_repeats,
            modes=modes,
            use_dcn=bool(args.use_dcn),
            boot=args.boot,
        )
    if args.out:
        _write(args.out, markdown(result))
    if args.json:
        _write(args.json, json.dumps(result, indent=1))
    print(plain(result))
    return 0


if __name__ == '__main__':
    sys.exit(run_command(main))
