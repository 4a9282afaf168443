"""Command-line pieces shared by the KITTI report tools of ``tools/analysis_tools``.

A report tool builds its parser with `kitti_report_parser` (its docstring's first paragraph as
the description, ``--root`` from `add_kitti_mini_root_argument`) and hands the work to
`run_report`, which computes the report single-threaded, turns a missing input into an error
line and exit status 1, and prints the report as a table or as JSON (and writes it whole or
not at all with ``--out``).

The other commands end through :func:`mogde_plugin.utils.command_line.run_command`: a bad
input gives one ``error:`` line naming the file or key and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Callable, Optional

import torch

from mogde_plugin.analysis.records import write_text
from mogde_plugin.utils.data_paths import add_kitti_mini_root_argument

ROOT_HELP = 'KITTI root with training/ (default: kitti_mini from the data resolver)'


def kitti_report_parser(doc: str, root_help: str = ROOT_HELP) -> argparse.ArgumentParser:
    """A parser described by ``doc``'s first paragraph, with the KITTI ``--root`` option.

    Args:
        doc: the tool's module docstring.
        root_help: what the root must hold.
    """
    parser = argparse.ArgumentParser(description=doc.split('\n\n')[0])
    add_kitti_mini_root_argument(parser, root_help)
    return parser


def run_report(
    compute: Callable[[], Any],
    format_report: Callable[[Any], str],
    as_json: bool = False,
    out: Optional[str] = None,
) -> int:
    """Compute a report on one thread and print it; the exit status of the tool.

    Args:
        compute: builds the report (JSON-serialisable); a ``FileNotFoundError`` it raises is
            printed to stderr as ``error: ...`` and gives status 1.
        format_report: the report as a printable table.
        as_json: print the report as JSON instead of the table.
        out: also write the report as JSON to this file.

    Returns:
        0 when the report was printed, 1 when an input file is missing.
    """
    torch.set_num_threads(1)
    try:
        report = compute()
    except FileNotFoundError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    print(json.dumps(report, indent=2) if as_json else format_report(report))
    if out:
        write_text(out, json.dumps(report, indent=2))
    return 0
