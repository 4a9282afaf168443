"""M3D-RPN's training samples: ignored objects, the anchors that enter the losses, their weights.

M3D-RPN (Brazil and Liu, ICCV 2019; ``determine_ignores``, ``RPN_3D_loss``):

* an object is an ignore region, not a target, when its class is an ignore class (``Van``),
  its visibility is below ``min_gt_vis`` (0.65; the visibility of a KITTI occlusion state is
  1, 0.66, 0.33, 0 for states 0, 1, 2, 3) or its 2D box is lower than ``min_gt_h`` (32 px of
  a 512 px input, i.e. 0.0625 input heights);
* per image of N anchors, at most ``round(N box_samples fg_fraction)`` foreground and
  ``round(N box_samples) - #fg`` background anchors are used (box_samples = fg_fraction =
  0.2), the hardest ones when there are more: the lowest predicted probability of their
  target class (their object's class, or background);
* over the batch, each foreground sample weighs ``fg_fraction / (1 - fg_fraction) #bg / #fg``
  in the classification loss, each background sample 1.

Pure torch, no mmdet3d imports.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    'VISIBILITY_OF_OCCLUSION',
    'foreground_weight',
    'hardest',
    'ignored_objects',
    'sample_counts',
    'visibility',
]

#: M3D-RPN's visibility of each KITTI occlusion state (0 fully visible ... 3 unknown)
VISIBILITY_OF_OCCLUSION = (1.0, 0.66, 0.33, 0.0)


def visibility(occluded: Tensor) -> Tensor:
    """M3D-RPN's visibility of KITTI occlusion states.

    Args:
        occluded: ``(M,)`` integer states 0..3, or -1 where the state is not recorded.

    Returns:
        ``(M,)`` float32: :data:`VISIBILITY_OF_OCCLUSION` of each state, 1 for -1.

    Raises:
        ValueError: a state outside -1..3.
    """
    occluded = torch.as_tensor(occluded).long()
    if occluded.numel() and (occluded.min() < -1 or occluded.max() > 3):
        raise ValueError(f'KITTI occlusion states are 0..3 (-1: not recorded), got {occluded}')
    table = torch.tensor((1.0,) + VISIBILITY_OF_OCCLUSION, device=occluded.device)
    return table[occluded + 1]


def ignored_objects(
    labels: Tensor,
    occluded: Tensor,
    heights: Tensor,
    img_height: float,
    min_visibility: float = 0.65,
    min_height: float = 0.0625,
) -> Tensor:
    """Which objects M3D-RPN turns into ignore regions.

    Args:
        labels: ``(M,)`` class indices; a negative label marks an object of an ignore class.
        occluded: ``(M,)`` KITTI occlusion states (:func:`visibility`).
        heights: ``(M,)`` 2D box heights, input pixels.
        img_height: input image height, pixels.
        min_visibility: M3D-RPN's ``min_gt_vis`` (0.65).
        min_height: M3D-RPN's ``min_gt_h`` in input heights (0.0625).

    Returns:
        ``(M,)`` bool: ignored (negative label, visibility below ``min_visibility`` or height
        below ``min_height * img_height``).
    """
    labels = torch.as_tensor(labels)
    heights = torch.as_tensor(heights)
    vis = visibility(torch.as_tensor(occluded, device=labels.device))
    return (labels < 0) | (vis < min_visibility) | (heights < min_height * img_height)


def sample_counts(
    num_anchors: int,
    num_fg: int,
    num_bg: int,
    box_samples: float = 0.2,
    fg_fraction: float = 0.2,
) -> tuple[int, int]:
    """How many foreground and background anchors of an image enter the losses.

    Args:
        num_anchors: anchors of the image (N).
        num_fg, num_bg: its foreground and background anchors.
        box_samples: M3D-RPN's ``box_samples`` (0.2): samples per anchor.
        fg_fraction: M3D-RPN's ``fg_fraction`` (0.2).

    Returns:
        ``(min(round(N box_samples fg_fraction), num_fg),
        min(round(N box_samples - fg), num_bg))`` (Python's round, half to even).
    """
    fg = min(round(num_anchors * box_samples * fg_fraction), num_fg)
    bg = min(round(num_anchors * box_samples - fg), num_bg)
    return int(fg), int(bg)


def hardest(indices: Tensor, scores: Tensor, k: int) -> Tensor:
    """The ``k`` of ``indices`` with the lowest ``scores`` (M3D-RPN's hard examples).

    Args:
        indices: ``(M,)`` candidate anchor indices.
        scores: ``(M,)`` each candidate's predicted probability of its target class.
        k: how many to keep.

    Returns:
        ``(min(k, M),)`` indices, lowest score first; all of ``indices`` (in their order)
        unless ``0 < k < M``, as M3D-RPN.
    """
    if not 0 < k < len(indices):
        return indices
    return indices[torch.argsort(scores, stable=True)[:k]]


def foreground_weight(num_fg: int, num_bg: int, fg_fraction: float = 0.2) -> float:
    """Classification weight of each foreground sample (background samples weigh 1).

    Args:
        num_fg, num_bg: sampled foreground and background anchors of the batch (``num_fg >
            0``).
        fg_fraction: M3D-RPN's ``fg_fraction``.

    Returns:
        ``fg_fraction / (1 - fg_fraction) * num_bg / num_fg``.
    """
    if num_fg <= 0 or not 0 < fg_fraction < 1:
        raise ValueError(
            f'foreground_weight: need num_fg > 0 and 0 < fg_fraction < 1, got {num_fg}, '
            f'{fg_fraction}'
        )
    return fg_fraction / (1 - fg_fraction) * num_bg / num_fg
