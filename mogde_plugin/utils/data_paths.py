"""One resolver for the data that tests, tools and demos read.

The search order is the same everywhere:

1. the environment variable ``MOGDE_DATA``: a folder that holds ``kitti_mini/`` (the 34-frame
   KITTI subset with ImageSets, planes and LiDAR) and/or ``kitti_labels/`` (the 7481 official
   KITTI training label files);
2. ``../shared`` beside the repository (the layout of a development checkout);
3. the six KITTI frames embedded in the repository, ``demo/data/kitti`` (KITTI layout, no
   planes, no LiDAR), for everything that does not need the larger sets.

Nothing here names a path of any particular machine; a lookup that finds nothing returns
``None`` so the caller can skip or raise with a clear message.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path

ENV_VAR = 'MOGDE_DATA'
KITTI_MINI = 'kitti_mini'
KITTI_LABELS = 'kitti_labels'


def repo_root() -> Path:
    """The folder that holds ``mogde_plugin/`` (the repository root of a source checkout)."""
    return Path(__file__).resolve().parents[2]


def repo_relative(path: str | os.PathLike) -> str:
    """``path`` relative to the repository root (``../`` allowed), for reports and logs."""
    return os.path.relpath(Path(path).resolve(), repo_root())


def embedded_kitti_root() -> Path:
    """The embedded KITTI root (``demo/data/kitti``: six training frames and ImageSets)."""
    return repo_root() / 'demo' / 'data' / 'kitti'


def shared_root() -> Path | None:
    """The shared data folder: ``$MOGDE_DATA`` if set, else ``../shared`` beside the repo.

    Raises:
        FileNotFoundError: ``MOGDE_DATA`` is set but is not a directory (a typo should not
            silently fall back to less data).
    """
    env = os.environ.get(ENV_VAR)
    if env:
        path = Path(env).expanduser()
        if not path.is_dir():
            raise FileNotFoundError(f'{ENV_VAR}={env!r} is not a directory')
        return path
    path = repo_root().parent / 'shared'
    return path if path.is_dir() else None


def _shared_child(name: str, holds_data: Callable[[Path], bool]) -> Path | None:
    root = shared_root()
    if root is None:
        return None
    path = root / name
    return path if path.is_dir() and holds_data(path) else None


def _has_label_files(path: Path) -> bool:
    """Label files ``NNNNNN.txt``, a ``label_2`` folder of them, or a ``.tar.gz`` / ``.tgz``."""
    for folder in (path, path / 'label_2', path / 'training' / 'label_2'):
        if any(folder.glob('[0-9]*.txt')):
            return True
    return any(path.glob('*.tar.gz')) or any(path.glob('*.tgz'))


def kitti_mini_root() -> Path | None:
    """The 34-frame KITTI subset (``<shared>/kitti_mini``, with ``training/`` and ImageSets)."""
    return _shared_child(KITTI_MINI, lambda p: (p / 'training').is_dir())


def kitti_labels_dir() -> Path | None:
    """The 7481 KITTI training labels (``<shared>/kitti_labels``).

    The folder holds the label files, a ``label_2`` / ``training/label_2`` folder of them, or
    a ``.tar.gz`` / ``.tgz`` archive of them (the shared copy is one archive); the tools that
    read it accept each of these layouts.
    """
    return _shared_child(KITTI_LABELS, _has_label_files)


def add_kitti_mini_root_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """A command line's ``--root``: defaults to `kitti_mini_root`, required where none is
    found (``help`` says what the root must hold)."""
    default = kitti_mini_root()
    parser.add_argument(
        '--root',
        default=None if default is None else str(default),
        required=default is None,
        help=help,
    )


def kitti_root() -> Path:
    """A KITTI root with ``training/`` and ``ImageSets/``: kitti_mini if found, else embedded."""
    return kitti_mini_root() or embedded_kitti_root()


def describe() -> str:
    """One line naming where each data set was (or was not) found, for logs and skip reasons."""
    mini, labels = kitti_mini_root(), kitti_labels_dir()
    return (
        f'kitti_mini: {mini or "not found"}; kitti_labels: {labels or "not found"}; '
        f'embedded: {embedded_kitti_root()} (set {ENV_VAR} to a folder holding '
        f'{KITTI_MINI}/ and {KITTI_LABELS}/)'
    )


def require(path: Path | None, option: str, what: str) -> Path:
    """``path``, or a clear error when an option was not given and no default was found.

    Args:
        path: the option's value, or the resolver's default (``None`` when nothing was found).
        option: the command-line option, e.g. ``'--label-dir'``.
        what: a few words naming the data, e.g. ``'the 7481 KITTI label files'``.

    Raises:
        FileNotFoundError: ``path`` is None (the message says where the resolver looked).
    """
    if path is None:
        raise FileNotFoundError(
            f'{option}: not given, and {what} were not found where the default is looked up '
            f'({describe()}); pass {option} explicitly'
        )
    return Path(path)
