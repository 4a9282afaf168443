"""KITTI infos with ground pose, and pose-aware transforms (registered in mmdet3d's TRANSFORMS)."""

from . import transforms  # noqa: F401
