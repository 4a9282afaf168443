# What the full KITTI configs of the package's own cores (GUPNet-, M3D-RPN- and MonoPair-style)
# share: mmdet3d's KITTI monocular data and default runtime, the pose-aware pipelines
# (configs/_base_/datasets/kitti-mono3d-ground-pose.py) with the CPU-correct KITTI metric for
# validation and test, DLA-34 + DLANeck (configs/_base_/models/dla34-dlaneck.py), the
# validation and test loops and the plugin import. A core's full config lists this file first
# and adds its detector and head, its pipelines and loaders and its schedule. (SMOKE's full
# config inherits mmdet3d's SMOKE config instead.)
_base_ = [
    'mmdet3d::_base_/datasets/kitti-mono3d.py',
    'mmdet3d::_base_/default_runtime.py',
    './datasets/kitti-mono3d-ground-pose.py',
    './models/dla34-dlaneck.py',
]

custom_imports = dict(imports=['mogde_plugin'], allow_failed_imports=False)

val_evaluator = _base_.ground_pose_evaluator
test_evaluator = val_evaluator
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')
