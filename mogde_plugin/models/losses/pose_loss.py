"""The paper's camera-pose loss ``L_pose = || A - g(y_gp, y_vp) ||_1`` (Sec. 3.1.1).

``A`` is the ground-truth rotation from the ground-aligned frame P0 to the camera
(``mogde_plugin.geometry.pose_to_rotation``) and ``g(y_gp, y_vp)`` the rotation the pose head
derives from its predicted horizon and vanishing point
(``mogde_plugin.geometry.pose_from_horizon_vp``). The loss is the L1 norm of the difference of
the two 3x3 matrices: the sum of the absolute differences of their nine entries, per image,
then reduced over the batch.

For small errors the L1 norm is about ``2 |d_pitch| + 2 |d_roll|`` (radians): an error of 1
degree gives about 0.035.
"""

from __future__ import annotations

from typing import Optional

from mmdet.models.losses.utils import weight_reduce_loss
from mmdet3d.registry import MODELS
from torch import Tensor, nn

__all__ = ['MoGDEPoseLoss', 'rotation_l1']


def rotation_l1(pred: Tensor, target: Tensor) -> Tensor:
    """Entry-wise L1 norm of the difference of two batches of 3x3 matrices.

    Args:
        pred: ``(B, 3, 3)`` predicted rotations.
        target: ``(B, 3, 3)`` ground-truth rotations.

    Returns:
        ``(B,)``: ``sum_ij |pred_ij - target_ij|`` per image.
    """
    if pred.shape[-2:] != (3, 3) or pred.shape != target.shape:
        raise ValueError(
            'rotation_l1: expected pred and target of the same shape (B, 3, 3), got '
            f'{tuple(pred.shape)} and {tuple(target.shape)}'
        )
    return (pred - target).abs().sum(dim=(-2, -1))


@MODELS.register_module()
class MoGDEPoseLoss(nn.Module):
    """``L_pose = || A_pred - A_gt ||_1`` per image, reduced over the batch.

    Args:
        reduction: ``'mean'`` (default; the mean over images of the per-image L1 norm),
            ``'sum'`` or ``'none'``.
        loss_weight: multiplier of the loss.
    """

    def __init__(self, reduction: str = 'mean', loss_weight: float = 1.0) -> None:
        super().__init__()
        if reduction not in ('none', 'mean', 'sum'):
            raise ValueError(f'MoGDEPoseLoss: unknown reduction {reduction!r}')
        self.reduction = reduction
        self.loss_weight = float(loss_weight)

    def forward(
        self,
        pred: Tensor,
        target: Tensor,
        weight: Optional[Tensor] = None,
        avg_factor: Optional[float] = None,
        reduction_override: Optional[str] = None,
    ) -> Tensor:
        """Compute the loss.

        Args:
            pred: ``(B, 3, 3)`` rotation ``g(y_gp, y_vp)`` from the predicted horizon and vp.
            target: ``(B, 3, 3)`` ground-truth rotation A.
            weight: optional ``(B,)`` per-image weights (e.g. 0 for images whose pose label is
                only a nominal fallback).
            avg_factor: optional divisor replacing the number of images in ``'mean'``.
            reduction_override: overrides ``reduction`` for this call.

        Returns:
            A scalar (or ``(B,)`` with ``'none'``).
        """
        reduction = reduction_override if reduction_override else self.reduction
        loss = rotation_l1(pred, target.to(pred.dtype))
        if weight is not None:
            weight = weight.to(loss.dtype).reshape(loss.shape)
        if avg_factor is None and weight is not None and reduction == 'mean':
            # Weighted mean: average over the images that count, not over the whole batch.
            avg_factor = weight.sum()
        return self.loss_weight * weight_reduce_loss(loss, weight, reduction, avg_factor)
