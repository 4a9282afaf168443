"""Which code made a result: the git commit, the uncommitted code files, and a hook that
writes both into every checkpoint a training saves.

- `git_commit`: the commit the repository is checked out at;
- `git_uncommitted`: the files under `CODE_FOLDERS` that differ from it;
- `code_provenance`: both, with the package version: what `MoGDEProvenanceHook` stores;
- `MoGDEProvenanceHook`: adds `code_provenance` to each checkpoint's ``meta`` under
  `PROVENANCE_KEY` (mmengine already stores the training config there, as ``meta['cfg']``).
"""

from __future__ import annotations

import os
import subprocess
from typing import Any, Optional

from mmdet3d.registry import HOOKS
from mmengine.hooks import Hook

from mogde_plugin.utils import data_paths

__all__ = [
    'CODE_FOLDERS',
    'PROVENANCE_KEY',
    'MoGDEProvenanceHook',
    'code_provenance',
    'git_commit',
    'git_uncommitted',
]

#: the folders whose uncommitted changes `git_uncommitted` lists (the code a run imports)
CODE_FOLDERS = ('mogde_plugin', 'configs', 'projects', 'tools')
#: the key of `code_provenance` in a checkpoint's ``meta``
PROVENANCE_KEY = 'mogde_provenance'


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


def code_provenance() -> dict[str, Any]:
    """``git_commit`` (`git_commit`), ``git_uncommitted`` (`git_uncommitted`) and
    ``mogde_plugin`` (the installed distribution's version; None when not installed)."""
    from importlib import metadata

    try:
        version: Optional[str] = metadata.version('mogde-plugin')
    except metadata.PackageNotFoundError:
        version = None
    return dict(git_commit=git_commit(), git_uncommitted=git_uncommitted(), mogde_plugin=version)


@HOOKS.register_module()
class MoGDEProvenanceHook(Hook):
    """Writes the code that trained a checkpoint into the checkpoint.

    Every checkpoint's ``meta[PROVENANCE_KEY]`` gets `code_provenance`, taken once when
    training starts (the code the process imported). With mmengine's own ``meta['cfg']``
    (the training config) the checkpoint then names both its config and its code; the
    robustness benchmark reads them. Use: ``default_hooks = dict(provenance=dict(type=
    'MoGDEProvenanceHook'))`` (the project's CPU and synthetic configs have it).
    """

    priority = 'VERY_LOW'

    def __init__(self) -> None:
        self.provenance: Optional[dict[str, Any]] = None

    def before_run(self, runner) -> None:
        """Take the code's provenance (once per run)."""
        self.provenance = code_provenance()

    def before_save_checkpoint(self, runner, checkpoint: dict) -> None:
        """Add the provenance to the checkpoint's ``meta``."""
        if self.provenance is None:
            self.provenance = code_provenance()
        checkpoint.setdefault('meta', {})[PROVENANCE_KEY] = dict(self.provenance)
