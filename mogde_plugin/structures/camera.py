"""The camera of an image as the network sees it, and how images are named in errors.

A projection ``P`` is stored as ``(3, 3)``, ``(3, 4)`` or ``(4, 4)`` (last row
``(0, 0, 0, 1)``) and read as ``[K | K t]``: intrinsics K and the camera offset t (a point X of
the 3D label frame is imaged at ``K (X + t)``; a KITTI ``P2`` has ``t`` of about 6 cm). Pixel
coordinates follow docs/conventions.md (integer coordinates are pixel centres).

Which projection the network sees (:func:`network_input_cam2img`), one rule for the whole
package (:func:`_select_projection`):

(a) ``input_cam2img`` when the metainfo has it: the MoGDE transforms track it through every
    augmentation (flip, resize, affine warp, camera rotation);
(b) otherwise ``cam2img`` when the metainfo shows that no transform moved pixels since loading
    (:func:`pixel_move_records` is empty and no 3D flip is recorded);
(c) otherwise the projection is derived from what mmdet3d's stock transforms record, in the
    MoGDE transforms' convention (pixel-centre mirror ``u' = W - 1 - u`` with the camera offset
    mirrored, half-pixel resize), so it equals the ``input_cam2img`` the MoGDE twins of the
    same transforms would track:

    1. the loaded projection ``P0``: ``ori_cam2img`` if recorded; else ``cam2img`` when no
       record shows a stock transform that rewrites it in place (``flip``: RandomFlip3D sets
       ``c_x' = W - c_x``; ``scale_factor`` other than 1: Resize3D scales it and mmdet's
       ``Resize`` does not, and the metainfo cannot tell which ran; ``img_crop_offset``:
       RandomCrop3D shifts an ndarray one); else ``lidar2img @ inv(lidar2cam)`` (Det3DDataset
       copies both from the info file before any transform, and no mono3D transform changes
       them);
    2. the pixel map, in the order of every mmdet3d mono3D pipeline (resize and flip commute
       because ``scale_factor`` is the exact size ratio): the resize by ``scale_factor``
       ``(sx, sy)`` from ``ori_shape`` (``u' = sx (u + 0.5) - 0.5``); the crop by
       ``img_crop_offset`` ``(x0, y0)`` (``u' = u - x0``); the horizontal flip when ``flip``
       (RandomFlip3D with ``pcd_horizontal_flip``: image and 3D labels mirrored together), at
       the width of the image at that point; the affine of AffineResize to ``img_shape``,
       rebuilt from ``trans_mat``, which maps the same centre and size to the OUTPUT grid
       ``img_scale // down_ratio``: the caller states ``down_ratio`` (the GDE passes its
       stride, which SMOKE's head requires to equal it); with ``affine_aug`` False the
       stated ``down_ratio`` is checked against ``trans_mat``;
(d) otherwise a ``KeyError`` naming the image, the records (e.g. ``trans_mat
    (AffineResize)``), what is missing (e.g. the key ``down_ratio``, the loaded camera) and
    the MoGDE alternative (``input_cam2img``). Not derivable: ``trans_mat`` without
    ``down_ratio`` or as a list (a tuple ``down_ratio``), a crop before AffineResize (the size
    between them is not recorded), ``crop_offset`` (no defined layout), ``img_warp`` (a
    MoGDE record: pack ``input_cam2img`` with it), an image size that ``ori_shape``,
    ``scale_factor`` and the crop do not explain (an unrecorded pad or crop), a flip other
    than horizontal or not shared by the 3D labels.

The MoGDE transforms start their bookkeeping only on an image without
:func:`pixel_move_records`.

A malformed matrix (shape, not finite, a focal length <= 0, last row of K other than
``(0, 0, 1)``) is a ``ValueError`` naming the image and the key.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Optional

import numpy as np
import torch
from torch import Tensor

from mogde_plugin.geometry.camera import (
    MIRROR_X,
    affine_intrinsics,
    crop_intrinsics,
    flip_intrinsics,
    scale_intrinsics,
)

__all__ = [
    'compose_projection',
    'image_name',
    'network_input_cam2img',
    'network_input_intrinsics',
    'network_input_projection',
    'pixel_move_records',
    'split_projection',
    'write_cam2img',
]

#: Shapes a stored projection may have.
PROJECTION_SHAPES: tuple[tuple[int, int], ...] = ((3, 3), (3, 4), (4, 4))


def image_name(meta: Mapping, index: int | None = None) -> str:
    """How an image (or sample) is named in every error message of the package.

    Args:
        meta: the image's metainfo or pipeline results (``img_path``, ``sample_idx`` read).
        index: position of the image in its batch, if any.

    Returns:
        e.g. ``"image '000007.png' (sample_idx 7, batch index 1)"``; ``"image at batch index
        1"`` or ``"an image without img_path / sample_idx"`` when the meta names nothing.
    """
    path = meta.get('img_path') if isinstance(meta, Mapping) else None
    sample_idx = meta.get('sample_idx') if isinstance(meta, Mapping) else None
    details = []
    if sample_idx is not None and path is not None:
        details.append(f'sample_idx {sample_idx}')
    if index is not None:
        details.append(f'batch index {index}')
    suffix = f' ({", ".join(details)})' if details else ''
    if path is not None:
        return f'image {str(path)!r}{suffix}'
    if sample_idx is not None:
        return f'image with sample_idx {sample_idx}{suffix}'
    if index is not None:
        return f'image at batch index {index}'
    return 'an image without img_path / sample_idx'


def split_projection(P: Any) -> tuple[np.ndarray, np.ndarray]:
    """Split a projection ``[K | K t]`` into the intrinsics K and the camera offset t.

    Args:
        P: ``(3, 3)``, ``(3, 4)`` or ``(4, 4)`` (last row ``(0, 0, 0, 1)``) array-like.

    Returns:
        (K ``(3, 3)``, t ``(3,)``) float64; ``t = K^-1 p4`` (zeros for a ``(3, 3)`` P), so a
        point X of the 3D frame is imaged at ``K (X + t)``.

    Raises:
        ValueError: for another shape, a wrong last row of a 4x4 or a singular K.
    """
    P = np.asarray(P, dtype=np.float64)
    if P.shape not in PROJECTION_SHAPES:
        raise ValueError(f'cam2img must be 3x3, 3x4 or 4x4, got shape {P.shape}')
    if P.shape == (4, 4) and not np.allclose(P[3], (0.0, 0.0, 0.0, 1.0)):
        raise ValueError(f'a 4x4 cam2img must end with the row (0, 0, 0, 1), got {P[3]}')
    K = P[:3, :3].copy()
    if abs(np.linalg.det(K)) < 1e-12:
        raise ValueError(f'cam2img has a singular 3x3 part: {K.tolist()}')
    t = np.zeros(3) if P.shape == (3, 3) else np.linalg.solve(K, P[:3, 3])
    return K, t


def compose_projection(K: np.ndarray, t: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Inverse of :func:`split_projection`: ``[K | K t]`` in the requested shape.

    Args:
        K: ``(3, 3)``.
        t: ``(3,)``.
        shape: ``(3, 3)`` (t must then be zero), ``(3, 4)`` or ``(4, 4)``.

    Returns:
        P of ``shape``, float64.
    """
    K = np.asarray(K, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if tuple(shape) == (3, 3):
        if np.abs(t).max() > 1e-9:
            raise ValueError(f'a 3x3 cam2img cannot hold a camera offset t = {t.tolist()}')
        return K.copy()
    P = np.eye(4)
    P[:3, :3] = K
    P[:3, 3] = K @ t
    return P[:3] if tuple(shape) == (3, 4) else P


def write_cam2img(results: dict, P: np.ndarray) -> None:
    """Overwrite ``results['cam2img']`` with P IN PLACE (a nested list or an ndarray).

    In place, like the stock transforms, so the alias ``results['images'][cam]['cam2img']``
    that ``LoadImageFromFileMono3D`` creates sees the same values.

    Args:
        results: The results dict.
        P: The new projection, same shape as the current ``cam2img``.
    """
    current = results['cam2img']
    if np.asarray(current).shape != P.shape:
        raise ValueError(
            f'cam2img shape {np.asarray(current).shape} != {P.shape} in {image_name(results)}'
        )
    if isinstance(current, np.ndarray):
        current[...] = P
        return
    for i, row in enumerate(current):
        row[:] = P[i] if isinstance(row, np.ndarray) else [float(v) for v in P[i]]


def pixel_move_records(meta: Mapping) -> list[str]:
    """The metainfo records showing that a transform moved pixels since loading.

    Args:
        meta: a metainfo or pipeline results dict.

    Returns:
        e.g. ``['trans_mat (AffineResize)', 'flip (RandomFlip3D)']``; empty when the image is
        still the loaded one (as far as the records show).
    """
    records = []
    if meta.get('trans_mat') is not None:
        records.append('trans_mat (AffineResize)')
    scale = meta.get('scale_factor')
    if scale is not None and not np.allclose(np.asarray(scale, dtype=np.float64), 1.0):
        records.append('scale_factor (Resize3D)')
    if meta.get('flip', False):
        records.append('flip (RandomFlip3D)')
    img_shape, ori_shape = meta.get('img_shape'), meta.get('ori_shape')
    if img_shape is not None and ori_shape is not None:
        if tuple(img_shape)[:2] != tuple(ori_shape)[:2]:
            records.append(
                f'img_shape {tuple(img_shape)[:2]} != ori_shape {tuple(ori_shape)[:2]} '
                '(a resize, crop or pad)'
            )
    for key, who in (('crop_offset', 'RandomCrop'), ('img_crop_offset', 'RandomCrop3D')):
        offset = meta.get(key)
        if offset is not None and np.any(np.asarray(offset, dtype=np.float64) != 0):
            records.append(f'{key} ({who})')
    warp = meta.get('img_warp')
    if warp is not None and not np.allclose(np.asarray(warp, dtype=np.float64), np.eye(3)):
        records.append('img_warp (a MoGDE transform)')
    return records


def _validated_projection(value: Any, key: str, name: str) -> np.ndarray:
    """``value`` as a float64 projection, checked (shape, finite, focal lengths, K's last row)."""
    try:
        P = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: '{key}' is not a numeric matrix: {err}") from None
    if P.shape not in PROJECTION_SHAPES:
        raise ValueError(f"{name}: '{key}' has shape {P.shape}, expected 3x3 / 3x4 / 4x4")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{name}: '{key}' is not finite: {P.tolist()}")
    if P.shape == (4, 4) and not np.allclose(P[3], (0.0, 0.0, 0.0, 1.0), atol=1e-6):
        raise ValueError(f"{name}: '{key}' is 4x4 with last row {P[3].tolist()}, not (0, 0, 0, 1)")
    K = P[:3, :3]
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{name}: '{key}' has a non-positive focal length: {K.tolist()}")
    if not np.allclose(K[2], (0.0, 0.0, 1.0), atol=1e-6):
        raise ValueError(f"{name}: '{key}' has K's last row {K[2].tolist()}, not (0, 0, 1)")
    return P


class _NotDerivable(Exception):
    """The stock records do not determine the projection (the reason is the message)."""


def _nonzero(value: Any) -> bool:
    return value is not None and bool(np.any(np.asarray(value, dtype=np.float64) != 0))


def _scale_factors(meta: Mapping) -> tuple[float, float]:
    """``(sx, sy)`` of ``scale_factor``: absent (1), a scalar, ``(sx, sy)`` or ``(sx, sy) * 2``."""
    scale = meta.get('scale_factor')
    if scale is None:
        return 1.0, 1.0
    s = np.asarray(scale, dtype=np.float64).reshape(-1)
    if s.size == 1:
        return float(s[0]), float(s[0])
    if s.size == 2 or (s.size == 4 and np.allclose(s[2:], s[:2])):
        return float(s[0]), float(s[1])
    raise _NotDerivable(f'scale_factor {s.tolist()} is not (sx, sy)')


def _loaded_projection(meta: Mapping, scaled: bool) -> tuple[str, np.ndarray]:
    """Key and value of the projection of the loaded image (rule (c) 1)."""
    if meta.get('ori_cam2img') is not None:
        return 'ori_cam2img', meta['ori_cam2img']
    rewritten = []
    if meta.get('flip', False):
        rewritten.append('flip (RandomFlip3D sets c_x to W - c_x)')
    if scaled:
        rewritten.append('scale_factor (Resize3D scales it, mmdet Resize does not)')
    if _nonzero(meta.get('img_crop_offset')):
        rewritten.append('img_crop_offset (RandomCrop3D shifts it)')
    if not rewritten and meta.get('cam2img') is not None:
        return 'cam2img', meta['cam2img']
    lidar2img, lidar2cam = meta.get('lidar2img'), meta.get('lidar2cam')
    if lidar2img is not None and lidar2cam is not None:
        l2i = np.asarray(lidar2img, dtype=np.float64)
        l2c = np.asarray(lidar2cam, dtype=np.float64)
        if l2i.shape in ((3, 4), (4, 4)) and l2c.shape == (4, 4):
            return 'lidar2img @ inv(lidar2cam)', l2i @ np.linalg.inv(l2c)
    why = (
        f'cam2img may have been rewritten in place ({"; ".join(rewritten)})'
        if rewritten
        else "there is no 'cam2img'"
    )
    raise _NotDerivable(
        f"the loaded camera is not recorded: {why} and there is no 'ori_cam2img' (nor "
        "'lidar2img' and 'lidar2cam' to recover it from)"
    )


def _image_size(meta: Mapping, key: str) -> tuple[int, int]:
    """``(H, W)`` of ``meta[key]`` (``img_shape`` / ``ori_shape``)."""
    shape = meta.get(key)
    if shape is None:
        raise _NotDerivable(f"'{key}' is not in the metainfo")
    return int(shape[0]), int(shape[1])


def _affine_resize_map(
    trans_mat: Any, img_shape: tuple[int, int], down_ratio: int
) -> tuple[np.ndarray, tuple[float, float, float]]:
    """The affine of AffineResize to the network input, rebuilt from its ``trans_mat``.

    AffineResize maps a source centre ``c`` and width ``w_src`` of the image before it to the
    centre and width of a target: ``trans_mat`` to the output grid ``(W // d, H // d)``, the
    image to ``(W, H)`` = ``img_scale``; both are a uniform scale ``target / w_src`` plus the
    shift that takes ``c`` to the target's centre.

    Args:
        trans_mat: ``(3, 3)`` or ``(2, 3)``.
        img_shape: ``(H, W)`` of the network input (``img_scale``).
        down_ratio: d, AffineResize's ``down_ratio``.

    Returns:
        (T ``(3, 3)``: pixels before AffineResize -> network-input pixels, ``(c_x, c_y, w_src)``).
    """
    Td = np.asarray(trans_mat, dtype=np.float64)
    if Td.shape == (2, 3):
        Td = np.vstack([Td, [0.0, 0.0, 1.0]])
    if Td.shape != (3, 3) or not np.all(np.isfinite(Td)):
        raise _NotDerivable(f'trans_mat is not a finite 3x3 / 2x3 matrix: {Td.tolist()}')
    s_d = Td[0, 0]
    if (
        s_d <= 0
        or abs(Td[1, 1] - s_d) > 1e-5 * s_d
        or max(abs(Td[0, 1]), abs(Td[1, 0])) > 1e-6 * s_d
        or not np.allclose(Td[2], (0.0, 0.0, 1.0))
    ):
        raise _NotDerivable(f'trans_mat is not a uniform scale plus shift: {Td.tolist()}')
    H, W = img_shape
    Wd, Hd = W // down_ratio, H // down_ratio
    if Wd < 1 or Hd < 1:
        raise _NotDerivable(f'down_ratio {down_ratio} leaves no output grid for img_shape {H}x{W}')
    cx, cy = (Wd / 2 - Td[0, 2]) / s_d, (Hd / 2 - Td[1, 2]) / s_d
    w_src = Wd / s_d
    s = W / w_src
    T = np.array([[s, 0.0, W / 2 - s * cx], [0.0, s, H / 2 - s * cy], [0.0, 0.0, 1.0]])
    return T, (cx, cy, w_src)


def _derive_from_stock_records(
    meta: Mapping, down_ratio: Optional[int], name: str
) -> tuple[str, np.ndarray]:
    """Rule (c): the projection from the loaded camera and the stock transforms' records."""
    if meta.get('img_warp') is not None and not np.allclose(
        np.asarray(meta['img_warp'], dtype=np.float64), np.eye(3)
    ):
        raise _NotDerivable(
            "img_warp is a record of the MoGDE transforms, which pack 'input_cam2img' with it"
        )
    if _nonzero(meta.get('crop_offset')):
        raise _NotDerivable('crop_offset has no layout defined by mmdet3d')
    sx, sy = _scale_factors(meta)
    scaled = not np.allclose((sx, sy), 1.0)
    crop = meta.get('img_crop_offset')
    cropped = _nonzero(crop)
    trans_mat = meta.get('trans_mat')
    flipped = bool(meta.get('flip', False))
    if flipped:
        if meta.get('flip_direction', 'horizontal') != 'horizontal':
            raise _NotDerivable(f'flip_direction {meta.get("flip_direction")!r} is not horizontal')
        if not meta.get('pcd_horizontal_flip', False):
            raise _NotDerivable(
                'the image was flipped but the 3D labels were not (pcd_horizontal_flip is not '
                'True: not RandomFlip3D with sync_2d=True)'
            )
    elif meta.get('pcd_horizontal_flip', False):
        raise _NotDerivable('the 3D labels were flipped (pcd_horizontal_flip), the image was not')
    if meta.get('pcd_vertical_flip', False):
        raise _NotDerivable('pcd_vertical_flip (a BEV vertical flip) has no image counterpart')
    if trans_mat is not None:
        if down_ratio is None:
            raise _NotDerivable(
                'trans_mat (AffineResize) maps to the output grid img_scale // down_ratio and '
                "AffineResize does not record down_ratio: the missing key is 'down_ratio' "
                '(pass it to the reader; the GDE passes its stride)'
            )
        if isinstance(trans_mat, (list, tuple)) and np.asarray(trans_mat[0]).ndim == 2:
            raise _NotDerivable(
                'trans_mat is a list (AffineResize with a tuple down_ratio): which matrix '
                'belongs to which ratio is not recorded'
            )
        if cropped:
            raise _NotDerivable(
                'img_crop_offset (RandomCrop3D) before AffineResize: the image size between '
                'them is not recorded'
            )
    key, P0 = _loaded_projection(meta, scaled)
    P0 = _validated_projection(P0, key, name)
    K, t = split_projection(P0)

    needs_ori = scaled or flipped or trans_mat is not None
    ori = _image_size(meta, 'ori_shape') if needs_ori or meta.get('ori_shape') is not None else None
    if scaled:
        K = scale_intrinsics(K, sx, sy, half_pixel=True)
    if cropped:
        x0, y0 = (float(v) for v in np.asarray(crop, dtype=np.float64).reshape(-1)[:2])
        K = crop_intrinsics(K, x0, y0)
    if trans_mat is None:
        img_shape = meta.get('img_shape')
        if img_shape is not None and ori is not None and not cropped:
            expected = (round(ori[0] * sy), round(ori[1] * sx))
            if tuple(int(v) for v in tuple(img_shape)[:2]) != expected:
                raise _NotDerivable(
                    f'img_shape {tuple(img_shape)[:2]} is not ori_shape {ori} times '
                    f'scale_factor ({sx}, {sy}) = {expected}: a transform changed the image '
                    'size without a record (a pad or a crop)'
                )
        if flipped:
            K = flip_intrinsics(K, float(_image_size(meta, 'img_shape')[1]))
    else:
        before = (round(ori[0] * sy), round(ori[1] * sx))  # (H, W) that AffineResize warped
        if flipped:
            K = flip_intrinsics(K, float(before[1]))
        T, (cx, cy, w_src) = _affine_resize_map(
            trans_mat, _image_size(meta, 'img_shape'), int(down_ratio)
        )
        aug = meta.get('affine_aug')
        if (
            aug is not None
            and not bool(aug)
            and (
                abs(w_src - before[1]) > 1e-3 * before[1]
                or abs(cx - before[1] / 2) > 0.5
                or abs(cy - before[0] / 2) > 0.5
            )
        ):
            W = _image_size(meta, 'img_shape')[1]
            grid_w = float(np.asarray(trans_mat, dtype=np.float64)[0][0]) * before[1]
            raise ValueError(
                f'{name}: down_ratio {down_ratio} does not match trans_mat (AffineResize): '
                'with affine_aug False, trans_mat maps the centre and width of the whole '
                f'{before[1]}x{before[0]} image to the output grid, which then is '
                f'{grid_w:.2f} px wide, not img_scale // down_ratio = '
                f'{W // int(down_ratio)} (set down_ratio to that of AffineResize)'
            )
        K = affine_intrinsics(K, T)
    if flipped:
        t = np.asarray(MIRROR_X) @ t
    P = compose_projection(K, t, P0.shape)
    return f'{key}, moved by the stock records', P


def _select_projection(
    meta: Mapping, name: str, down_ratio: Optional[int] = None
) -> tuple[str, Any]:
    """The metainfo key (or derivation) and value of the network-input projection."""
    if meta.get('input_cam2img') is not None:
        return 'input_cam2img', meta['input_cam2img']
    records = pixel_move_records(meta)
    scene_flip = meta.get('pcd_horizontal_flip', False) or meta.get('pcd_vertical_flip', False)
    if not records and not scene_flip:
        if meta.get('cam2img') is None:
            raise KeyError(f"{name} has neither 'input_cam2img' nor 'cam2img' in its metainfo")
        return 'cam2img', meta['cam2img']
    try:
        return _derive_from_stock_records(meta, down_ratio, name)
    except _NotDerivable as reason:
        shown = '; '.join(records) if records else 'a 3D flip'
        raise KeyError(
            f"{name} has no 'input_cam2img' in its metainfo, and the stock transform records "
            f'({shown}) do not determine the camera of the image the network sees: {reason}. '
            "Use the MoGDE transforms and pack 'input_cam2img' (MoGDEPack3DDetInputs)."
        ) from None


def network_input_cam2img(
    meta: Mapping, index: int | None = None, *, down_ratio: Optional[int] = None
) -> np.ndarray:
    """The projection of the image the network sees, float64, in its stored shape
    (3x3 / 3x4 / 4x4), validated (finite, positive focal lengths, last row of K = 0 0 1).

    Args:
        meta: the image's metainfo (or pipeline results).
        index: position of the image in its batch (for the error messages).
        down_ratio: AffineResize's ``down_ratio`` (the stride of the output grid its
            ``trans_mat`` maps to), needed only to derive the projection of a stock
            AffineResize image (rule (c) of the module docstring).

    Returns:
        P: ``(3, 3)``, ``(3, 4)`` or ``(4, 4)`` float64 (a copy).

    Raises:
        KeyError: no usable projection (see the module docstring's rule).
        ValueError: the projection is malformed, or ``down_ratio`` contradicts ``trans_mat``.
    """
    name = image_name(meta, index)
    key, value = _select_projection(meta, name, down_ratio)
    return _validated_projection(value, key, name)


def network_input_intrinsics(
    metas: Sequence[Mapping],
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    *,
    down_ratio: Optional[int] = None,
) -> Tensor:
    """The intrinsics K of each image the network sees: the left 3x3 of
    :func:`network_input_projection`, with the same arguments.

    Returns:
        K: ``(B, 3, 3)``.
    """
    P = network_input_projection(metas, dtype, device, down_ratio=down_ratio)
    return P[:, :, :3].contiguous()


def network_input_projection(
    metas: Sequence[Mapping],
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    *,
    down_ratio: Optional[int] = None,
) -> Tensor:
    """The projection ``[K | K t]`` of each image the network sees.

    Args:
        metas: one metainfo per image.
        dtype: result dtype.
        device: result device.
        down_ratio: see :func:`network_input_cam2img`.

    Returns:
        P: ``(B, 3, 4)`` (``t = 0`` for a stored 3x3).
    """
    mats = []
    for i, meta in enumerate(metas):
        P = network_input_cam2img(meta, i, down_ratio=down_ratio)
        mats.append(np.concatenate([P, np.zeros((3, 1))], axis=1) if P.shape == (3, 3) else P[:3])
    stacked = np.stack(mats) if mats else np.zeros((0, 3, 4))
    return torch.as_tensor(stacked, dtype=dtype, device=device)
