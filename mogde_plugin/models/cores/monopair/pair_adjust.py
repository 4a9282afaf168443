"""MonoPair's pairwise spatial constraints: pair selection, pair targets and the
uncertainty-weighted least-squares adjustment of object locations. Pure torch, batched.

Conventions: KITTI rectified camera (x right, y down, z forward, metres); object locations
are 3D box CENTRES (gravity centres); image points are in the pixels of the projection ``P``
they come with (the feature grid of a head, or the input image). Uncertainties are
**log-variances** ``s = log sigma^2`` (as in :mod:`mogde_plugin.geometry.box3d_coding`).

- Pairs (the "range circle"): two objects of an image form a pair when no third object's
  image centre lies strictly inside the circle whose diameter joins their two centres.
  Inside the circle means ``(c_k - c_i) . (c_k - c_j) < 0`` (Thales), so the pairs are the
  edges of the Gabriel graph of the centres (at most ``3 N - 6`` of them).
- Pair order: a pair keypoint cannot tell its two objects apart except by where they are in
  the image, so each pair is ordered left to right: ``(i, j)`` with ``u_i < u_j`` (ties:
  ``v_i <= v_j``) on the image centres (:func:`order_pairs`), at training and inference alike.
- Pair target: the 3D offset ``C_j - C_i`` of the ordered pair ``(i, j)`` expressed in the
  frame of the viewing direction of the pair's 3D midpoint ``m``:
  ``k = R_y(theta)^T (C_j - C_i)`` with ``theta = atan2(m_x, m_z)`` and ``R_y`` the rotation
  about the camera y axis that maps the optical axis ``(0, 0, 1)`` to
  ``(sin theta, 0, cos theta)``. The target does not change
  when the pair moves along a circle around the camera (invariant to azimuth).
- Adjustment: minimise over all locations ``X`` of an image
  ``sum_i |W_i (X_i - X^_i)|^2 + sum_(i,j) |diag(w_ij) (R_ij^T (X_j - X_i) - k^_ij)|^2``,
  where ``X^_i`` are the detector's own estimates, ``W_i`` their square-root information
  (from the uncertainties of the projected centre and the depth, linearised at ``X^_i``),
  ``k^_ij`` the predicted pair offsets and ``w_ij = exp(-s_ij / 2)`` their inverse sigmas.
  With each ``R_ij`` fixed at the estimates' midpoints the problem is linear; it is solved
  exactly through its normal equations (one batched ``torch.linalg.solve``).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    'range_circle_pairs',
    'upper_pairs',
    'order_pairs',
    'azimuth_rotation',
    'pair_azimuth',
    'pair_offset_local',
    'pair_offset_global',
    'projection_jacobian',
    'location_sqrt_information',
    'adjust_locations',
]


def range_circle_pairs(
    centres: Tensor, valid: Tensor | None = None, labels: Tensor | None = None
) -> Tensor:
    """Which objects pair up under MonoPair's range-circle rule.

    ``(i, j)`` is a pair when ``i != j``, both are valid, (with ``labels``) both have the same
    label, and no other valid object ``k`` (of any label) satisfies
    ``(c_k - c_i) . (c_k - c_j) < 0``, i.e. lies strictly inside the circle with diameter
    ``c_i c_j``.

    Args:
        centres: ``(..., N, 2)`` image centres.
        valid: ``(..., N)`` bool, objects taking part (default: all).
        labels: ``(..., N)`` integer labels; pairs only join equal labels when given.

    Returns:
        ``(..., N, N)`` bool, symmetric, False on the diagonal.
    """
    n = centres.shape[-2]
    if valid is None:
        valid = torch.ones(centres.shape[:-1], dtype=torch.bool, device=centres.device)
    # d[..., i, j, k] = (c_k - c_i) . (c_k - c_j)
    diff = centres[..., None, :, :] - centres[..., :, None, :]  # [..., i, k] = c_k - c_i
    inside = torch.einsum('...ikd,...jkd->...ijk', diff, diff) < 0
    eye = torch.eye(n, dtype=torch.bool, device=centres.device)
    blocker = valid[..., None, None, :] & ~eye[:, None, :] & ~eye[None, :, :]
    blocked = (inside & blocker).any(dim=-1)
    pairs = valid[..., :, None] & valid[..., None, :] & ~eye & ~blocked
    if labels is not None:
        pairs = pairs & (labels[..., :, None] == labels[..., None, :])
    return pairs


def upper_pairs(adjacency: Tensor) -> tuple[Tensor, Tensor]:
    """All ``i < j`` slots of an adjacency matrix, with a mask of the pairs that are set.

    A fixed number of slots, ``N (N - 1) / 2``, per image keeps batched shapes static.

    Args:
        adjacency: ``(..., N, N)`` bool.

    Returns:
        (index, mask): ``(N (N - 1) / 2, 2)`` int64 slot ``(i, j)`` (the same for every
        image) and ``(..., N (N - 1) / 2)`` bool, ``adjacency[..., i, j]``.
    """
    n = adjacency.shape[-1]
    iu = torch.triu_indices(n, n, offset=1, device=adjacency.device)
    return iu.t().contiguous(), adjacency[..., iu[0], iu[1]]


def order_pairs(index: Tensor, centres: Tensor) -> Tensor:
    """Each pair ``(i, j)`` ordered left to right in the image (see the module docstring).

    Args:
        index: ``(P, 2)`` or ``(..., P, 2)`` int64 object indices.
        centres: ``(..., N, 2)`` image centres ``(u, v)``.

    Returns:
        ``(..., P, 2)``: ``(i, j)`` where ``u_i < u_j`` or ``u_i == u_j`` and ``v_i <= v_j``,
        else ``(j, i)``.
    """
    index = index.expand(*centres.shape[:-2], *index.shape[-2:])
    flat = index.reshape(*index.shape[:-2], -1)  # (..., 2P)
    c = centres.gather(-2, flat[..., None].expand(*flat.shape, 2))
    c = c.reshape(*index.shape, 2)  # (..., P, 2, 2)
    ci, cj = c[..., 0, :], c[..., 1, :]
    swap = (ci[..., 0] > cj[..., 0]) | ((ci[..., 0] == cj[..., 0]) & (ci[..., 1] > cj[..., 1]))
    return torch.where(swap[..., None], index.flip(-1), index)


def azimuth_rotation(theta: Tensor) -> Tensor:
    """``R_y(theta)``: rotation about the camera y axis taking ``(0, 0, 1)`` to
    ``(sin theta, 0, cos theta)``.

    Args:
        theta: ``(...)`` radians.

    Returns:
        ``(..., 3, 3)`` ``[[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]]``.
    """
    c, s = torch.cos(theta), torch.sin(theta)
    zero, one = torch.zeros_like(theta), torch.ones_like(theta)
    return torch.stack(
        [
            torch.stack([c, zero, s], dim=-1),
            torch.stack([zero, one, zero], dim=-1),
            torch.stack([-s, zero, c], dim=-1),
        ],
        dim=-2,
    )


def pair_azimuth(centre_i: Tensor, centre_j: Tensor) -> Tensor:
    """Azimuth ``atan2(m_x, m_z)`` of the midpoint ``m`` of two points ``(..., 3)``: ``(...)``."""
    mid = 0.5 * (centre_i + centre_j)
    return torch.atan2(mid[..., 0], mid[..., 2])


def pair_offset_local(centre_i: Tensor, centre_j: Tensor) -> Tensor:
    """The pair target ``R_y(theta)^T (C_j - C_i)``, ``theta`` the midpoint's azimuth.

    Args:
        centre_i, centre_j: ``(..., 3)`` 3D centres.

    Returns:
        ``(..., 3)`` offset in the midpoint's viewing frame.
    """
    R = azimuth_rotation(pair_azimuth(centre_i, centre_j))
    return (R.transpose(-1, -2) @ (centre_j - centre_i)[..., None])[..., 0]


def pair_offset_global(offset_local: Tensor, theta: Tensor) -> Tensor:
    """Inverse of :func:`pair_offset_local`: ``R_y(theta) k``; ``k (..., 3)``, ``theta (...)``."""
    return (azimuth_rotation(theta) @ offset_local[..., None])[..., 0]


def projection_jacobian(P: Tensor, X: Tensor) -> Tensor:
    """Jacobian of ``(u, v, z)`` with respect to the 3D point ``X``, ``(u, v)`` its projection.

    ``(u, v) = (P_0 . X~, P_1 . X~) / (P_2 . X~)`` with ``X~ = (X, 1)``:
    ``du/dX = (P_0[:3] - u P_2[:3]) / (P_2 . X~)`` (same for v), ``dz/dX = (0, 0, 1)``.

    Args:
        P: ``(..., 3|4, 4)`` projection (broadcast against ``X``).
        X: ``(..., 3)`` points in front of the camera.

    Returns:
        ``(..., 3, 3)``, rows ``du/dX``, ``dv/dX``, ``dz/dX``.
    """
    P = P[..., :3, :4]
    Xh = torch.cat([X, torch.ones_like(X[..., :1])], dim=-1)
    p = (P @ Xh[..., None])[..., 0]  # (..., 3)
    w = p[..., 2:3]
    uv = p[..., :2] / w
    rows = (P[..., :2, :3] - uv[..., :, None] * P[..., 2:3, :3]) / w[..., None]
    dz = torch.zeros_like(rows[..., :1, :])
    dz[..., 0, 2] = 1.0
    return torch.cat([rows, dz], dim=-2)


def location_sqrt_information(
    P: Tensor, X: Tensor, log_var_uv: Tensor, log_var_z: Tensor
) -> Tensor:
    """Square-root information ``W`` of a location estimated from its projection and depth.

    With independent errors of ``(u, v, z)`` (sigmas ``sigma_u, sigma_v, sigma_z``) and
    ``J = d(u, v, z)/dX`` (:func:`projection_jacobian`) at ``X``, the linearised location
    error has information ``J^T D^-1 J`` (``D = diag(sigma^2)``), so
    ``W = D^(-1/2) J`` and ``|W dX|^2 = dX^T J^T D^-1 J dX``.

    Args:
        P: ``(..., 3|4, 4)`` projection of the image the uncertainties are measured in.
        X: ``(..., 3)`` estimated locations.
        log_var_uv: ``(..., 2)`` log-variances of the projected centre (pixels of ``P``).
        log_var_z: ``(...)`` log-variance of the depth (m).

    Returns:
        ``(..., 3, 3)``.
    """
    inv_sigma = torch.exp(-0.5 * torch.cat([log_var_uv, log_var_z[..., None]], dim=-1))
    return inv_sigma[..., :, None] * projection_jacobian(P, X)


def adjust_locations(
    init: Tensor,
    sqrt_info: Tensor,
    pair_index: Tensor,
    pair_mask: Tensor,
    pair_offset: Tensor,
    pair_log_var: Tensor,
    pair_theta: Tensor,
) -> Tensor:
    """Uncertainty-weighted least-squares locations from object estimates and pair offsets.

    Minimises, for each image ``b`` independently (see the module docstring),
    ``sum_i |W_i (X_i - X^_i)|^2 + sum_p m_p |diag(w_p) (R_p^T (X_j - X_i) - k^_p)|^2``
    over ``X`` (``m_p`` the pair mask, ``w_p = exp(-s_p / 2)``, ``R_p = R_y(theta_p)``),
    through the normal equations ``H X = g`` (``3N x 3N`` per image, every ``W_i`` invertible
    so ``H`` is positive definite). An object in no pair keeps its estimate exactly.

    Args:
        init: ``(B, N, 3)`` estimates ``X^``.
        sqrt_info: ``(B, N, 3, 3)`` ``W_i`` (invertible; give padding objects the identity).
        pair_index: ``(P, 2)`` or ``(B, P, 2)`` int64 ``(i, j)``, ``i != j``.
        pair_mask: ``(B, P)`` bool, the pairs that take part.
        pair_offset: ``(B, P, 3)`` ``k^`` in the viewing frame of ``theta``.
        pair_log_var: ``(B, P, 3)`` log-variances of ``k^``.
        pair_theta: ``(B, P)`` azimuth of each pair's frame (radians).

    Returns:
        ``(B, N, 3)`` adjusted locations.
    """
    B, N, _ = init.shape
    if pair_index.dim() == 2:
        pair_index = pair_index.expand(B, -1, -1)
    P = pair_index.shape[1]
    dtype = init.dtype
    # object terms
    Ho = sqrt_info.transpose(-1, -2) @ sqrt_info  # (B, N, 3, 3)
    H = init.new_zeros(B * N * N, 3, 3)
    g = (Ho @ init[..., None])[..., 0].reshape(B * N, 3)
    base = torch.arange(B, device=init.device)
    diag = (base[:, None] * N * N + torch.arange(N, device=init.device) * (N + 1)).reshape(-1)
    H.index_add_(0, diag, Ho.reshape(B * N, 3, 3))
    if P:
        # pair terms: residual M (X_j - X_i) - w * k, M = diag(w) R^T
        w = torch.exp(-0.5 * pair_log_var) * pair_mask[..., None].to(dtype)  # (B, P, 3)
        M = w[..., :, None] * azimuth_rotation(pair_theta).transpose(-1, -2)
        MtM = (M.transpose(-1, -2) @ M).reshape(B * P, 3, 3)
        Mtk = (M.transpose(-1, -2) @ (w * pair_offset)[..., None])[..., 0].reshape(B * P, 3)
        i = pair_index[..., 0]
        j = pair_index[..., 1]
        img = base[:, None] * N * N
        for row, col, sign in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
            H.index_add_(0, (img + row * N + col).reshape(-1), sign * MtM)
        img_g = base[:, None] * N
        g.index_add_(0, (img_g + j).reshape(-1), Mtk)
        g.index_add_(0, (img_g + i).reshape(-1), -Mtk)
    H = H.reshape(B, N, N, 3, 3).permute(0, 1, 3, 2, 4).reshape(B, 3 * N, 3 * N)
    X = torch.linalg.solve(H, g.reshape(B, 3 * N, 1))
    return X.reshape(B, N, 3)
