"""Depth and location errors of the matched cars of an overfit report, the far-off cars listed.

    python tools/analysis_tools/overfit_car_errors.py REPORT.json [--far 1.0] [--out errors.md]

REPORT.json is what ``overfit_kitti_mini.py --out`` writes. For every run and scored stage
(``after`` and each ``--also-score`` setting, e.g. MonoPair without its pair adjustment) it prints
the mean / median / max depth and location error of the matched cars, how many are off by more
than ``--far`` metres, and the worst cars (``mogde_plugin.analysis.overfit.car_errors``).
"""

from __future__ import annotations

import argparse
import json
import sys

from mogde_plugin.analysis.overfit import car_errors_markdown
from mogde_plugin.analysis.records import write_text


def main(argv: list[str] | None = None) -> int:
    """Print (and with --out write) the tables."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('report')
    p.add_argument('--far', type=float, default=1.0, help='far-off location error, metres')
    p.add_argument('--out', default=None, help='markdown file to write')
    args = p.parse_args(argv)
    try:
        with open(args.report) as f:
            report = json.load(f)
        text = car_errors_markdown(report, args.far)
    except (OSError, ValueError, KeyError) as err:
        print(f'error: {args.report}: {err}', file=sys.stderr)
        return 2
    print(text, end='')
    if args.out:
        write_text(args.out, text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
