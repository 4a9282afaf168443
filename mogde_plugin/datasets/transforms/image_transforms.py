"""Pose-aware variants of mmdet3d's image-space transforms.

Each class is the stock mmdet3d transform (same arguments, same randomness, same outputs) that
in addition keeps ``input_cam2img``, ``img_warp`` and ``ground_pose`` right (see
:mod:`.camera_state`). Swap the type name in a config: ``AffineResize`` -> ``MoGDEAffineResize``,
``RandomFlip3D`` -> ``MoGDERandomFlip3D``, ``Resize3D`` -> ``MoGDEResize3D``,
``RandomResize3D`` -> ``MoGDERandomResize3D``. ``RandomShiftScale`` only records a centre and a
size for the following AffineResize and moves no pixel, so the stock one is used as it is.

``pixel_exact`` (flip and resize, default True): the stock transforms map annotations with
``u' = W - u`` (flip) and ``u' = s u`` (resize) and leave the 4th column of a KITTI ``P2``
untouched, while the pixels move as ``u' = W - 1 - u`` (``mmcv.imflip``) and
``u' = s (u + 0.5) - 0.5`` (``cv2.resize``). For the flip this is worse than one pixel: the
stock flip mirrors the 3D boxes about the rectified frame's origin but keeps ``p4``, so the
flipped 3D centres project through the flipped ``cam2img`` ``(2 p4_x - W p4_z) / z`` pixels
away from the flipped ``centers_2d`` (about 86 px m / z on KITTI: 8.6 px at 10 m; a 12 cm
lateral offset of the 3D target). With ``pixel_exact=True`` ``cam2img``, ``centers_2d`` and
``gt_bboxes`` are rewritten to follow the image content (KITTI's 2D boxes use the same
pixel-centre convention: truncated boxes end at ``W - 1``). ``input_cam2img`` follows the image
content in both modes.
"""

from __future__ import annotations

import numpy as np
from mmdet3d.datasets.transforms import AffineResize, RandomFlip3D, RandomResize3D, Resize3D
from mmdet3d.registry import TRANSFORMS

from mogde_plugin.geometry.camera import (
    MIRROR_X,
    affine_intrinsics,
    flip_intrinsics,
    scale_intrinsics,
)
from mogde_plugin.structures.camera import (
    compose_projection,
    image_name,
    split_projection,
    write_cam2img,
)
from mogde_plugin.structures.ground_pose import flip_ground_pose

from .camera_state import CameraTrackingTransform

__all__ = ['MoGDEAffineResize', 'MoGDERandomFlip3D', 'MoGDEResize3D', 'MoGDERandomResize3D']


def apply_image_affine(results: dict, T: np.ndarray) -> None:
    """Update ``input_cam2img`` and ``img_warp`` for a pixel map ``[u', v', 1] = T [u, v, 1]``.

    The 3D scene (labels, ground pose, camera offset t) is unchanged; ``K' = T K``.

    Args:
        results: The results dict (modified in place).
        T: ``(3, 3)`` affine.
    """
    P = results['input_cam2img']
    K, t = split_projection(P)
    results['input_cam2img'] = compose_projection(affine_intrinsics(K, T), t, P.shape)
    results['img_warp'] = T @ results['img_warp']


def _flip_pixel_map(width: float) -> np.ndarray:
    """``F`` of ``flip_intrinsics`` (``u' = W - 1 - u``): ``flip_intrinsics(I, W) = F M``."""
    return flip_intrinsics(np.eye(3), np.asarray(float(width))) @ np.asarray(MIRROR_X)


def _scale_pixel_map(sx: float, sy: float) -> np.ndarray:
    """``T`` of ``scale_intrinsics`` with half-pixel centres: ``scale_intrinsics(I, .) = T``."""
    return scale_intrinsics(np.eye(3), np.asarray(sx), np.asarray(sy), half_pixel=True)


