"""Where the tests find real KITTI data (through :mod:`mogde_plugin.utils.data_paths`).

``tests/conftest.py`` puts this folder on ``sys.path``, so test modules ``import
data_helpers``. Everything that needs neither LiDAR scans, planes files, kitti_mini's own
records (frame table, manifest, split files) nor the 7481 label files runs on the six embedded
frames of ``demo/data/kitti`` (``EMBEDDED``; ``KITTI_ROOT`` is kitti_mini when found, else
those). The few tests that do need more carry ``requires_kitti_mini(needs)`` or
``requires_kitti_labels(needs)``, whose skip reason says exactly what they need.

Setting ``MOGDE_DATA`` to an empty folder hides ``../shared`` (the layout of a fresh clone).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import pytest

from mogde_plugin.utils import data_paths

KITTI_MINI: Path | None = data_paths.kitti_mini_root()
KITTI_LABELS: Path | None = data_paths.kitti_labels_dir()
EMBEDDED: Path = data_paths.embedded_kitti_root()
#: kitti_mini if present, else the embedded frames (both have training/ and ImageSets/)
KITTI_ROOT: Path = KITTI_MINI or EMBEDDED

_WHERE = f'set {data_paths.ENV_VAR} to a folder holding kitti_mini/ and kitti_labels/'


def _check_reason(marker: str, needs: object) -> None:
    """Refuses a skip marker without its reason (a bare ``@marker`` would swallow the test)."""
    if not isinstance(needs, str) or not needs.strip():
        raise TypeError(f"{marker} takes what the test needs: @{marker}('the LiDAR scans ...')")


def requires_kitti_mini(needs: str) -> pytest.MarkDecorator:
    """Skip marker of a test that needs data only the 34-frame kitti_mini set holds.

    Args:
        needs: exactly what it needs, e.g. ``'the LiDAR scans of 000008 and 000217'``.

    Returns:
        ``pytest.mark.skipif``, true when kitti_mini is not found, with ``needs`` as reason.

    Raises:
        TypeError: ``needs`` is not a string (the marker used bare, without its reason).
    """
    _check_reason('requires_kitti_mini', needs)
    return pytest.mark.skipif(KITTI_MINI is None, reason=f'kitti_mini: needs {needs} ({_WHERE})')


def requires_kitti_labels(needs: str) -> pytest.MarkDecorator:
    """Skip marker of a test that needs the 7481 KITTI training label files.

    Args:
        needs: exactly what it needs from them, e.g. ``'every car of the 7481 label files'``.

    Returns:
        ``pytest.mark.skipif``, true when the label set is not found, with ``needs`` as reason.

    Raises:
        TypeError: ``needs`` is not a string (the marker used bare, without its reason).
    """
    _check_reason('requires_kitti_labels', needs)
    return pytest.mark.skipif(
        KITTI_LABELS is None, reason=f'kitti_labels: needs {needs} ({_WHERE})'
    )


def params_or_skip(values: Iterable, available: bool, what: str, ids=None) -> list:
    """Parametrisation values that never collect silently to nothing.

    Args:
        values: the values (e.g. a sorted glob).
        available: whether the data set they come from was found.
        what: a few words naming the data, for the skip reason or the error.
        ids: optional function giving each value's test id (e.g. ``lambda p: p.name``).

    Returns:
        ``list(values)``, or one skipped parameter naming ``what`` when the data is absent.

    Raises:
        FileNotFoundError: the data set was found but ``values`` is empty (a broken copy must
            fail, not pass with zero cases).
    """
    values = list(values)
    if not available:
        return [pytest.param(None, marks=pytest.mark.skip(reason=f'needs {what} ({_WHERE})'))]
    if not values:
        raise FileNotFoundError(f'{what}: the data set was found but holds no files')
    if ids is not None:
        return [pytest.param(v, id=ids(v)) for v in values]
    return values
