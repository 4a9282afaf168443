"""Where a training iteration's time goes (data, each model part, backward, optimiser step).

    python tools/analysis_tools/profile_train_iter.py CONFIG [--iters 5] [--warmup 2]
        [--threads N] [--work-dir DIR] [--cfg-options KEY=VALUE ...]

Builds the config's model, train dataloader and optimiser as mmengine's Runner does and prints
the mean time per stage of ``--iters`` iterations after ``--warmup`` ones
(``mogde_plugin.analysis.iteration_profile``). ``--threads`` (default: the machine's cores) sets
torch's thread count.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

import torch
from mmengine.config import Config, DictAction

from mogde_plugin.analysis.iteration_profile import format_profile, profile_training


def main(argv: list[str] | None = None) -> int:
    """Profile and print the table."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config')
    p.add_argument('--iters', type=int, default=5)
    p.add_argument('--warmup', type=int, default=2)
    p.add_argument('--threads', type=int, default=os.cpu_count() or 1)
    p.add_argument('--work-dir', default=None, help='runner logs (default: a temporary folder)')
    p.add_argument('--cfg-options', nargs='+', action=DictAction, help='config overrides')
    args = p.parse_args(argv)
    if not os.path.isfile(args.config):
        p.error(f'{args.config} does not exist')
    import mogde_plugin  # noqa: F401  (registers the modules)

    torch.set_num_threads(args.threads)
    cfg = Config.fromfile(args.config)
    if args.cfg_options:
        cfg.merge_from_dict(args.cfg_options)
    with tempfile.TemporaryDirectory() as tmp:
        cfg.work_dir = args.work_dir or tmp
        print(format_profile(profile_training(cfg, args.iters, args.warmup)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
