"""Intrinsics under image augmentation, camera rotations (pose perturbation), projection.

Image-space warps: a pixel ``(u, v)`` of the original image lands at ``T (u, v, 1)`` in the
warped image (T a 3x3 affine, last row ``(0, 0, 1)``), so the warped image is seen through
``K' = T K`` by the SAME 3D scene (the ground normal and height do not change). Resize, crop and
SMOKE's AffineResize ``trans_mat`` are such T. Pixel coordinates follow docs/conventions.md
(integer coordinates are pixel centres).

A horizontal flip is different: no K with positive focal length maps the scene to the flipped
image, so :func:`flip_intrinsics` keeps ``f_x > 0`` and mirrors the SCENE instead,
``X -> M X`` with ``M = diag(-1, 1, 1)``: the flipped image of the mirrored scene through the
returned K equals the flipped original image. Mirroring maps the normal
``(n_x, n_y, n_z) -> (-n_x, n_y, n_z)``, i.e. roll -> -roll, pitch unchanged, and a box's
KITTI ``rotation_y`` -> ``pi - rotation_y``, its location ``x -> -x``.

A camera rotation R (the pose perturbation of the data pipeline) acts on camera coordinates:
a point at ``X`` in the old camera frame is at ``R X`` in the new one. Its pixel moves by the
homography ``H = K R K^-1``, the ground rotation becomes ``A' = R A`` and yaw angles change by
the rotated heading.

All functions are batched over leading dims ``(...)``, differentiable and accept numpy arrays.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._compat import as_tensor, numpy_compatible
from .pose import pose_to_rotation

__all__ = [
    'scale_intrinsics',
    'crop_intrinsics',
    'affine_intrinsics',
    'flip_intrinsics',
    'rotation_homography',
    'rotation_from_pose_delta',
    'rotate_points',
    'rotate_yaw',
    'rotate_ground_pose',
    'project_points',
    'MIRROR_X',
]

#: The scene mirror that goes with :func:`flip_intrinsics`: ``X -> MIRROR_X @ X``.
MIRROR_X = ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _check_k(K: Tensor, name: str) -> None:
    if K.shape[-2:] != (3, 3):
        raise ValueError(f'{name}: expected K of shape (..., 3, 3), got {tuple(K.shape)}')


def _affine(rows: list[list[Tensor]]) -> Tensor:
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


@numpy_compatible
def affine_intrinsics(K: Tensor, T: Tensor) -> Tensor:
    """``K' = T K`` for an image-space affine ``[u', v', 1] = T [u, v, 1]``.

    Args:
        K: ``(..., 3, 3)``.
        T: ``(..., 3, 3)`` or ``(..., 2, 3)`` (e.g. SMOKE's AffineResize ``trans_mat``, which maps
            original-image pixels to network-input pixels); a 2x3 is completed with
            ``(0, 0, 1)``. A T with rotation or shear gives a K' that is no longer upper
            triangular; every function of this package handles a general invertible K.

    Returns:
        K': ``(..., 3, 3)``.
    """
    _check_k(K, 'affine_intrinsics')
    T = as_tensor(T, K)
    if T.shape[-2:] == (2, 3):
        last = torch.zeros(*T.shape[:-2], 1, 3, dtype=T.dtype, device=T.device)
        last[..., 0, 2] = 1.0
        T = torch.cat([T, last], dim=-2)
    elif T.shape[-2:] != (3, 3):
        raise ValueError(f'affine_intrinsics: expected T (..., 2|3, 3), got {tuple(T.shape)}')
    return T @ K


@numpy_compatible
def scale_intrinsics(
    K: Tensor, sx: Tensor | float, sy: Tensor | float, *, half_pixel: bool = True
) -> Tensor:
    """Intrinsics of the image resized by factors ``(sx, sy)`` (new size = old size * s).

    With ``half_pixel=True`` (default) pixel centres map as in ``cv2.resize`` / ``mmcv.imresize``
    under the pixel-centre convention: ``u' = sx (u + 0.5) - 0.5``, so ``K' = T K`` with
    ``T = [[sx, 0, (sx - 1) / 2], [0, sy, (sy - 1) / 2], [0, 0, 1]]``. With
    ``half_pixel=False``, ``u' = sx u`` (what mmdet3d's ``Resize3D`` does to ``cam2img``; it
    differs by ``(s - 1) / 2`` pixels).

    Args:
        K: ``(..., 3, 3)``.
        sx: horizontal factor, scalar or ``(...)``.
        sy: vertical factor, scalar or ``(...)``.
        half_pixel: see above (keyword only).

    Returns:
        K': ``(..., 3, 3)``.
    """
    _check_k(K, 'scale_intrinsics')
    sx, sy = torch.broadcast_tensors(as_tensor(sx, K), as_tensor(sy, K))
    zero, one = torch.zeros_like(sx), torch.ones_like(sx)
    tx, ty = ((sx - 1) / 2, (sy - 1) / 2) if half_pixel else (zero, zero)
    T = _affine([[sx, zero, tx], [zero, sy, ty], [zero, zero, one]])
    return T @ K


@numpy_compatible
def crop_intrinsics(K: Tensor, x0: Tensor | float, y0: Tensor | float) -> Tensor:
    """Intrinsics of the crop whose top-left pixel is ``(x0, y0)`` of the original image.

    ``u' = u - x0``, ``v' = v - y0`` (negative offsets = padding on the left / top).

    Args:
        K: ``(..., 3, 3)``.
        x0: column offset, scalar or ``(...)``.
        y0: row offset, scalar or ``(...)``.

    Returns:
        K': ``(..., 3, 3)``.
    """
    _check_k(K, 'crop_intrinsics')
    x0, y0 = torch.broadcast_tensors(as_tensor(x0, K), as_tensor(y0, K))
    zero, one = torch.zeros_like(x0), torch.ones_like(x0)
    T = _affine([[one, zero, -x0], [zero, one, -y0], [zero, zero, one]])
    return T @ K


@numpy_compatible
def flip_intrinsics(K: Tensor, width: Tensor | float) -> Tensor:
    """Intrinsics for a horizontally flipped image of width W (``mmcv.imflip``: ``j -> W-1-j``).

    Returns ``K' = F K M`` with ``F = [[-1, 0, W - 1], [0, 1, 0], [0, 0, 1]]`` and
    ``M = diag(-1, 1, 1)``: for a zero-skew K, ``f_x`` stays positive, ``c_x' = W - 1 - c_x``
    (and a skew term changes sign). ``K'`` images the MIRRORED scene ``M X`` (``x -> -x``) at the
    flipped pixel: ``proj(K', M X) = (W - 1 - u, v)``. Consequences: the ground normal becomes
    ``M n`` (roll -> -roll, pitch unchanged, height unchanged), ``A' = M A M``, box centres
    ``x -> -x``, KITTI ``rotation_y -> pi - rotation_y``.

    Args:
        K: ``(..., 3, 3)``.
        width: image width W in pixels, scalar or ``(...)``.

    Returns:
        K': ``(..., 3, 3)``.
    """
    _check_k(K, 'flip_intrinsics')
    w = as_tensor(width, K)
    zero, one = torch.zeros_like(w), torch.ones_like(w)
    F = _affine([[-one, zero, w - 1], [zero, one, zero], [zero, zero, one]])
    M = torch.tensor(MIRROR_X, dtype=K.dtype, device=K.device)
    return F @ K @ M


@numpy_compatible
def rotation_homography(K: Tensor, R: Tensor) -> Tensor:
    """Pixel motion of a camera rotation: ``H = K R K^-1``.

    Direction: R acts on camera coordinates (a point at X before is at ``R X`` after, same
    camera centre). A point imaged at pixel p before is imaged at ``p' ~ H p`` after, so
    ``H`` maps old pixels to new pixels. To warp the image, ``cv2.warpPerspective(img, H, size)``
    (it samples ``dst(p') = src(H^-1 p')``). The warped image is seen through the same K.

    Args:
        K: ``(..., 3, 3)``.
        R: ``(..., 3, 3)``.

    Returns:
        H: ``(..., 3, 3)``.
    """
    _check_k(K, 'rotation_homography')
    return K @ as_tensor(R, K) @ torch.linalg.inv(K)


@numpy_compatible
def rotation_from_pose_delta(
    dpitch: Tensor | float,
    droll: Tensor | float,
    pitch: Tensor | float | None = None,
    roll: Tensor | float | None = None,
) -> Tensor:
    """Camera rotation R that perturbs the pose by ``(dpitch, droll)``.

    Without the current pose, ``R = R_x(dpitch) R_z(droll)`` (= ``pose_to_rotation``): exact for
    a camera at zero pose; for a posed camera the pose of ``R A`` differs from
    ``(pitch + dpitch, roll + droll)`` at second order (about ``dpitch * droll``-sized terms).
    With the current ``pitch`` and ``roll`` given, ``R = A(p + dp, r + dr) A(p, r)^T``, so
    ``rotation_to_pose(R A) == (p + dp, r + dr)`` exactly.

    Args:
        dpitch: ``(...)`` radians.
        droll: ``(...)`` radians.
        pitch: optional current pitch ``(...)``.
        roll: optional current roll ``(...)`` (give both or neither).

    Returns:
        R: ``(..., 3, 3)``.
    """
    if (pitch is None) != (roll is None):
        raise ValueError('rotation_from_pose_delta: give both pitch and roll, or neither')
    if pitch is None:
        return pose_to_rotation(dpitch, droll)
    A0 = pose_to_rotation(pitch, roll)
    dp = as_tensor(dpitch, A0)
    dr = as_tensor(droll, A0)
    A1 = pose_to_rotation(as_tensor(pitch, A0) + dp, as_tensor(roll, A0) + dr)
    return A1 @ A0.transpose(-1, -2)


@numpy_compatible
def rotate_points(X: Tensor, R: Tensor) -> Tensor:
    """``X -> R X`` for points ``(..., N, 3)`` (camera coordinates after the rotation R).

    Args:
        X: ``(..., N, 3)``.
        R: ``(..., 3, 3)``.

    Returns:
        ``(..., N, 3)``.
    """
    return X @ as_tensor(R, X).transpose(-1, -2)


@numpy_compatible
def rotate_yaw(ry: Tensor, R: Tensor) -> Tensor:
    """KITTI ``rotation_y`` of boxes after the camera rotation R.

    A box with ``rotation_y = ry`` has heading (its local x axis) ``h = (cos ry, 0, -sin ry)``
    in camera coordinates. After the rotation the heading is ``R h``; boxes stay parameterised
    by a yaw about the camera's y axis, so the heading is projected onto the camera's x-z plane
    (its y component dropped): ``ry' = atan2(-(R h)_z, (R h)_x)``. For R about the y axis by
    ``a`` this is exactly ``ry + a``; for small pitch / roll perturbations the box's remaining
    tilt is not representable and is dropped. Result in ``(-pi, pi]``.

    Args:
        ry: ``(..., N)`` radians.
        R: ``(..., 3, 3)``.

    Returns:
        ``(..., N)`` radians.
    """
    R = as_tensor(R, ry)
    h = torch.stack([torch.cos(ry), torch.zeros_like(ry), -torch.sin(ry)], dim=-1)
    hr = h @ R.transpose(-1, -2)
    return torch.atan2(-hr[..., 2], hr[..., 0])


@numpy_compatible
def rotate_ground_pose(A: Tensor, R: Tensor) -> Tensor:
    """Ground rotation after the camera rotation R: ``A' = R A`` (normal ``n' = R n``).

    Args:
        A: ``(..., 3, 3)``.
        R: ``(..., 3, 3)``.

    Returns:
        A': ``(..., 3, 3)``; ``rotation_to_pose(A')`` gives its pitch and roll.
    """
    return as_tensor(R, A) @ A


@numpy_compatible
def project_points(K: Tensor, X: Tensor) -> tuple[Tensor, Tensor]:
    """Pinhole projection of camera-frame points.

    Args:
        K: ``(..., 3, 3)``.
        X: ``(..., N, 3)``.

    Returns:
        (uv ``(..., N, 2)`` = ``(K X)_xy / (K X)_z``, depth ``(..., N)`` = ``(K X)_z`` (the
        point's z for a K whose last row is ``(0, 0, 1)``)). Points with depth <= 0 are behind
        the camera; their uv is returned as computed (callers mask them).
    """
    _check_k(K, 'project_points')
    p = X @ as_tensor(K, X).transpose(-1, -2)
    return p[..., :2] / p[..., 2:3], p[..., 2]
