"""The per-image ``ground_pose`` dict, and how it changes under flips and camera rotations.

``ground_pose`` (the layout of the info files and of the metainfo) is a dict::

    dict(pitch=deg, roll=deg, height=m, plane=[a, b, c, d], source=str)

``plane`` uses the sign of KITTI's planes files (normal pointing up, ``d`` = height > 0), in the
frame of the 3D labels. Pitch / roll / height and the plane always describe the same ground;
every function here returns a dict whose plane is computed from its pose. Image-space scaling,
cropping and affine warps do not change the ground (the 3D scene is unchanged; only the
intrinsics change).
"""

from __future__ import annotations

import math
from typing import Any, Dict, Optional

import numpy as np

from mogde_plugin.geometry.camera import MIRROR_X, rotate_ground_pose
from mogde_plugin.geometry.pose import (
    ground_normal,
    pose_to_plane,
    pose_to_rotation,
    rotation_to_pose,
)

__all__ = [
    'NOMINAL_GROUND_POSE',
    'flip_ground_pose',
    'make_ground_pose',
    'rotate_ground_pose_dict',
]

#: The nominal KITTI camera pose used when a frame has no ground pose.
NOMINAL_GROUND_POSE = dict(pitch=0.0, roll=0.0, height=1.65)


def _rad(degrees: Any) -> np.ndarray:
    """Degrees -> radians as a 0-d float64 ndarray (so the geometry returns numpy)."""
    return np.asarray(math.radians(float(degrees)), dtype=np.float64)


def make_ground_pose(pitch: float, roll: float, height: float, source: str) -> Dict[str, Any]:
    """A ``ground_pose`` dict with its plane computed from the pose.

    Args:
        pitch: degrees.
        roll: degrees.
        height: camera height above the ground, metres.
        source: where the pose comes from (e.g. ``'lidar'``, ``'nominal'``).

    Returns:
        dict(pitch, roll, height, plane (list of 4 floats, KITTI sign), source).
    """
    plane = pose_to_plane(_rad(pitch), _rad(roll), np.asarray(float(height)))
    return dict(
        pitch=float(pitch),
        roll=float(roll),
        height=float(height),
        plane=[float(v) for v in np.asarray(plane)],
        source=str(source),
    )


def flip_ground_pose(ground_pose: Dict[str, Any]) -> Dict[str, Any]:
    """The ground pose after mirroring the scene ``x -> -x`` (a horizontal image flip).

    ``A' = M A M`` with ``M = diag(-1, 1, 1)`` (see ``geometry.camera.flip_intrinsics``): roll
    changes sign, pitch and height do not; the plane is mirrored ``a -> -a``.

    Args:
        ground_pose: a ``ground_pose`` dict.

    Returns:
        A new ``ground_pose`` dict (same ``source``).
    """
    A = pose_to_rotation(_rad(ground_pose['pitch']), _rad(ground_pose['roll']))
    M = np.asarray(MIRROR_X)
    pitch, roll = rotation_to_pose(M @ A @ M)
    return make_ground_pose(
        math.degrees(float(pitch)),
        math.degrees(float(roll)),
        ground_pose['height'],
        ground_pose['source'],
    )


def rotate_ground_pose_dict(
    ground_pose: Dict[str, Any], R: np.ndarray, t: Optional[np.ndarray] = None
) -> Dict[str, Any]:
    """The ground pose after the camera rotation R about the camera centre ``-t``.

    The 3D labels move as ``X -> R (X + t) - t`` (a rotation about the optical centre of the
    camera whose projection is ``[K | K t]``; ``t = 0`` rotates about the frame's origin).
    The ground rotates with them: ``A' = R A`` (pitch and roll from its normal). The height of
    the rotation centre above the ground does not change, so the height of the frame's origin
    becomes ``EL' = EL + (n - n') . t`` (millimetres for KITTI's 6 cm offset).

    Args:
        ground_pose: a ``ground_pose`` dict.
        R: ``(3, 3)`` rotation.
        t: ``(3,)`` camera offset (default zeros).

    Returns:
        A new ``ground_pose`` dict (same ``source``).
    """
    t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64)
    p = _rad(ground_pose['pitch'])
    r = _rad(ground_pose['roll'])
    A_new = rotate_ground_pose(pose_to_rotation(p, r), np.asarray(R, dtype=np.float64))
    p_new, r_new = rotation_to_pose(A_new)
    n_old = ground_normal(p, r)
    n_new = ground_normal(p_new, r_new)
    height = float(ground_pose['height']) + float((n_old - n_new) @ t)
    return make_ground_pose(
        math.degrees(float(p_new)), math.degrees(float(r_new)), height, ground_pose['source']
    )
