"""Camera pose (pitch, roll) <-> rotation A <-> ground normal <-> KITTI ground plane.

Conventions (docs/conventions.md): camera frame x right, y down, z forward; the ground-aligned
frame P0 has the ground at y = EL; ``X_cam = A X_0`` with ``A = R_x(pitch) @ R_z(roll)``;
the ground normal (pointing down, towards the ground) in the camera frame is
``n = A e_y = (-sin r, cos r cos p, cos r sin p)`` and the ground is ``n . X = EL``.
Angles are radians. All functions are batched over leading dims ``(...)``, differentiable, and
accept numpy arrays (then return numpy arrays).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from ._compat import as_tensor, numpy_compatible

__all__ = [
    'pose_to_rotation',
    'rotation_to_pose',
    'ground_normal',
    'normal_to_pose',
    'plane_to_pose',
    'pose_to_plane',
]


def _pair(pitch: Any, roll: Any) -> tuple[Tensor, Tensor]:
    """Both angles as floating tensors (a Python number takes the other's dtype / device)."""
    if isinstance(roll, Tensor) and roll.is_floating_point() and not isinstance(pitch, Tensor):
        pitch = as_tensor(pitch, roll)
    p = as_tensor(pitch)
    return torch.broadcast_tensors(p, as_tensor(roll, p))


@numpy_compatible
def pose_to_rotation(pitch: Tensor | float, roll: Tensor | float) -> Tensor:
    """Rotation from the ground-aligned frame P0 to the camera frame.

    ``A = R_x(pitch) @ R_z(roll)`` and ``X_cam = A X_0``.

    Args:
        pitch: ``(...)`` radians; > 0 means the camera looks down (horizon moves up).
        roll: ``(...)`` radians; > 0 rotates the camera about its z axis so that ``n_x < 0``.

    Returns:
        A: ``(..., 3, 3)``.
    """
    p, r = _pair(pitch, roll)
    cp, sp, cr, sr = torch.cos(p), torch.sin(p), torch.cos(r), torch.sin(r)
    zero = torch.zeros_like(p)
    rows = [
        torch.stack([cr, -sr, zero], dim=-1),
        torch.stack([cp * sr, cp * cr, -sp], dim=-1),
        torch.stack([sp * sr, sp * cr, cp], dim=-1),
    ]
    return torch.stack(rows, dim=-2)


@numpy_compatible
def ground_normal(pitch: Tensor | float, roll: Tensor | float) -> Tensor:
    """Unit ground normal (pointing down, to the ground) in the camera frame: ``n = A e_y``.

    Args:
        pitch: ``(...)`` radians.
        roll: ``(...)`` radians.

    Returns:
        n: ``(..., 3)`` = ``(-sin r, cos r cos p, cos r sin p)``.
    """
    p, r = _pair(pitch, roll)
    cr = torch.cos(r)
    return torch.stack([-torch.sin(r), cr * torch.cos(p), cr * torch.sin(p)], dim=-1)


@numpy_compatible
def normal_to_pose(normal: Tensor) -> tuple[Tensor, Tensor]:
    """Pitch and roll of a ground normal (any positive length; pointing down, ``n_y > 0``).

    ``pitch = atan2(n_z, n_y)``, ``roll = atan2(-n_x, sqrt(n_y^2 + n_z^2))``; both are invariant to
    the length of ``n`` (a normal pointing up, ``n_y < 0``, gives a pitch near +-180 degrees).

    Args:
        normal: ``(..., 3)``.

    Returns:
        (pitch, roll): each ``(...)`` radians.
    """
    if normal.shape[-1] != 3:
        raise ValueError(f'normal_to_pose: expected a (..., 3) normal, got {tuple(normal.shape)}')
    nx, ny, nz = normal.unbind(-1)
    return torch.atan2(nz, ny), torch.atan2(-nx, torch.hypot(ny, nz))


@numpy_compatible
def rotation_to_pose(A: Tensor) -> tuple[Tensor, Tensor]:
    """Pitch and roll of a camera rotation, read from its ground normal ``A e_y``.

    Works for any rotation, including ones with an extra yaw about the ground normal
    (``A = R_x(p) R_z(r) R_y(yaw)`` gives back ``p, r``), which does not change the ground.

    Args:
        A: ``(..., 3, 3)``.

    Returns:
        (pitch, roll): each ``(...)`` radians.
    """
    if A.shape[-2:] != (3, 3):
        raise ValueError(f'rotation_to_pose: expected (..., 3, 3), got {tuple(A.shape)}')
    return normal_to_pose(A[..., :, 1])


@numpy_compatible
def plane_to_pose(plane: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Pose and camera height of a KITTI plane ``a x + b y + c z + d = 0`` (camera frame).

    Either sign of ``(a, b, c, d)`` is accepted: the normal is ``n = s (a, b, c) / |(a, b, c)|``
    with ``s = sign(b)`` flipped so that ``n_y > 0`` (down), and ``EL = n . X`` for any X on the
    plane, i.e. ``EL = -s d / |(a, b, c)|`` (positive when the camera is above the plane).

    Args:
        plane: ``(..., 4)``; ``b`` must be non-zero (the plane cannot contain the y axis).

    Returns:
        (pitch, roll, height): each ``(...)``; radians, radians, metres.
    """
    if plane.shape[-1] != 4:
        raise ValueError(f'plane_to_pose: expected a (..., 4) plane, got {tuple(plane.shape)}')
    abc, d = plane[..., :3], plane[..., 3]
    norm = torch.linalg.vector_norm(abc, dim=-1)
    s = torch.where(abc[..., 1] > 0, 1.0, -1.0).to(plane.dtype)
    n = abc * (s / norm)[..., None]
    pitch, roll = normal_to_pose(n)
    return pitch, roll, -s * d / norm


@numpy_compatible
def pose_to_plane(pitch: Tensor | float, roll: Tensor | float, height: Tensor | float) -> Tensor:
    """KITTI plane ``(a, b, c, d)`` of the ground at distance ``height`` below the camera.

    Uses the sign of KITTI's planes files: ``(a, b, c) = -n`` (normal pointing up, ``b < 0``) and
    ``d = height > 0``; ``(a, b, c)`` has unit length.

    Args:
        pitch: ``(...)`` radians.
        roll: ``(...)`` radians.
        height: ``(...)`` metres (camera height EL).

    Returns:
        plane: ``(..., 4)``.
    """
    n = ground_normal(pitch, roll)
    h = as_tensor(height, n)
    n, h = torch.broadcast_tensors(n, h[..., None])
    return torch.cat([-n, h[..., :1]], dim=-1)
