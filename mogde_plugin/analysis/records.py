"""What a report records about the run that made it: the machine, the command, the files.

- `machine_info`: CPU model and cores, load average, platform, Python and library versions,
  the date and the repository's git commit: the ``machine`` / ``meta`` block of every report
  a tool writes;
- `load_average`: the 1 / 5 / 15 minute load average as text (``loadavg_end`` at the end);
- `git_commit` / `git_uncommitted` (from :mod:`mogde_plugin.utils.provenance`): the commit
  the repository is checked out at and the code files that differ from it;
- `tool_command`: the command line that wrote a report, as it would be typed;
- `write_text`: a report file written whole or not at all, its folder made first.
"""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mogde_plugin.utils.atomic_output import atomic_output
from mogde_plugin.utils.provenance import git_commit, git_uncommitted

__all__ = [
    'MACHINE_KEYS',
    'git_commit',
    'git_uncommitted',
    'load_average',
    'machine_info',
    'tool_command',
    'write_text',
]

#: the keys of `machine_info`
MACHINE_KEYS = (
    'cpu_model',
    'cpu_count',
    'loadavg_start',
    'platform',
    'python',
    'torch',
    'mmcv',
    'mmengine',
    'mmdet',
    'mmdet3d',
    'git_commit',
    'git_uncommitted',
    'date',
)


def load_average() -> str:
    """The 1, 5 and 15 minute load average, two decimals each (``'0.52 0.61 0.70'``)."""
    return ' '.join(f'{x:.2f}' for x in os.getloadavg())


def cpu_model() -> str:
    """The CPU's model name (``lscpu``'s ``Model name``, else the platform's processor name,
    else ``'unknown'``)."""
    model = platform.processor() or 'unknown'
    try:
        out = subprocess.run(['lscpu'], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return model
    for line in out.splitlines():
        if line.startswith('Model name:'):
            return line.split(':', 1)[1].strip()
    return model


def machine_info() -> dict[str, Any]:
    """The machine and software a report's figures were measured with.

    Returns:
        ``{key: value}`` for every key of `MACHINE_KEYS`: ``cpu_model`` (`cpu_model`),
        ``cpu_count`` (``os.cpu_count()``), ``loadavg_start`` (`load_average` now),
        ``platform``, ``python``, the ``torch`` / ``mmcv`` / ``mmengine`` / ``mmdet`` /
        ``mmdet3d`` versions, ``git_commit`` (`git_commit`, None when unknown),
        ``git_uncommitted`` (`git_uncommitted`) and ``date``
        (``'YYYY-MM-DD HH:MM UTC'``).
    """
    import mmcv
    import mmdet
    import mmdet3d
    import mmengine
    import torch

    return dict(
        cpu_model=cpu_model(),
        cpu_count=os.cpu_count(),
        loadavg_start=load_average(),
        platform=platform.platform(),
        python=platform.python_version(),
        torch=torch.__version__,
        mmcv=mmcv.__version__,
        mmengine=mmengine.__version__,
        mmdet=mmdet.__version__,
        mmdet3d=mmdet3d.__version__,
        git_commit=git_commit(),
        git_uncommitted=git_uncommitted(),
        date=datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
    )


def tool_command(tool: str, argv: Sequence[str]) -> str:
    """``python <tool> <argv...>``, quoted as a shell would need it.

    Args:
        tool: the tool's path relative to the repository root
            (``'tools/analysis_tools/benchmark.py'``).
        argv: its arguments.
    """
    return shlex.join(['python', tool, *argv])


def write_text(path: os.PathLike | str, text: str) -> Path:
    """Write ``text`` to ``path``, making its folder first; returns the path.

    Written through :func:`mogde_plugin.utils.atomic_output.atomic_output`: ``path`` holds either
    its old content or all of ``text``, never part of it.
    """
    out = Path(path)
    with atomic_output(out) as tmp:
        tmp.write_text(text)
    return out
