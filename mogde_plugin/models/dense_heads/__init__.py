"""mogde_plugin.models.dense_heads: the camera pose head of the GDE (the detection heads live in
their cores, :mod:`mogde_plugin.models.cores`)."""

from .camera_pose_head import MoGDECameraPoseHead

__all__ = ['MoGDECameraPoseHead']
