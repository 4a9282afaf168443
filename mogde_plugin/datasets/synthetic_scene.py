"""The scene of a synthetic KITTI-layout frame: its settings, its camera pose, its geometry.

The camera (docs/conventions.md): the rendered camera frame is the ground-aligned frame P0
rotated by ``A = R_x(pitch) R_z(roll)`` (`pose_rotation`); the ground is ``n . X = EL`` with
``n = A e_y``. A label's bottom centre is ``A (x, EL, z)`` for its source ``(x, z)``; its yaw is
the source yaw carried through A (:func:`~mogde_plugin.geometry.camera.rotate_yaw`). The
rendered box IS the labelled box (upright in the camera frame, as KITTI's labels are), so the
labels are exactly the ground truth of the image; its bottom face is tilted against the ground
by the pose (a corner of a 4 m car sits 7 cm off the ground at 2 degrees).

A frame's pitch and roll are ``pose_sigma`` times its variates (`draw_pose_variates`,
`frame_pose`), so the same variates at another ``pose_sigma`` give the same scene under a
scaled pose perturbation.

Pure numpy (no mmdet3d import).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Mapping, Sequence, Tuple

import numpy as np

from ..geometry.pose import pose_to_rotation

__all__ = [
    'KITTI_IMAGE_SIZE',
    'OCCLUSION_LEVELS',
    'POSE_DISTRIBUTIONS',
    'SyntheticKittiConfig',
    'box_corners',
    'clip_polygon',
    'draw_pose_variates',
    'frame_pose',
    'pose_rotation',
    'scaled_projection',
]

#: occluded share thresholds of KITTI occlusion levels 0 and 1 (level 2 above the second)
OCCLUSION_LEVELS = (0.1, 0.5)
#: pitch / roll distributions: ``normal`` (std sigma, cut at 3 sigma), ``uniform`` (|x| <= sigma)
POSE_DISTRIBUTIONS = ('normal', 'uniform')
#: KITTI's image size, assumed for a calibration file without an image beside it
KITTI_IMAGE_SIZE = (1242, 375)


@dataclass(frozen=True)
class SyntheticKittiConfig:
    """Rendering settings of one synthetic data set.

    Attributes:
        size: ``(width, height)`` of the rendered images; the source P2 is rescaled to it.
            KITTI's own size by default: the KITTI difficulty levels count objects by their
            2D box height in pixels (25 px for moderate), so at a reduced size (e.g. 640 x 192)
            they count only near objects; a detector's pipeline resizes the input anyway.
        pose_sigma: degrees; scale of the per-frame pitch and roll.
        pose_dist: one of :data:`POSE_DISTRIBUTIONS`.
        height: nominal camera height above the ground (m).
        height_sigma: std of the per-frame camera height (m, cut at 3 sigma).
        lidar_points: points of the synthetic ground scan.
        min_visible_pixels: an object with fewer visible pixels is left out of the labels.
        noise: std of the per-pixel image noise (grey levels).
    """

    size: Tuple[int, int] = (1242, 375)
    pose_sigma: float = 1.0
    pose_dist: str = 'normal'
    height: float = 1.65
    height_sigma: float = 0.03
    lidar_points: int = 1500
    min_visible_pixels: int = 4
    noise: float = 2.0

    def __post_init__(self) -> None:
        w, h = self.size
        if int(w) < 16 or int(h) < 16:
            raise ValueError(f'size must be at least 16 x 16 pixels, got {self.size}')
        if not (math.isfinite(self.pose_sigma) and self.pose_sigma >= 0):
            raise ValueError(
                f'pose_sigma must be a finite angle >= 0 degrees, got {self.pose_sigma}'
            )
        if self.pose_dist not in POSE_DISTRIBUTIONS:
            raise ValueError(
                f'pose_dist must be one of {POSE_DISTRIBUTIONS}, got {self.pose_dist!r}'
            )
        if not (0.5 <= self.height <= 5.0) or not (0 <= self.height_sigma <= 0.5):
            raise ValueError(
                f'height {self.height} m / height_sigma {self.height_sigma} m out of range '
                '(0.5-5 m / 0-0.5 m)'
            )


# --------------------------------------------------------------------------- geometry


def scaled_projection(
    P: np.ndarray, src_size: Sequence[int], dst_size: Sequence[int]
) -> np.ndarray:
    """A 3x4 projection matrix for the image resized from ``src_size`` to ``dst_size``.

    Pixel-centre convention (docs/conventions.md): ``u' = s (u + 0.5) - 0.5``.

    Args:
        P: ``(3, 4)``.
        src_size / dst_size: ``(width, height)``.

    Returns:
        ``(3, 4)`` = ``T @ P``, ``T = [[sx, 0, (sx-1)/2], [0, sy, (sy-1)/2], [0, 0, 1]]``.
    """
    sx = float(dst_size[0]) / float(src_size[0])
    sy = float(dst_size[1]) / float(src_size[1])
    T = np.array([[sx, 0.0, (sx - 1) / 2], [0.0, sy, (sy - 1) / 2], [0.0, 0.0, 1.0]])
    return T @ np.asarray(P, dtype=np.float64)


def clip_polygon(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The part of a convex polygon in the half-space ``normal . p + offset >= 0``.

    Sutherland-Hodgman against one plane (3D) or line (2D).

    Args:
        poly: ``(N, D)`` vertices in order.
        normal: ``(D,)``.
        offset: scalar.

    Returns:
        ``(M, D)`` vertices in order (``M = 0`` when nothing is left).
    """
    if len(poly) == 0:
        return poly
    dist = poly @ normal + offset
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        da, db = dist[i], dist[(i + 1) % n]
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            out.append(a + (b - a) * (da / (da - db)))
    return np.asarray(out, dtype=poly.dtype).reshape(-1, poly.shape[1])


