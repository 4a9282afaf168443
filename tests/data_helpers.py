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
