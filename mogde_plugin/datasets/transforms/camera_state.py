"""Per-sample camera bookkeeping shared by the MoGDE data transforms.

Every MoGDE transform keeps three entries of the results dict right:

- ``input_cam2img``: the projection of the image the network actually sees (same shape as
  ``cam2img``: ``(3, 3)``, ``(3, 4)`` or ``(4, 4)``, float64). It maps the 3D labels of
  ``results`` (``gt_bboxes_3d``, the ground plane) to pixels of ``results['img']`` under the
  pixel-centre convention of docs/conventions.md. A KITTI ``P2`` has a 4th column
  ``p4 = K t``: the colour camera's centre sits at ``-t`` (about 6 cm from the rectified
  frame's origin); it is kept as ``t`` through every transform, never dropped.
- ``img_warp``: ``(3, 3)`` homography from pixels of the ORIGINAL loaded image to pixels of
  the current image (affine unless a :class:`RandomCameraPose` ran). For visualisation and for
  mapping network outputs back.
- ``cam_rotation``: ``(3, 3)``, the total camera rotation applied by :class:`RandomCameraPose`
  (identity otherwise): the current 3D labels are ``R (X + t) - t`` of the labels before the
  rotation (conjugated by the mirror when a flip follows).

Stock mmdet3d transforms that move pixels (``AffineResize``, ``RandomFlip3D``, ``Resize3D``,
...) do not update these entries. To make a wrong pipeline fail loudly instead of producing a
silently wrong camera, every MoGDE transform stores a snapshot (image size and ``cam2img``)
after it ran and checks it the next time a MoGDE transform runs.
"""

from __future__ import annotations

from typing import Any, Tuple

import numpy as np

#: results keys written by the MoGDE transforms (packed by ``MoGDEPack3DDetInputs``).
CAMERA_KEYS: Tuple[str, ...] = ('input_cam2img', 'img_warp', 'cam_rotation')

_SNAPSHOT_KEY = '_mogde_camera_snapshot'


def _sample_name(results: dict) -> str:
    """A short description of the sample for error messages."""
    parts = []
    if 'sample_idx' in results:
        parts.append(f'sample_idx={results["sample_idx"]}')
    if 'img_path' in results:
        parts.append(f'img_path={results["img_path"]}')
    return ', '.join(parts) if parts else 'sample'


def split_projection(P: Any) -> Tuple[np.ndarray, np.ndarray]:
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
    if P.shape not in ((3, 3), (3, 4), (4, 4)):
        raise ValueError(f'cam2img must be 3x3, 3x4 or 4x4, got shape {P.shape}')
    if P.shape == (4, 4) and not np.allclose(P[3], (0.0, 0.0, 0.0, 1.0)):
        raise ValueError(f'a 4x4 cam2img must end with the row (0, 0, 0, 1), got {P[3]}')
    K = P[:3, :3].copy()
    if abs(np.linalg.det(K)) < 1e-12:
        raise ValueError(f'cam2img has a singular 3x3 part: {K.tolist()}')
    t = np.zeros(3) if P.shape == (3, 3) else np.linalg.solve(K, P[:3, 3])
    return K, t


def compose_projection(K: np.ndarray, t: np.ndarray, shape: Tuple[int, ...]) -> np.ndarray:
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
        raise ValueError(f'cam2img shape {np.asarray(current).shape} != {P.shape}')
    if isinstance(current, np.ndarray):
        current[...] = P
        return
    for i, row in enumerate(current):
        row[:] = P[i] if isinstance(row, np.ndarray) else [float(v) for v in P[i]]


def _snapshot(results: dict) -> dict:
    return dict(
        img_shape=tuple(results['img'].shape[:2]),
        cam2img=np.asarray(results['cam2img'], dtype=np.float64).copy(),
    )


def _check_keys(results: dict, who: str) -> None:
    for key in ('img', 'cam2img'):
        if key not in results:
            raise KeyError(
                f'{who}: results has no {key!r} ({_sample_name(results)}); load the image with '
                "LoadImageFromFileMono3D (it sets 'img' and 'cam2img') before this transform"
            )


def ensure_camera_state(results: dict, who: str) -> None:
    """Start the camera bookkeeping, or check that nothing untracked moved the pixels.

    The first MoGDE transform of a pipeline starts it from the loaded image; that is only
    allowed while the image is still the loaded one (no flip, resize, crop or affine warp
    recorded). Later calls compare the snapshot of the last MoGDE transform with the current
    image size and ``cam2img``.

    Args:
        results: The pipeline's results dict (modified in place).
        who: Name of the calling transform, for error messages.

    Raises:
        RuntimeError: when a transform that changes the image geometry ran without updating
            ``input_cam2img`` (use its ``MoGDE`` variant).
    """
    _check_keys(results, who)
    if _SNAPSHOT_KEY in results and 'input_cam2img' in results:
        old = results[_SNAPSHOT_KEY]
        now = _snapshot(results)
        changed = []
        if old['img_shape'] != now['img_shape']:
            changed.append(f'image size {old["img_shape"]} -> {now["img_shape"]}')
        if old['cam2img'].shape != now['cam2img'].shape or not np.allclose(
            old['cam2img'], now['cam2img'], rtol=0.0, atol=1e-6
        ):
            changed.append('cam2img changed')
        if changed:
            raise RuntimeError(
                f'{who}: the image geometry changed since the last MoGDE transform '
                f'({"; ".join(changed)}) in {_sample_name(results)}: a stock transform '
                '(AffineResize, RandomFlip3D, Resize3D, RandomResize3D, RandomCrop3D, ...) ran '
                'without updating input_cam2img. Use MoGDEAffineResize, MoGDERandomFlip3D, '
                'MoGDEResize3D or MoGDERandomResize3D instead.'
            )
        return
    evidence = []
    if 'ori_shape' in results and tuple(results['ori_shape'][:2]) != tuple(
        results['img'].shape[:2]
    ):
        evidence.append(f'image size {results["img"].shape[:2]} != ori_shape')
    if results.get('flip', False):
        evidence.append("'flip' is True")
    for key in ('trans_mat', 'scale_factor', 'img_crop_offset', 'crop_offset'):
        if key in results and not (key == 'scale_factor' and np.allclose(results[key], 1.0)):
            evidence.append(f'{key!r} is set')
    if evidence:
        raise RuntimeError(
            f'{who}: the camera bookkeeping must start on the loaded image, but a geometric '
            f'transform already ran ({"; ".join(evidence)}) in {_sample_name(results)}. Put '
            'LoadGroundPose right after the loading transforms and use the MoGDE variants of '
            'the geometric transforms.'
        )
    P = np.asarray(results['cam2img'], dtype=np.float64)
    split_projection(P)  # validates the shape and K
    results['input_cam2img'] = P.copy()
    results['img_warp'] = np.eye(3)
    results['cam_rotation'] = np.eye(3)
    results[_SNAPSHOT_KEY] = _snapshot(results)


def commit_camera_state(results: dict) -> None:
    """Record the snapshot after a MoGDE transform updated the camera entries."""
    results[_SNAPSHOT_KEY] = _snapshot(results)