def _map_u(results: dict, T: np.ndarray) -> None:
    """Re-map ``centers_2d`` and ``gt_bboxes`` (pixel coordinates) by the diagonal affine T."""
    a = np.array([T[0, 0], T[1, 1]])
    b = np.array([T[0, 2], T[1, 2]])
    if 'centers_2d' in results and len(results['centers_2d']):
        c = np.asarray(results['centers_2d'])
        results['centers_2d'] = (c * a + b).astype(c.dtype)
    if 'gt_bboxes' in results and len(results['gt_bboxes']):
        bb = np.asarray(results['gt_bboxes'])
        new = bb * np.tile(a, 2) + np.tile(b, 2)
        if a[0] < 0:  # mirrored: swap x1 and x2
            new[:, [0, 2]] = new[:, [2, 0]]
        results['gt_bboxes'] = new.astype(bb.dtype)


@TRANSFORMS.register_module()
class MoGDEAffineResize(CameraTrackingTransform, AffineResize):
    """``AffineResize`` that also updates ``input_cam2img`` and ``img_warp``.

    The network sees the ``img_scale`` image warped by the affine ``T`` that AffineResize
    builds from ``results['center']`` / ``results['size']`` (set by ``RandomShiftScale``, or
    the image centre and size). ``cv2.warpAffine`` maps pixel centres to pixel centres, and
    the stock code maps ``gt_bboxes`` and ``centers_2d`` with the same T, so
    ``input_cam2img = T cam2img``. ``trans_mat`` (kept as the stock one) is the map to the
    ``down_ratio`` OUTPUT grid, ``diag(1/d, 1/d, 1) T``, not the input image's; ``cam2img``
    stays the pre-warp camera, as SMOKE's coder expects. The ground pose is unchanged.
    Arguments: those of ``AffineResize``.
    """

    def apply_camera_change(self, results: dict) -> dict:
        """Run AffineResize and update the camera entries."""
        if 'center' in results:
            center, size = results['center'], results['size']
        else:
            height, width = results['img'].shape[:2]
            center = np.array([width / 2, height / 2], dtype=np.float32)
            size = np.array([width, height], dtype=np.float32)
        T = self._get_transform_matrix(center, size, self.img_scale).astype(np.float64)
        results = self.stock_transform(results)
        apply_image_affine(results, T)
        return results


