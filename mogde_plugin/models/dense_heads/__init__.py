"""mogde_plugin.models.dense_heads."""

from .camera_pose_head import MoGDECameraPoseHead

__all__ = ['MoGDECameraPoseHead']
