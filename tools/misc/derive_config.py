"""Write a run variant of a config to a file, for ``mim train`` / ``mim test``.

Usage::

    python tools/misc/derive_config.py CONFIG --variant overfit [--iters N] [--lr LR] \
        --out derived.py
    python tools/misc/derive_config.py CONFIG --variant pose-sigma --sigma S [--seed 0] \
        --out derived.py

``overfit``: the overfit run of a detector's kitti-mini CPU config (train = evaluation set, no
augmentation, the iteration-based schedule of configs/_base_/kitti-mini-overfit.py; ``--iters``
and ``--lr`` change its length and learning rate). ``pose-sigma``: the pose-robustness test
config (paper Table 3): pitch and roll ~ N(0, S^2) degrees, seeded, right after
``LoadGroundPose`` in the test pipeline, and the metric undoing the rotation. The variants are
:mod:`mogde_plugin.analysis.config_variants`; the file written is the whole derived config
(``Config.dump``), with no ``_base_``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

from mogde_plugin.analysis.config_variants import (
    PERTURBATION_SEED,
    overfit_variant,
    perturbed_pose_variant,
)

VARIANTS = ('overfit', 'pose-sigma')


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """Command-line arguments."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('config', help='the config to derive from')
    parser.add_argument('--variant', required=True, choices=VARIANTS)
    parser.add_argument('--out', required=True, help='the derived config file (.py)')
    parser.add_argument('--iters', type=int, help='overfit: the number of iterations')
    parser.add_argument('--lr', type=float, help="overfit: Adam's learning rate")
    parser.add_argument('--sigma', type=float, help='pose-sigma: degrees (>= 0)')
    parser.add_argument(
        '--seed',
        type=int,
        default=PERTURBATION_SEED,
        help=f'pose-sigma: RandomCameraPose seed (default {PERTURBATION_SEED})',
    )
    return parser.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Write the derived config; returns the exit status (2: bad arguments or config)."""
    args = parse_args(argv)
    from mmengine.config import Config

    out = Path(args.out)
    if out.suffix != '.py':
        print(f'error: --out {out} must end in .py (a config file)', file=sys.stderr)
        return 2
    if not Path(args.config).is_file():
        print(f'error: config {args.config} does not exist', file=sys.stderr)
        return 2
    overfit_only = [f'--{k}' for k in ('iters', 'lr') if getattr(args, k) is not None]
    if args.variant == 'pose-sigma' and (args.sigma is None or overfit_only):
        print(
            'error: --variant pose-sigma takes --sigma (and --seed), not '
            f'{" ".join(overfit_only) or "nothing"}',
            file=sys.stderr,
        )
        return 2
    if args.variant == 'overfit' and args.sigma is not None:
        print('error: --variant overfit takes --iters / --lr, not --sigma', file=sys.stderr)
        return 2
    cfg = Config.fromfile(args.config)
    try:
        if args.variant == 'overfit':
            derived = overfit_variant(cfg, iters=args.iters, lr=args.lr)
        else:
            derived = perturbed_pose_variant(cfg, args.sigma, seed=args.seed)
    except ValueError as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    derived.dump(str(out))
    print(f'{args.variant} variant of {args.config} written to {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
