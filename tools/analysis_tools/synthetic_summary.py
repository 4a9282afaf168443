"""The synthetic benchmark's seeds summarised: mean and 95 % interval per arm and pose spread.

    python tools/analysis_tools/synthetic_summary.py --runs GUPNet=RUN.json [GUPNet=RUN2.json ...]
        [SMOKE=RUN3.json ...] --out docs/reports/synthetic_summary.json

Each RUN.json is what ``synthetic_benchmark.py --json`` wrote for one training seed at one
training pose spread; the rows group them by core, arm, train sigma and test sigma
(``mogde_plugin.analysis.synthetic_summary``). The document names the repository's commit.
"""

from __future__ import annotations

import argparse
import json
import sys

from mogde_plugin.analysis.records import git_commit, write_text
from mogde_plugin.analysis.synthetic_summary import summary_json
from mogde_plugin.utils.command_line import run_command


def main(argv: list[str] | None = None) -> int:
    """Read the runs, write the summary."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--runs', nargs='+', required=True, metavar='CORE=RUN.json')
    p.add_argument('--out', required=True, help='the summary JSON to write')
    args = p.parse_args(argv)
    runs: dict[str, list] = {}
    for spec in args.runs:
        core, eq, path = spec.partition('=')
        if not eq or not core or not path:
            raise ValueError(f'--runs {spec!r}: expected CORE=RUN.json')
        with open(path) as f:
            runs.setdefault(core, []).append(json.load(f))
    doc = summary_json(runs, git_commit())
    write_text(args.out, json.dumps(doc, indent=1) + '\n')
    print(f'wrote {args.out}: {len(doc["rows"])} rows')
    return 0


if __name__ == '__main__':
    sys.exit(run_command(main))