@TRANSFORMS.register_module()
class MoGDERandomFlip3D(CameraTrackingTransform, RandomFlip3D):
    """``RandomFlip3D`` that also updates ``input_cam2img``, ``img_warp`` and ``ground_pose``.

    On a horizontal flip of an image of width W the 3D labels are mirrored ``x -> -x`` (stock),
    and the image is seen through ``K' = flip_intrinsics(K, W)`` with the camera offset
    mirrored ``t' = M t``: ``input_cam2img' = [K' | K' M t]``. ``ground_pose``: roll -> -roll,
    plane mirrored; ``cam_rotation`` is conjugated by the mirror.

    Args:
        pixel_exact: Also rewrite ``cam2img``, ``centers_2d`` and ``gt_bboxes`` to follow the
            image content (see the module docstring). Default True.
        **kwargs: Arguments of ``RandomFlip3D``.
    """

    def __init__(self, pixel_exact: bool = True, **kwargs) -> None:
        super().__init__(**kwargs)
        self.pixel_exact = pixel_exact

    def apply_camera_change(self, results: dict) -> dict:
        """Run RandomFlip3D and update the camera entries and the ground pose."""
        width = results['img'].shape[1]
        cam2img_before = np.asarray(results['cam2img'], dtype=np.float64).copy()
        results = self.stock_transform(results)
        if results.get('pcd_vertical_flip', False):
            raise NotImplementedError(
                f'MoGDERandomFlip3D: a vertical (BEV) flip has no image counterpart '
                f'({image_name(results)}); set flip_ratio_bev_vertical=0'
            )
        if not results.get('flip', False):
            return results
        if results.get('flip_direction') != 'horizontal' or not results.get(
            'pcd_horizontal_flip', False
        ):
            raise NotImplementedError(
                f'MoGDERandomFlip3D: only a horizontal image flip synchronised with the 3D '
                f'flip (sync_2d=True) is supported, got flip_direction='
                f'{results.get("flip_direction")!r} in {image_name(results)}'
            )
        M = np.asarray(MIRROR_X)
        P = results['input_cam2img']
        K, t = split_projection(P)
        results['input_cam2img'] = compose_projection(flip_intrinsics(K, width), M @ t, P.shape)
        results['img_warp'] = _flip_pixel_map(width) @ results['img_warp']
        results['cam_rotation'] = M @ results['cam_rotation'] @ M
        if 'ground_pose' in results:
            results['ground_pose'] = flip_ground_pose(results['ground_pose'])
        if self.pixel_exact:
            K0, t0 = split_projection(cam2img_before)
            exact = compose_projection(flip_intrinsics(K0, width), M @ t0, cam2img_before.shape)
            write_cam2img(results, exact)
            # stock: u' = W - u; pixel centres: u' = W - 1 - u
            _map_u(results, np.array([[1.0, 0.0, -1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
        return results


class _ResizeTracking(CameraTrackingTransform):
    """Shared camera change of the two resize transforms (listed before the stock resize)."""

    pixel_exact: bool

    def apply_camera_change(self, results: dict) -> dict:
        """Run the stock resize and update the camera entries."""
        h0, w0 = results['img'].shape[:2]
        cam2img_before = np.asarray(results['cam2img'], dtype=np.float64).copy()
        results = self.stock_transform(results)
        h1, w1 = results['img'].shape[:2]
        sx, sy = w1 / w0, h1 / h0
        if 'scale_factor' in results and not np.allclose(
            np.asarray(results['scale_factor'], dtype=np.float64)[:2], (sx, sy), atol=1e-6
        ):
            raise RuntimeError(
                f'{type(self).__name__}: scale_factor {results["scale_factor"]} does not match '
                f'the image sizes {w0}x{h0} -> {w1}x{h1} in {image_name(results)}'
            )
        T = _scale_pixel_map(sx, sy)
        apply_image_affine(results, T)
        if self.pixel_exact:
            K0, t0 = split_projection(cam2img_before)
            exact = compose_projection(affine_intrinsics(K0, T), t0, cam2img_before.shape)
            write_cam2img(results, exact)
            # stock: u' = s u; pixel centres: u' = s u + (s - 1) / 2
            shift = np.array([[1.0, 0.0, T[0, 2]], [0.0, 1.0, T[1, 2]], [0.0, 0.0, 1.0]])
            _map_u(results, shift)
            if 'gt_bboxes' in results and len(results['gt_bboxes']):
                bb = results['gt_bboxes']
                bb[:, [0, 2]] = bb[:, [0, 2]].clip(0, w1 - 1)
                bb[:, [1, 3]] = bb[:, [1, 3]].clip(0, h1 - 1)
        return results


@TRANSFORMS.register_module()
class MoGDEResize3D(_ResizeTracking, Resize3D):
    """``Resize3D`` that also updates ``input_cam2img`` and ``img_warp``.

    The scale factors are read from the image sizes (``sx = W'/W``, ``sy = H'/H``, as mmcv
    computes them) and ``K' = scale_intrinsics(K, sx, sy, half_pixel=True)``. Ground pose
    unchanged.

    Args:
        pixel_exact: Also rewrite ``cam2img``, ``centers_2d`` and ``gt_bboxes`` with the
            half-pixel term (they then follow the image content; boxes clipped to
            ``[0, W - 1]``). Default True.
        **kwargs: Arguments of ``Resize3D`` (mmcv ``Resize``).
    """

    def __init__(self, pixel_exact: bool = True, **kwargs) -> None:
        super().__init__(**kwargs)
        self.pixel_exact = pixel_exact


@TRANSFORMS.register_module()
class MoGDERandomResize3D(_ResizeTracking, RandomResize3D):
    """``RandomResize3D`` that also updates ``input_cam2img`` and ``img_warp``.

    Same bookkeeping as :class:`MoGDEResize3D`.

    Args:
        pixel_exact: See :class:`MoGDEResize3D`. Default True.
        **kwargs: Arguments of ``RandomResize3D`` (mmcv ``RandomResize``).
    """

    def __init__(self, pixel_exact: bool = True, **kwargs) -> None:
        super().__init__(**kwargs)
        self.pixel_exact = pixel_exact
