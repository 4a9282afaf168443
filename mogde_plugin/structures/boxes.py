"""Labels and predictions that move with the camera: rotated and un-rotated camera boxes.

A camera rotation R about the optical centre of the camera ``[K | K t]`` moves every 3D point
as ``X -> R (X + t) - t`` and every pixel by the homography ``H = K R K^-1``
(``geometry.camera.rotation_homography``); the intrinsics do not change.

Approximation (documented, unavoidable with mmdet3d's boxes): a rotated upright box is tilted,
but ``CameraInstance3DBoxes`` only has a yaw about the camera's y axis. The box keeps its
dimensions, its GRAVITY centre is moved exactly (so ``centers_2d``, the projection of that
centre, and ``depths`` are exact: ``centers_2d' = H centers_2d``), its yaw is the rotated
heading projected on the x-z plane (``geometry.camera.rotate_yaw``) and its tilt is dropped.
The stored box differs from the exactly rotated one by a rotation about the shared centre whose
angle is the rotation angle theta (to second order), so corners move by up to about
``2 sin(theta / 2)`` times the half diagonal. The stored bottom centre is ``g' + h/2 e_y``
instead of ``g' + h/2 R e_y``, so its distance to the rotated ground plane changes by
``h/2 (n'_y - n_y)``. The sizes of both effects on real frames are in docs/robustness.md.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any, Dict, Optional, Tuple

import numpy as np
import torch
from mmdet3d.structures import BaseInstance3DBoxes, CameraInstance3DBoxes

from mogde_plugin.geometry.camera import (
    project_points,
    rotate_points,
    rotate_yaw,
    rotation_homography,
)

from .camera import image_name, split_projection

__all__ = [
    'BBOX_MODES',
    'INSTANCE_KEYS',
    'instance_arrays',
    'keep_instances',
    'MIN_CORNER_DEPTH',
    'ROTATION_ATOL',
    'box_corners_2d',
    'enclosing_boxes',
    'move_instances_with_camera',
    'rotate_camera_boxes',
    'undo_camera_rotation',
    'warp_pixels',
]

#: Per-instance arrays of a results dict, filtered together when instances leave the image.
INSTANCE_KEYS: Tuple[str, ...] = (
    'gt_bboxes',
    'gt_bboxes_labels',
    'gt_bboxes_3d',
    'gt_labels_3d',
    'centers_2d',
    'depths',
    'attr_labels',
    'gt_ignore_flags',
)

#: How 2D boxes move under a camera rotation (see :func:`move_instances_with_camera`).
BBOX_MODES: Tuple[str, ...] = ('box3d', 'homography')

#: Smallest depth (m) of all 8 corners for a box's projection to be used in 'box3d' mode.
MIN_CORNER_DEPTH = 0.1

#: Largest deviation from orthonormality accepted for a packed ``cam_rotation``.
ROTATION_ATOL = 1e-5


def rotate_camera_boxes(
    boxes: np.ndarray, R: np.ndarray, t: Optional[np.ndarray] = None
) -> np.ndarray:
    """Move mmdet3d camera boxes by the camera rotation R about the camera centre ``-t``.

    The gravity centre moves exactly (``g' = R (g + t) - t``), dimensions are kept, the yaw is
    the rotated heading (``rotate_yaw``), the tilt is dropped (see the module docstring). The
    inverse rotation is ``R^T`` (exact for the centres, exact to the dropped tilt for the yaw),
    so the same function maps predictions made on a perturbed image back to the original
    camera frame.

    Args:
        boxes: ``(N, >=7)`` ``(x, y, z, l, h, w, yaw, ...)`` with ``(x, y, z)`` the BOTTOM
            centre (mmdet3d ``CameraInstance3DBoxes`` layout); extra columns are kept.
        R: ``(3, 3)``.
        t: ``(3,)`` camera offset of ``cam2img = [K | K t]`` (default zeros).

    Returns:
        ``(N, >=7)`` float64 boxes in the same layout.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] < 7:
        raise ValueError(f'rotate_camera_boxes: expected (N, >=7) boxes, got {boxes.shape}')
    t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    out = boxes.copy()
    if len(boxes) == 0:
        return out
    half_h = np.zeros_like(boxes[:, :3])
    half_h[:, 1] = boxes[:, 4] / 2
    gravity = boxes[:, :3] - half_h
    out[:, :3] = rotate_points(gravity + t, R) - t + half_h
    out[:, 6] = rotate_yaw(boxes[:, 6], R)
    return out


