"""The M3D-RPN-style core (configs in ``projects/M3DRPN``): head, anchor coder with the anchor
priors' statistics, anchor geometry, training-sample selection, depth-aware convolution, the
ignore-region data step and the two-stage training hook."""

from .anchor_coder import (
    MoGDEM3DRPNAnchorCoder,
    anchor_statistics,
    frame_objects,
    label_frame_objects,
)
from .depth_aware_conv import BandedConv2d, DepthAwareConv2d
from .export import M3DRPNOnnxCore
from .head import MoGDEM3DRPNHead
from .ignore_regions import MoGDEM3DRPNIgnoreRegions
from .two_stage_hook import MoGDEM3DRPNTwoStageHook

__all__ = [
    'BandedConv2d',
    'DepthAwareConv2d',
    'M3DRPNOnnxCore',
    'MoGDEM3DRPNAnchorCoder',
    'MoGDEM3DRPNHead',
    'MoGDEM3DRPNIgnoreRegions',
    'MoGDEM3DRPNTwoStageHook',
    'anchor_statistics',
    'frame_objects',
    'label_frame_objects',
]
