"""GUPNet's object filter: the labelled objects its training gives targets to.

GUPNet's KITTI dataset skips every object at the KITTI level 'UnKnown' (no heatmap peak, no
loss). The level of a label line, with ``h = y2 - y1 + 1`` the height of the label's 2D box
(read as float32):

- 'DontCare': truncation -1;
- 'Easy': ``h >= 40``, truncation <= 0.15, occlusion 0;
- 'Moderate': ``h >= 25``, truncation <= 0.3, occlusion <= 1;
- 'Hard': ``h >= 25``, truncation <= 0.5, occlusion <= 2;
- 'UnKnown': none of these.

(KITTI's devkit levels, :func:`mogde_plugin.datasets.kitti_converter.kitti_difficulty`, need
``y2 - y1 > 25`` instead.) GUPNet's 2D and 3D losses are also masked to truncation <= 0.5 and
occlusion <= 2, which every object above 'UnKnown' meets: dropping the 'UnKnown' objects
before any augmentation gives GUPNet's targets, and its head needs no further mask.

:class:`MoGDEGUPNetObjectFilter` is that step of a pipeline; it reads the label fields that
the package's converter stores in every ``cam_instances`` record (``truncated``,
``occluded``, ``annotated_bbox``).
"""

from __future__ import annotations

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from mogde_plugin.structures.boxes import instance_arrays, keep_instances
from mogde_plugin.structures.camera import image_name

__all__ = ['LABEL_FIELDS', 'MoGDEGUPNetObjectFilter', 'gupnet_unknown_level']

#: ``ann_info`` fields the filter reads (per instance, from the info file's cam_instances).
LABEL_FIELDS: tuple[str, ...] = ('truncated', 'occluded', 'annotated_bbox')


def gupnet_unknown_level(
    truncated: np.ndarray, occluded: np.ndarray, annotated_bbox: np.ndarray
) -> np.ndarray:
    """Whether each object is at GUPNet's KITTI level 'UnKnown' (see the module docstring).

    Args:
        truncated: ``(N,)`` KITTI truncation (-1 for DontCare).
        occluded: ``(N,)`` KITTI occlusion state.
        annotated_bbox: ``(N, 4)`` the label's 2D boxes ``(x1, y1, x2, y2)``, pixels.

    Returns:
        ``(N,)`` bool.
    """
    truncated = np.asarray(truncated, dtype=np.float64).reshape(-1)
    occluded = np.asarray(occluded, dtype=np.float64).reshape(-1)
    box = np.asarray(annotated_bbox, dtype=np.float32).reshape(-1, 4).astype(np.float64)
    height = box[:, 3] - box[:, 1] + 1.0
    dont_care = truncated == -1
    hard_or_easier = (height >= 25) & (truncated <= 0.5) & (occluded <= 2)
    return ~dont_care & ~hard_or_easier


@TRANSFORMS.register_module()
class MoGDEGUPNetObjectFilter(BaseTransform):
    """Drop the objects at GUPNet's level 'UnKnown' from every per-instance array.

    Reads ``truncated``, ``occluded`` and ``annotated_bbox`` from ``results['ann_info']`` and
    drops the objects :func:`gupnet_unknown_level` marks from the per-instance arrays
    (``gt_bboxes``, ``gt_bboxes_labels``, ``gt_bboxes_3d``, ``gt_labels_3d``, ``centers_2d``,
    ``depths``, ...). Put it right after ``LoadAnnotations3D``, before any step that moves or
    drops objects (the arrays must still match ``ann_info`` one to one). A frame without
    objects passes unchanged.

    Raises:
        KeyError: ``ann_info`` lacks one of the label fields (an info file written by
            another converter: write it with ``tools/dataset_converters/create_kitti_infos.py``).
        ValueError: the per-instance arrays no longer match ``ann_info``.
    """

    def transform(self, results: dict) -> dict:
        """Drop the 'UnKnown' objects.

        Args:
            results: The results dict after ``LoadAnnotations3D``.

        Returns:
            The results with the kept objects.
        """
        who = type(self).__name__
        present, n = instance_arrays(results, who)
        if n == 0:
            return results
        ann_info = results.get('ann_info', {})
        for key in LABEL_FIELDS:
            if key not in ann_info:
                raise KeyError(
                    f'{who}: the ann_info of {image_name(results)} has no {key!r}: its info '
                    'file does not carry the label fields of each cam_instances record; write '
                    'it with tools/dataset_converters/create_kitti_infos.py'
                )
            if len(ann_info[key]) != n:
                raise ValueError(
                    f'{who}: {image_name(results)} has {n} objects but ann_info[{key!r}] has '
                    f'{len(ann_info[key])}: put {who} right after LoadAnnotations3D'
                )
        keep = ~gupnet_unknown_level(*(ann_info[key] for key in LABEL_FIELDS))
        keep_instances(results, present, keep)
        return results
