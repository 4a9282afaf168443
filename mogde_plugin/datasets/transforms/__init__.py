"""Pose-aware data transforms (registered in mmdet3d's TRANSFORMS on import).

Pipeline order: ``LoadImageFromFileMono3D`` -> ``LoadAnnotations3D`` -> :class:`LoadGroundPose`
-> geometric transforms, each the ``MoGDE`` variant of the stock one
(:class:`MoGDERandomFlip3D`, :class:`RandomCameraPose`, stock ``RandomShiftScale``,
:class:`MoGDEAffineResize`, :class:`MoGDEResize3D`, :class:`MoGDERandomResize3D`)
-> photometric transforms (any) -> :class:`MoGDEPack3DDetInputs`.

Every geometric one is a :class:`CameraTrackingTransform` (the camera bookkeeping of
:mod:`.camera_state`); the camera, box and ground-pose updates they share are in
:mod:`mogde_plugin.structures`.

A pipeline of stock mmdet3d transforms gets the ground-pose labels from
:class:`MoGDEGroundPoseHook` (``custom_hooks``, registered in HOOKS), which puts
:class:`LoadStockGroundPose` before its packer.
"""

from .camera_pose import RandomCameraPose
from .camera_state import CAMERA_KEYS, CameraTrackingTransform
from .formatting import MOGDE_META_KEYS, STOCK_META_KEYS, MoGDEPack3DDetInputs
from .ground_pose import LoadGroundPose, LoadStockGroundPose, ShuffledGroundPose
from .ground_pose_hook import MoGDEGroundPoseHook
from .image_transforms import (
    MoGDEAffineResize,
    MoGDERandomFlip3D,
    MoGDERandomResize3D,
    MoGDEResize3D,
)
from .random_crop_scale import RandomCropScale

__all__ = [
    'CAMERA_KEYS',
    'MOGDE_META_KEYS',
    'STOCK_META_KEYS',
    'CameraTrackingTransform',
    'LoadGroundPose',
    'LoadStockGroundPose',
    'ShuffledGroundPose',
    'MoGDEAffineResize',
    'MoGDEGroundPoseHook',
    'MoGDEPack3DDetInputs',
    'MoGDERandomFlip3D',
    'MoGDERandomResize3D',
    'MoGDEResize3D',
    'RandomCameraPose',
    'RandomCropScale',
]
