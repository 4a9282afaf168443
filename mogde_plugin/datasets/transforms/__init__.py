"""Pose-aware data transforms (registered in mmdet3d's TRANSFORMS on import).

Pipeline order: ``LoadImageFromFileMono3D`` -> ``LoadAnnotations3D`` -> :class:`LoadGroundPose`
-> geometric transforms, each the ``MoGDE`` variant of the stock one
(:class:`MoGDERandomFlip3D`, :class:`RandomCameraPose`, stock ``RandomShiftScale``,
:class:`MoGDEAffineResize`, :class:`MoGDEResize3D`, :class:`MoGDERandomResize3D`)
-> photometric transforms (any) -> :class:`MoGDEPack3DDetInputs`.
"""

from .camera_pose import RandomCameraPose, rotate_camera_boxes
from .camera_state import CAMERA_KEYS, compose_projection, split_projection
from .formatting import MOGDE_META_KEYS, STOCK_META_KEYS, MoGDEPack3DDetInputs
from .ground_pose import (
    LoadGroundPose,
    flip_ground_pose,
    make_ground_pose,
    rotate_ground_pose_dict,
)
from .image_transforms import (
    MoGDEAffineResize,
    MoGDERandomFlip3D,
    MoGDERandomResize3D,
    MoGDEResize3D,
)

__all__ = [
    'CAMERA_KEYS',
    'MOGDE_META_KEYS',
    'STOCK_META_KEYS',
    'LoadGroundPose',
    'MoGDEAffineResize',
    'MoGDEPack3DDetInputs',
    'MoGDERandomFlip3D',
    'MoGDERandomResize3D',
    'MoGDEResize3D',
    'RandomCameraPose',
    'compose_projection',
    'flip_ground_pose',
    'make_ground_pose',
    'rotate_camera_boxes',
    'rotate_ground_pose_dict',
    'split_projection',
]
