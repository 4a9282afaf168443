"""CenterNet-style heatmap targets shared by the keypoint cores (GUPNet, MonoPair): the
Gaussian radius of a box, which keypoints get a target, and the per-class mean sizes the size
codes are relative to."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = [
    'KITTI_MEAN_SIZES',
    'as_mean_sizes',
    'centernet_gaussian_radius',
    'centernet_radii',
    'keypoints_in_map',
]

#: GUPNet's KITTI class mean sizes (l, h, w) in metres, for mmdet3d's KITTI label order
#: ('Pedestrian', 'Cyclist', 'Car').
KITTI_MEAN_SIZES = (
    (0.84422524, 1.76255119, 0.66068622),
    (1.76282397, 1.73698127, 0.59706367),
    (3.88311640418, 1.52563191462, 1.62856739989),
)


def centernet_gaussian_radius(height: float, width: float, min_overlap: float = 0.7) -> float:
    """CenterNet's heatmap radius for a box of ``height x width`` (as GUPNet uses it).

    The smallest of the three quadratic-root bounds of CornerNet, in CenterNet's original form
    ``r = (b + sqrt(b^2 - 4 a c)) / 2`` (mmdet's ``gaussian_radius`` divides by ``2 a``
    instead and gives smaller radii).

    Args:
        height, width: box size (any unit; the radius is in the same unit).
        min_overlap: the IoU bound.

    Returns:
        The radius (not rounded).
    """
    b1 = height + width
    c1 = width * height * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (height + width)
    c2 = (1 - min_overlap) * width * height
    r2 = (b2 + math.sqrt(b2**2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (height + width)
    c3 = (min_overlap - 1) * width * height
    r3 = (b3 + math.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def centernet_radii(size_2d: Tensor, min_overlap: float = 0.7) -> list[int]:
    """Heatmap radii of boxes: :func:`centernet_gaussian_radius` truncated to an int, >= 0.

    Args:
        size_2d: ``(K, 2)`` box sizes ``(w, h)`` (cells).
        min_overlap: the IoU bound.

    Returns:
        K radii (cells).
    """
    return [
        max(0, int(centernet_gaussian_radius(float(h), float(w), min_overlap)))
        for w, h in size_2d.tolist()
    ]


def keypoints_in_map(
    cells: Tensor, labels: Tensor, feat_size: tuple[int, int], num_classes: int
) -> Tensor:
    """Which keypoints lie on the feature map and carry a valid class.

    Args:
        cells: ``(M, 2)`` ``(x, y)`` cells (floored coordinates).
        labels: ``(M,)`` class indices.
        feat_size: ``(h, w)`` of the feature map.
        num_classes: labels must lie in ``[0, num_classes)``.

    Returns:
        ``(M,)`` bool.
    """
    h, w = feat_size
    return (
        (cells[:, 0] >= 0)
        & (cells[:, 0] < w)
        & (cells[:, 1] >= 0)
        & (cells[:, 1] < h)
        & (labels >= 0)
        & (labels < num_classes)
    )


def as_mean_sizes(mean_sizes: Sequence[Sequence[float]], owner: str) -> Tensor:
    """Per-class mean sizes as a ``(num_classes, 3)`` float tensor of ``(l, h, w)``.

    Raises:
        ValueError: naming ``owner`` when the shape is not ``(num_classes, 3)``.
    """
    sizes = torch.as_tensor(mean_sizes, dtype=torch.float32)
    if sizes.ndim != 2 or sizes.shape[1] != 3:
        raise ValueError(
            f'{owner}: mean_sizes must be (num_classes, 3) (l, h, w), got shape '
            f'{tuple(sizes.shape)}'
        )
    return sizes