def warp_pixels(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Apply a homography to pixels.

    Args:
        H: ``(3, 3)``.
        uv: ``(..., 2)``.

    Returns:
        ``(..., 2)``: ``(H [u, v, 1])_xy / (H [u, v, 1])_z``.
    """
    p = np.concatenate([uv, np.ones_like(uv[..., :1])], axis=-1) @ H.T
    return p[..., :2] / p[..., 2:3]


def box_corners_2d(bboxes: np.ndarray) -> np.ndarray:
    """The four corners of 2D boxes.

    Args:
        bboxes: ``(N, >=4)`` ``(x1, y1, x2, y2, ...)``.

    Returns:
        ``(N, 4, 2)`` float64: ``(x1, y1), (x2, y1), (x2, y2), (x1, y2)``.
    """
    bb = np.asarray(bboxes, dtype=np.float64)
    x1, y1, x2, y2 = bb[:, 0], bb[:, 1], bb[:, 2], bb[:, 3]
    return np.stack(
        [
            np.stack([x1, y1], 1),
            np.stack([x2, y1], 1),
            np.stack([x2, y2], 1),
            np.stack([x1, y2], 1),
        ],
        axis=1,
    )


def enclosing_boxes(
    uv: np.ndarray, width: Optional[float] = None, height: Optional[float] = None
) -> np.ndarray:
    """Enclosing boxes of point sets, optionally clipped to a ``width`` x ``height`` image.

    Args:
        uv: ``(N, P, 2)``.
        width, height: image size in pixels (clipped to ``[0, W-1] x [0, H-1]``); None: no
            clipping.

    Returns:
        ``(N, 4)`` ``(x1, y1, x2, y2)``.
    """
    box = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)
    if width is not None and height is not None:
        box[:, [0, 2]] = box[:, [0, 2]].clip(0, width - 1)
        box[:, [1, 3]] = box[:, [1, 3]].clip(0, height - 1)
    return box


def move_instances_with_camera(
    results: Dict[str, Any],
    K: np.ndarray,
    t: np.ndarray,
    R: np.ndarray,
    width: int,
    height: int,
    bbox_mode: str = 'box3d',
    who: str = 'move_instances_with_camera',
) -> None:
    """Move the instances of a results dict into the camera rotated by ``R`` (in place).

    - ``gt_bboxes_3d`` (``CameraInstance3DBoxes``): :func:`rotate_camera_boxes`;
      ``centers_2d`` and ``depths`` = projection of the new gravity centres through
      ``[K | K t]`` (mmdet3d / KITTI infos: ``center_2d`` is the projection of the 3D gravity
      centre, ``depth`` its ``(P X)_z``). Without 3D boxes ``centers_2d`` moves by ``H``.
    - ``gt_bboxes``: ``bbox_mode='box3d'``: each 2D box edge moves as much as the same edge of
      the projected (image-clipped) 3D box (boxes with a 3D corner closer than
      :data:`MIN_CORNER_DEPTH` fall back to 'homography'); ``'homography'``: enclosing box of
      the 4 corners warped by ``H = K R K^-1``. Then clipped to ``[0, W-1] x [0, H-1]``.
    - Instances whose clipped 2D box (or, in 'box3d' mode, clipped projected 3D box) is empty
      or whose new centre is behind the camera are dropped from every per-instance array
      (:data:`INSTANCE_KEYS`) together. Centres outside the image are kept.

    Args:
        results: the dict with the per-instance arrays (numpy; 3D boxes as
            ``CameraInstance3DBoxes``).
        K: ``(3, 3)`` intrinsics of the image; t: ``(3,)`` camera offset (``K^-1 p4``).
        R: ``(3, 3)`` camera rotation.
        width, height: size of the warped image, pixels.
        bbox_mode: ``'box3d'`` or ``'homography'``.
        who: the caller, for error messages.

    Raises:
        ValueError: per-instance arrays of different lengths, or ``depths`` without 3D boxes.
        TypeError: 3D boxes that are not camera boxes.
    """
    if bbox_mode not in BBOX_MODES:
        raise ValueError(f'{who}: bbox_mode must be one of {BBOX_MODES}, got {bbox_mode!r}')
    present, n = instance_arrays(results, who)
    if n == 0:
        return
    H = rotation_homography(np.asarray(K, dtype=np.float64), np.asarray(R, dtype=np.float64))
    keep = np.ones(n, dtype=bool)
    box3d_2d = None
    if 'gt_bboxes_3d' in results:
        boxes = results['gt_bboxes_3d']
        if not isinstance(boxes, CameraInstance3DBoxes):
            raise TypeError(
                f'{who}: gt_bboxes_3d must be CameraInstance3DBoxes (use '
                f"box_type_3d='Camera'), got {type(boxes).__name__} in {image_name(results)}"
            )
        old_corners = boxes.corners.numpy().astype(np.float64)
        new_tensor = rotate_camera_boxes(boxes.tensor.numpy(), R, t)
        boxes.tensor = torch.as_tensor(new_tensor, dtype=boxes.tensor.dtype)
        new_corners = boxes.corners.numpy().astype(np.float64)
        gravity = boxes.gravity_center.numpy().astype(np.float64)
        uv, depth = project_points(K, gravity + t)
        if 'centers_2d' in results:
            results['centers_2d'] = uv.astype(np.asarray(results['centers_2d']).dtype)
        if 'depths' in results:
            results['depths'] = depth.astype(np.asarray(results['depths']).dtype)
        keep &= depth > 0
        uv_old, z_old = project_points(K, old_corners + t)
        uv_new, z_new = project_points(K, new_corners + t)
        ok = (z_old.min(axis=1) > MIN_CORNER_DEPTH) & (z_new.min(axis=1) > MIN_CORNER_DEPTH)
        box3d_2d = (
            enclosing_boxes(uv_old, width, height),
            enclosing_boxes(uv_new, width, height),
            ok,
        )
    else:
        if 'depths' in results:
            raise ValueError(
                f'{who}: depths without gt_bboxes_3d in {image_name(results)}: the new depths '
                'need the 3D centres (load them with with_bbox_3d=True)'
            )
        if 'centers_2d' in results:
            c = np.asarray(results['centers_2d'])
            results['centers_2d'] = warp_pixels(H, c.astype(np.float64)).astype(c.dtype)
    if 'gt_bboxes' in results:
        bb = np.asarray(results['gt_bboxes'], dtype=np.float64)
        new = enclosing_boxes(warp_pixels(H, box_corners_2d(bb)), width, height)
        if bbox_mode == 'box3d' and box3d_2d is not None:
            b_old, b_new, ok = box3d_2d
            shifted = bb + (b_new - b_old)
            shifted[:, [0, 2]] = shifted[:, [0, 2]].clip(0, width - 1)
            shifted[:, [1, 3]] = shifted[:, [1, 3]].clip(0, height - 1)
            new[ok] = shifted[ok]
            # the whole projected 3D box left the image
            keep &= ~(ok & ((b_new[:, 2] <= b_new[:, 0]) | (b_new[:, 3] <= b_new[:, 1])))
        keep &= (new[:, 2] > new[:, 0]) & (new[:, 3] > new[:, 1])
        results['gt_bboxes'] = new.astype(np.asarray(results['gt_bboxes']).dtype)
    keep_instances(results, present, keep)


def instance_arrays(results: Mapping[str, Any], who: str) -> Tuple[list, int]:
    """The per-instance arrays of ``results`` (:data:`INSTANCE_KEYS` present) and their one
    length (0 when there are none).

    Raises:
        ValueError: the arrays have different lengths.
    """
    present = [k for k in INSTANCE_KEYS if k in results]
    lengths = {k: len(results[k]) for k in present}
    if len(set(lengths.values())) > 1:
        raise ValueError(
            f'{who}: per-instance arrays of {image_name(results)} have different lengths {lengths}'
        )
    return present, next(iter(lengths.values()), 0)


def keep_instances(results: Dict[str, Any], keys: Sequence[str], keep: np.ndarray) -> None:
    """Keep the instances where ``keep`` (``(N,)`` bool) is true in every array of ``keys``
    (3D boxes are changed in place)."""
    if keep.all():
        return
    for key in keys:
        value = results[key]
        if isinstance(value, BaseInstance3DBoxes):
            value.tensor = value.tensor[torch.from_numpy(keep)]
        else:
            results[key] = value[keep]


def _rotation_was_applied(data_sample: Mapping[str, Any]) -> bool:
    """Whether metas other than ``cam_rotation`` say a camera rotation was applied."""
    delta = data_sample.get('cam_pose_delta')
    if delta is not None and np.any(np.asarray(delta, dtype=np.float64) != 0):
        return True
    warp = data_sample.get('img_warp')
    if warp is not None:
        warp = np.asarray(warp, dtype=np.float64)
        if warp.shape == (3, 3) and not np.allclose(warp[2], (0.0, 0.0, warp[2, 2]), atol=1e-12):
            return True  # a projective (not affine) pixel map: only a rotation makes one
    return False


def undo_camera_rotation(data_sample: Dict[str, Any], who: str = 'undo_camera_rotation') -> bool:
    """Map the predictions of one sample from the rotated camera frame back to the original.

    ``RandomCameraPose`` moved the scene by ``X -> R (X + t) - t`` (``R`` = the packed
    ``cam_rotation``, ``t`` = the colour camera's offset in ``cam2img = [K | K t]``) and warped
    the image by ``H = K R K^-1``. The inverse is applied here, symmetric with the transform:

    - ``pred_instances_3d.bboxes_3d`` (``CameraInstance3DBoxes``) ->
      ``rotate_camera_boxes(boxes, R^T, t)``: gravity centres exact, dimensions kept, yaw =
      the back-rotated heading projected on the camera x-z plane (the tilt a rotated upright
      box would have is dropped, as in the transform). A KITTI metric recomputes the 2D boxes
      of 3D predictions from these boxes with the info's ``P2``, so those follow.
    - ``pred_instances.bboxes`` (2D-only predictions, pixels of the loaded image size) ->
      enclosing box of the four corners mapped by ``H^-1 = K R^T K^-1``, clipped to
      ``ori_shape`` when present. Exact for the corners; the enclosing box of a rolled box is
      larger than the box itself (a ``w x h`` box about ``h |roll|`` wider and ``w |roll|``
      taller, roll in radians).

    Samples without ``cam_rotation``, or with the identity, are left unchanged.

    Args:
        data_sample: one sample as ``BaseMetric.process`` receives it (a dict holding the
            metainfo keys and ``pred_instances_3d`` / ``pred_instances`` dicts); modified in
            place (new box objects are stored, the caller's box objects are not changed).
        who: the caller, for error messages.

    Returns:
        True if predictions were mapped back (``cam_rotation`` present and not the identity).

    Raises:
        KeyError: the metas say a rotation was applied (``cam_pose_delta`` non-zero or a
            projective ``img_warp``) but ``cam_rotation`` is missing, or ``cam_rotation`` is
            there but ``cam2img`` is not.
        ValueError: ``cam_rotation`` is not a 3x3 rotation, the sample was flipped after the
            rotation, or the 3D predictions are not camera boxes.
    """
    name = image_name(data_sample)
    if 'cam_rotation' not in data_sample or data_sample['cam_rotation'] is None:
        if _rotation_was_applied(data_sample):
            raise KeyError(
                f'{who}: {name} was perturbed by a camera rotation (cam_pose_delta / img_warp) '
                'but its metas have no cam_rotation, so its predictions cannot be mapped back '
                'to the frame of the ground truth. Pack with MoGDEPack3DDetInputs (or add '
                "'cam_rotation' and 'cam2img' to Pack3DDetInputs.meta_keys)."
            )
        return False
    R = np.asarray(data_sample['cam_rotation'], dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f'{who}: cam_rotation of {name} is not a finite 3x3')
    if not np.allclose(R @ R.T, np.eye(3), rtol=0.0, atol=ROTATION_ATOL) or np.linalg.det(R) <= 0:
        raise ValueError(f'{who}: cam_rotation of {name} is not a rotation: {R.tolist()}')
    if np.array_equal(R, np.eye(3)):
        return False
    if data_sample.get('flip', False):
        raise ValueError(
            f'{who}: {name} was flipped after its camera rotation; test-time flips are not '
            'supported with a camera perturbation'
        )
    if data_sample.get('cam2img') is None:
        raise KeyError(
            f'{who}: {name} has a cam_rotation but no cam2img in its metas: the rotation '
            'centre (the camera offset t of cam2img = [K | K t]) is unknown'
        )
    K, t = split_projection(data_sample['cam2img'])

    pred_3d = data_sample.get('pred_instances_3d')
    if pred_3d is not None and 'bboxes_3d' in pred_3d:
        boxes = pred_3d['bboxes_3d']
        if not isinstance(boxes, CameraInstance3DBoxes):
            raise ValueError(
                f'{who}: the 3D predictions of {name} are {type(boxes).__name__}, not '
                'CameraInstance3DBoxes: cannot undo a camera rotation on them'
            )
        tensor = boxes.tensor
        back = rotate_camera_boxes(tensor.detach().cpu().numpy(), R.T, t)
        moved = copy.copy(boxes)  # same box type and settings; keeps the tensor's dtype
        moved.tensor = torch.as_tensor(back, dtype=tensor.dtype, device=tensor.device)
        pred_3d['bboxes_3d'] = moved

    pred_2d = data_sample.get('pred_instances')
    if pred_2d is not None and 'bboxes' in pred_2d and len(pred_2d['bboxes']):
        bboxes = pred_2d['bboxes']
        bb = np.asarray(torch.as_tensor(bboxes).detach().cpu().numpy(), dtype=np.float64)
        uv = warp_pixels(rotation_homography(K, R.T), box_corners_2d(bb))
        new = bb.copy()
        shape = data_sample.get('ori_shape')
        height, width = shape[:2] if shape is not None else (None, None)
        new[:, :4] = enclosing_boxes(uv, width, height)
        like = torch.as_tensor(bboxes)
        pred_2d['bboxes'] = torch.as_tensor(new, dtype=like.dtype, device=like.device)
    return True
