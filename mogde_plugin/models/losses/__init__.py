"""mogde_plugin.models.losses: the camera-pose loss of the GDE."""

from .pose_loss import MoGDEPoseLoss, rotation_l1

__all__ = ['MoGDEPoseLoss', 'rotation_l1']
