"""The data step that gives the M3D-RPN head its ignore regions (M3D-RPN's ``ilbls``,
``min_gt_vis``).

mmdet3d's KITTI dataset keeps only the objects of its classes; M3D-RPN also needs the objects
of its ignore classes (``Van``) and every object's visibility. This transform, right after
``LoadAnnotations3D``, appends the frame's objects of ``ignore_classes`` to every per-instance
array with label -1 and stores each object's KITTI occlusion state as ``attr_labels``; the
later transforms move, flip, resize and drop them like any other object, and the head turns
them into ignore regions (:mod:`.sampling`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.datasets.convert_utils import kitti_categories
from mmdet3d.registry import TRANSFORMS
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.logging import print_log

from mogde_plugin.structures.boxes import INSTANCE_KEYS
from mogde_plugin.structures.camera import image_name

__all__ = ['MoGDEM3DRPNIgnoreRegions']

#: the key of an instance's KITTI occlusion state (0..3) in the frame's instances
OCCLUSION_KEY = 'occluded'


@TRANSFORMS.register_module()
class MoGDEM3DRPNIgnoreRegions(BaseTransform):
    """Add the ignore-class objects (label -1) and the occlusion states (``attr_labels``).

    Reads ``results['instances']`` (the frame's camera instances: ``bbox_label`` an index into
    mmdet3d's KITTI categories ``kitti_categories``, ``bbox``, ``bbox_3d`` (bottom centre),
    ``center_2d``, ``depth`` and, when the infos record it, ``occluded``) and the per-instance
    arrays of ``LoadAnnotations3D`` (the instances of ``classes``, in order). Writes every
    array of :data:`~mogde_plugin.structures.boxes.INSTANCE_KEYS` that is present with the
    instances of ``ignore_classes`` appended (labels -1; ``gt_ignore_flags`` True) and
    ``attr_labels`` ``(N,)`` int64: each object's KITTI occlusion state, -1 where the infos
    do not record it (the head then treats the object as fully visible; logged once).

    Args:
        classes: the dataset's classes, in label order (checked against the loaded labels).
        ignore_classes: the classes whose objects become ignore regions (M3D-RPN: ``Van``).

    Raises:
        ValueError: a class outside mmdet3d's KITTI categories, an ignore class that is also a
            class, loaded labels that are not the frame's instances of ``classes``, or
            ``attr_labels`` already present (each naming the image).
    """

    _warned_no_occlusion = False

    def __init__(self, classes: Sequence[str], ignore_classes: Sequence[str] = ('Van',)) -> None:
        self.classes = tuple(classes)
        self.ignore_classes = tuple(ignore_classes)
        unknown = [c for c in self.classes + self.ignore_classes if c not in kitti_categories]
        if unknown:
            raise ValueError(
                f'{type(self).__name__}: {unknown} are not KITTI categories {kitti_categories}'
            )
        both = sorted(set(self.classes) & set(self.ignore_classes))
        if both:
            raise ValueError(f'{type(self).__name__}: {both} are both classes and ignore classes')

    def _occlusion(self, instances: list[dict]) -> np.ndarray:
        states = [inst.get(OCCLUSION_KEY, -1) for inst in instances]
        if any(s == -1 for s in states) and not type(self)._warned_no_occlusion:
            type(self)._warned_no_occlusion = True
            print_log(
                f'{type(self).__name__}: the infos record no {OCCLUSION_KEY!r} per camera '
                'instance; no object is ignored for its visibility',
                logger='current',
                level=30,
            )
        return np.asarray(states, dtype=np.int64).reshape(-1)

    def transform(self, results: dict) -> dict:
        """Append the ignore-class objects and set ``attr_labels``."""
        name = image_name(results)
        who = type(self).__name__
        if 'attr_labels' in results:
            raise ValueError(f'{who}: {name}: attr_labels is already set')
        instances = list(results.get('instances') or [])
        category = [kitti_categories[int(inst['bbox_label'])] for inst in instances]
        kept = [inst for inst, c in zip(instances, category) if c in self.classes]
        extra = [inst for inst, c in zip(instances, category) if c in self.ignore_classes]
        loaded = np.asarray(results.get('gt_labels_3d', []), dtype=np.int64).reshape(-1)
        expected = [self.classes.index(c) for c in category if c in self.classes]
        if loaded.tolist() != expected:
            raise ValueError(
                f"{who}: {name}: the loaded labels {loaded.tolist()} are not the frame's "
                f'instances of {self.classes} ({expected}); put {who} right after '
                'LoadAnnotations3D'
            )
        occluded = self._occlusion(kept + extra)
        n = len(extra)
        new = dict(
            gt_bboxes=np.asarray([i['bbox'] for i in extra], dtype=np.float32).reshape(n, 4),
            gt_bboxes_labels=np.full(n, -1, dtype=np.int64),
            gt_labels_3d=np.full(n, -1, dtype=np.int64),
            centers_2d=np.asarray([i['center_2d'] for i in extra], dtype=np.float32).reshape(n, 2),
            depths=np.asarray([i['depth'] for i in extra], dtype=np.float32).reshape(n),
            gt_ignore_flags=np.ones(n, dtype=bool),
        )
        for key in INSTANCE_KEYS:
            if key not in results or key == 'attr_labels':
                continue
            value = results[key]
            if key == 'gt_bboxes_3d':
                boxes = np.asarray([i['bbox_3d'] for i in extra], dtype=np.float32)
                added = CameraInstance3DBoxes(boxes.reshape(n, 7), box_dim=7)
                results[key] = CameraInstance3DBoxes.cat([value, added])
            else:
                add = new[key].astype(np.asarray(value).dtype, copy=False)
                results[key] = np.concatenate([np.asarray(value).reshape(-1, *add.shape[1:]), add])
        results['attr_labels'] = occluded
        return results

    def __repr__(self) -> str:
        return (
            f'{type(self).__name__}(classes={self.classes}, ignore_classes={self.ignore_classes})'
        )
