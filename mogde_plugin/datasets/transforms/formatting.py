"""Packing with the MoGDE meta keys."""

from __future__ import annotations

from typing import List, Optional, Sequence, Union

from mmdet3d.datasets.transforms import Pack3DDetInputs
from mmdet3d.registry import TRANSFORMS

from .camera_state import CAMERA_KEYS, ensure_camera_state

__all__ = ['MoGDEPack3DDetInputs', 'MOGDE_META_KEYS', 'STOCK_META_KEYS']

#: Meta keys the MoGDE transforms add (the model reads ``input_cam2img`` and ``ground_pose``).
MOGDE_META_KEYS = ('ground_pose',) + CAMERA_KEYS + ('cam_pose_delta',)

#: ``Pack3DDetInputs``'s default meta keys in mmdet3d 1.4.
STOCK_META_KEYS = tuple(Pack3DDetInputs.__init__.__defaults__[0])


@TRANSFORMS.register_module()
class MoGDEPack3DDetInputs(Pack3DDetInputs):
    """``Pack3DDetInputs`` that always packs the MoGDE meta keys.

    ``meta_keys`` defaults to the stock default plus :data:`MOGDE_META_KEYS`
    (``ground_pose``, ``input_cam2img``, ``img_warp``, ``cam_rotation``, ``cam_pose_delta``);
    when given, the MoGDE keys are appended to it. Before packing it checks that no stock
    geometric transform ran after the last MoGDE transform (otherwise ``input_cam2img`` would
    be stale), and on a pipeline without any MoGDE transform it still provides
    ``input_cam2img`` (= ``cam2img``) as long as the image is the loaded one.

    Equivalent stock line (without the check)::

        dict(type='Pack3DDetInputs', keys=[...],
             meta_keys=STOCK_META_KEYS + ('ground_pose', 'input_cam2img', 'img_warp',
                                          'cam_rotation', 'cam_pose_delta'))

    Args:
        keys: As ``Pack3DDetInputs``.
        meta_keys: As ``Pack3DDetInputs`` (MoGDE keys added).
    """

    def __init__(self, keys: tuple, meta_keys: Optional[Sequence[str]] = None) -> None:
        meta = list(STOCK_META_KEYS if meta_keys is None else meta_keys)
        meta += [k for k in MOGDE_META_KEYS if k not in meta]
        super().__init__(keys=keys, meta_keys=tuple(meta))

    def transform(self, results: Union[dict, List[dict]]) -> Union[dict, List[dict]]:
        """Check the camera bookkeeping, then pack like ``Pack3DDetInputs``."""
        for res in results if isinstance(results, list) else [results]:
            ensure_camera_state(res, type(self).__name__)
        return super().transform(results)
