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

Every MoGDE transform is a :class:`CameraTrackingTransform`: it starts / checks the
bookkeeping, applies its own change (:meth:`CameraTrackingTransform.apply_camera_change`) and
records the snapshot. Readers of the packed entries (models, metrics) use
:mod:`mogde_plugin.structures.camera`.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np
from mmcv.transforms import BaseTransform

from mogde_plugin.structures.camera import image_name, pixel_move_records, split_projection

#: results keys written by the MoGDE transforms (packed by ``MoGDEPack3DDetInputs``).
CAMERA_KEYS: Tuple[str, ...] = ('input_cam2img', 'img_warp', 'cam_rotation')

_SNAPSHOT_KEY = '_mogde_camera_snapshot'


def _snapshot(results: dict) -> dict:
    return dict(
        img_shape=tuple(results['img'].shape[:2]),
        cam2img=np.asarray(results['cam2img'], dtype=np.float64).copy(),
    )


def _check_keys(results: dict, who: str) -> None:
    for key in ('img', 'cam2img'):
        if key not in results:
            raise KeyError(
                f'{who}: results has no {key!r} ({image_name(results)}); load the image with '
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
                f'({"; ".join(changed)}) in {image_name(results)}: a stock transform '
                '(AffineResize, RandomFlip3D, Resize3D, RandomResize3D, RandomCrop3D, ...) ran '
                'without updating input_cam2img. Use MoGDEAffineResize, MoGDERandomFlip3D, '
                'MoGDEResize3D or MoGDERandomResize3D instead.'
            )
        return
    evidence = pixel_move_records(dict(results, img_shape=results['img'].shape[:2]))
    if evidence:
        raise RuntimeError(
            f'{who}: the camera bookkeeping must start on the loaded image, but a geometric '
            f'transform already ran ({"; ".join(evidence)}) in {image_name(results)}. Put '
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


class CameraTrackingTransform(BaseTransform):
    """Base of the MoGDE transforms: the camera bookkeeping around one camera change.

    :meth:`transform` runs :func:`ensure_camera_state`, then :meth:`apply_camera_change` (the
    subclass's own change of the image, labels and camera entries), then
    :func:`commit_camera_state`. A MoGDE variant of a stock transform lists this class first
    (``class MoGDEX(CameraTrackingTransform, X)``) and calls :meth:`stock_transform` for the
    stock part.
    """

    def transform(self, results: dict) -> dict:
        """Check the camera state, apply this transform's change, record the new state.

        Args:
            results: The pipeline's results dict.

        Returns:
            The transformed results.
        """
        ensure_camera_state(results, type(self).__name__)
        results = self.apply_camera_change(results)
        commit_camera_state(results)
        return results

    def apply_camera_change(self, results: dict) -> dict:
        """This transform's change of the image, the labels and the camera entries.

        Args:
            results: The results dict, its camera state checked.

        Returns:
            The transformed results.
        """
        raise NotImplementedError(f'{type(self).__name__} must define apply_camera_change')

    def stock_transform(self, results: dict) -> dict:
        """The ``transform`` of the next class in the MRO (the stock transform wrapped)."""
        return super().transform(results)
