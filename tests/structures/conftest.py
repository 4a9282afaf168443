"""The embedded KITTI frames as a dataset, for the tests of the camera reader on real frames."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest
from data_helpers import EMBEDDED
from mmdet3d.datasets import KittiDataset

from mogde_plugin.datasets.kitti_converter import create_kitti_infos


@pytest.fixture(scope='session')
def kitti_root(tmp_path_factory) -> Path:
    """The embedded frames with their infos (no LiDAR), ``kitti_infos_trainval.pkl``."""
    root = tmp_path_factory.mktemp('kitti') / 'kitti'
    (root / 'training').mkdir(parents=True)
    for sub in ('calib', 'image_2', 'label_2'):
        os.symlink(EMBEDDED / 'training' / sub, root / 'training' / sub)
    os.symlink(EMBEDDED / 'ImageSets', root / 'ImageSets')
    create_kitti_infos(root, root, splits=['trainval'], progress=False)
    return root


@pytest.fixture(scope='session')
def kitti_dataset(kitti_root: Path) -> Callable[[list], KittiDataset]:
    """``kitti_dataset(pipeline)``: the six training frames through ``pipeline``."""

    def build(pipeline: list) -> KittiDataset:
        return KittiDataset(
            data_root=str(kitti_root) + '/',
            ann_file='kitti_infos_trainval.pkl',
            data_prefix=dict(img='training/image_2'),
            pipeline=pipeline,
            modality=dict(use_lidar=False, use_camera=True),
            load_type='fov_image_based',
            box_type_3d='Camera',
            test_mode=False,
            filter_empty_gt=False,
        )

    return build