def box_corners(loc: np.ndarray, dims_hwl: np.ndarray, ry: float) -> np.ndarray:
    """``(8, 3)`` corners of a KITTI box: bottom 0-3, top 4-7 (0: +x +z, 1: +x -z, 2: -x -z,
    3: -x +z in the box frame; x along the heading, y down, bottom centre at ``loc``)."""
    h, w, length = dims_hwl
    x = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * length / 2
    z = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * w / 2
    y = np.array([0, 0, 0, 0, -h, -h, -h, -h], dtype=np.float64)
    c, s = math.cos(ry), math.sin(ry)
    # rotation about the camera y axis by ry: heading (cos ry, 0, -sin ry)
    xr = c * x + s * z
    zr = -s * x + c * z
    return np.stack([xr, y, zr], axis=1) + loc


def pose_rotation(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """``(3, 3)`` float64 ``A`` of a pose given in degrees."""
    return np.asarray(
        pose_to_rotation(np.array(math.radians(pitch_deg)), np.array(math.radians(roll_deg))),
        dtype=np.float64,
    )


def draw_pose_variates(rng: np.random.Generator) -> Dict[str, np.ndarray]:
    """The frame's pose variates of every distribution, drawn in a fixed order.

    Returns:
        dict ``normal`` (``(2,)`` standard normal, cut at +-3) and ``uniform`` (``(2,)`` in
        [-1, 1]), each for (pitch, roll); ``height`` (standard normal, cut at +-3).
    """
    normal = np.clip(rng.standard_normal(2), -3.0, 3.0)
    uniform = rng.uniform(-1.0, 1.0, 2)
    height = float(np.clip(rng.standard_normal(), -3.0, 3.0))
    return dict(normal=normal, uniform=uniform, height=np.float64(height))


def frame_pose(
    variates: Mapping[str, np.ndarray], config: SyntheticKittiConfig
) -> Tuple[float, float, float]:
    """``(pitch_deg, roll_deg, height_m)`` of a frame from its variates."""
    pitch, roll = (float(v) * config.pose_sigma for v in variates[config.pose_dist])
    height = config.height + config.height_sigma * float(variates['height'])
    return pitch, roll, height
