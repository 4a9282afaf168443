"""GUPNet's random crop-and-scale augmentation, as a camera-tracking transform.

GUPNet crops a window of the image and resizes it to the network input in one affine warp.
Here the window is drawn by :class:`RandomCropScale` and the warp is the following
:class:`~.image_transforms.MoGDEAffineResize`, which maps the window's centre to the centre of
``img_scale`` with the scale ``img_scale[0] / size[0]`` and keeps ``input_cam2img`` right.
"""

from __future__ import annotations

import numpy as np
from mmdet3d.registry import TRANSFORMS

from .camera_state import CameraTrackingTransform

__all__ = ['RandomCropScale']


@TRANSFORMS.register_module()
class RandomCropScale(CameraTrackingTransform):
    """Draw GUPNet's crop window for the following ``MoGDEAffineResize``.

    With probability ``prob`` (one ``np.random.random()`` draw), three ``N(0, 1)`` draws
    ``n0, n1, n2`` (``np.random.randn``, in that order) give, for a ``W x H`` image,

    - ``s = clip(1 + scale * n0, 1 - scale, 1 + scale)``, ``size = (W s, H s)``;
    - ``center = (W / 2 + W dx, H / 2 + H dy)`` with
      ``dx = clip(shift * n1, -2 shift, 2 shift)`` and ``dy = clip(shift * n2, -2 shift, 2 shift)``.

    Otherwise the window is the whole image: ``center = (W / 2, H / 2)``, ``size = (W, H)``.
    Writes ``center`` ``(2,)`` and ``size`` ``(2,)`` (float32, pixels of the current image) and
    ``affine_aug`` (whether a window was drawn), the keys of the stock ``RandomShiftScale``.
    No pixel moves here, so the image, the labels and the camera entries stay as they are;
    ``MoGDEAffineResize`` warps the window and updates them. Put it right before
    ``MoGDEAffineResize``: a transform between the two that moves pixels would leave the
    window in the pixels of the image before it.

    Args:
        scale: spread of the window's scale factor; it is also the clip half-range.
        shift: spread of the centre's shift, in image widths (x) and heights (y); clipped at
            ``2 shift``.
        prob: probability of drawing a window.
    """

    def __init__(self, scale: float = 0.4, shift: float = 0.1, prob: float = 0.5) -> None:
        if not 0.0 <= scale < 1.0:
            raise ValueError(f'RandomCropScale: scale must be in [0, 1), got {scale}')
        if shift < 0.0:
            raise ValueError(f'RandomCropScale: shift must be >= 0, got {shift}')
        if not 0.0 <= prob <= 1.0:
            raise ValueError(f'RandomCropScale: prob must be in [0, 1], got {prob}')
        self.scale = scale
        self.shift = shift
        self.prob = prob

    def apply_camera_change(self, results: dict) -> dict:
        """Record the window in ``center`` / ``size`` / ``affine_aug``.

        Args:
            results: The results dict (``img`` read for its size).

        Returns:
            The results with the window added.
        """
        height, width = results['img'].shape[:2]
        image_size = np.array([width, height], dtype=np.float64)
        center = image_size / 2
        size = image_size.copy()
        drawn = bool(np.random.random() < self.prob)
        if drawn:
            s = np.clip(1.0 + self.scale * np.random.randn(), 1.0 - self.scale, 1.0 + self.scale)
            limit = 2.0 * self.shift
            dx = np.clip(self.shift * np.random.randn(), -limit, limit)
            dy = np.clip(self.shift * np.random.randn(), -limit, limit)
            size = image_size * s
            center = center + image_size * np.array([dx, dy])
        results['center'] = center.astype(np.float32)
        results['size'] = size.astype(np.float32)
        results['affine_aug'] = drawn
        return results

    def __repr__(self) -> str:
        return f'{type(self).__name__}(scale={self.scale}, shift={self.shift}, prob={self.prob})'
