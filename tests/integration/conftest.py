"""Fixtures of the integration tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from _helpers import convert_kitti_mini


@pytest.fixture(scope='session')
def data_root(tmp_path_factory) -> Path:
    """The embedded frames with freshly converted infos, in a temp folder."""
    return convert_kitti_mini(tmp_path_factory.mktemp('kitti'))
