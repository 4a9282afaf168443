"""Registered modules; importing this package registers them.

- `rotated_iou`: exact BEV / 3D overlaps of rotated boxes (KITTI camera convention).
- `kitti_eval`: the KITTI protocol (mmdet3d's) with those overlaps, right on CPU; a small
  KITTI label-file reader.
- `kitti_metric`: ``MoGDEKittiMetric`` (registered in mmdet3d's ``METRICS``), a drop-in for
  ``KittiMetric``.
- `distance_metric`: ``MoGDEDistanceKittiMetric`` (registered), ``MoGDEKittiMetric``'s figures
  plus AP40, depth errors and pose errors per ground-truth distance bin, computed by
  `distance_eval` (pure functions on KITTI annotation dicts).

The camera moves the metrics undo (``undo_camera_rotation``) are in
:mod:`mogde_plugin.structures`.
"""

from .distance_metric import MoGDEDistanceKittiMetric
from .kitti_eval import (
    calculate_iou_partly,
    empty_kitti_anno,
    kitti_eval,
    parse_kitti_label_lines,
    read_kitti_label_file,
)
from .kitti_metric import MoGDEKittiMetric, format_kitti_result_line
from .rotated_iou import (
    bev_box_corners,
    bev_intersection_aligned,
    bev_overlap,
    bev_overlap_aligned,
    box3d_overlap,
    box3d_overlap_aligned,
)

__all__ = [
    'MoGDEDistanceKittiMetric',
    'MoGDEKittiMetric',
    'bev_box_corners',
    'bev_intersection_aligned',
    'bev_overlap',
    'bev_overlap_aligned',
    'box3d_overlap',
    'box3d_overlap_aligned',
    'calculate_iou_partly',
    'empty_kitti_anno',
    'format_kitti_result_line',
    'kitti_eval',
    'parse_kitti_label_lines',
    'read_kitti_label_file',
]
