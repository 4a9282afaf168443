"""Per-image camera state and the labels that move with it (below datasets, models, evaluation).

- `camera`: the projection of the image the network sees (``network_input_cam2img`` and its
  batched forms), ``[K | K t]`` splitting, and ``image_name`` for every error message.
- `boxes`: camera boxes rotated and un-rotated with the camera, instances moved with it.
- `ground_pose`: the ``ground_pose`` dict and its change under flips and camera rotations.

May import :mod:`mogde_plugin.geometry`, numpy, torch and mmdet3d's box structures; never the
datasets, models, evaluation or analysis layers.
"""

from .boxes import (
    INSTANCE_KEYS,
    move_instances_with_camera,
    rotate_camera_boxes,
    undo_camera_rotation,
)
from .camera import (
    compose_projection,
    image_name,
    network_input_cam2img,
    network_input_intrinsics,
    network_input_projection,
    pixel_move_records,
    split_projection,
    write_cam2img,
)
from .ground_pose import (
    NOMINAL_GROUND_POSE,
    flip_ground_pose,
    make_ground_pose,
    rotate_ground_pose_dict,
)

__all__ = [
    'INSTANCE_KEYS',
    'NOMINAL_GROUND_POSE',
    'compose_projection',
    'flip_ground_pose',
    'image_name',
    'make_ground_pose',
    'move_instances_with_camera',
    'network_input_cam2img',
    'network_input_intrinsics',
    'network_input_projection',
    'pixel_move_records',
    'rotate_camera_boxes',
    'rotate_ground_pose_dict',
    'split_projection',
    'undo_camera_rotation',
    'write_cam2img',
]
