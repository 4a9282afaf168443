"""What a report records about the run that made it: the machine, the command, the files.

- `machine_info`: CPU model and cores, load average, platform, Python and library versions,
  the date and the repository's git commit: the ``machine`` / ``meta`` block of every report
  a tool writes;
- `load_average`: the 1 / 5 / 15 minute load average as text (``loadavg_end`` at the end);
- `git_commit`: the commit the repository is checked out at; `git_uncommitted`: the files of
  the package, configs and projects that differ from it;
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
from typing import Any, Optional

from mogde_plugin.utils import data_paths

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
#: the folders whose uncommitted changes `git_uncommitted` lists (the code a run imports)
CODE_FOLDERS = ('mogde_plugin', 'configs', 'projects', 'tools')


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


def git_commit(repo: Optional[os.PathLike | str] = None) -> Optional[str]:
    """The full hash of the commit ``repo`` (default: this repository) is checked out at;
    None outside a git checkout or without git."""
    where = str(repo if repo is not None else data_paths.repo_root())
    try:
        done = subprocess.run(
            ['git', 'rev-parse', 'HEAD'], cwd=where, capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return done.stdout.strip() or None


def git_uncommitted(repo: Optional[os.PathLike | str] = None) -> Optional[list[str]]:
    """The files under `CODE_FOLDERS` that differ from the checked-out commit (modified,
    added, deleted or untracked, as ``git status --porcelain`` lists them), sorted; ``[]``
    for a clean checkout, None outside a git checkout or without git."""
    where = str(repo if repo is not None else data_paths.repo_root())
    try:
        done = subprocess.run(
            ['git', 'status', '--porcelain', '--untracked-files=all', '--', *CODE_FOLDERS],
            cwd=where,
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    files = {line[3:].split(' -> ')[-1] for line in done.stdout.splitlines() if len(line) > 3}
    return sorted(f for f in files if not f.endswith('.pyc') and '__pycache__' not in f)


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

    The text goes to a temporary file beside ``path`` that is renamed onto it once written, so
    ``path`` holds either its old content or all of ``text``, never part of it.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f'.{out.name}.{os.getpid()}.tmp')
    try:
        tmp.write_text(text)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return out
