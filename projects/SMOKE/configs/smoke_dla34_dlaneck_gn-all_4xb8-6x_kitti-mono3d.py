# SMOKE baseline: mmdet3d's published SMOKE (DLA-34 + DLANeck with DCN, 1280x384, Adam 2.5e-4,
# 72 epochs), with the pose-aware pipelines of configs/_base_/datasets/kitti-mono3d-ground-pose.py
# (mmdet3d's SMOKE augmentation; no camera-pose augmentation: the _pose-aug twin adds it) and the
# CPU-correct KITTI metric. The +MoGDE twin (mogde-smoke_...) inherits this file and changes only
# the model, so the two share data, augmentation, schedule and seed.
_base_ = [
    'mmdet3d::smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py',
    '../../../configs/_base_/datasets/kitti-mono3d-ground-pose.py',
]

custom_imports = dict(imports=['mogde_plugin'], allow_failed_imports=False)

train_pipeline = [p for p in _base_.ground_pose_train_pipeline if p['type'] != 'RandomCameraPose']
test_pipeline = _base_.ground_pose_test_pipeline
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
val_dataloader = dict(dataset=dict(pipeline=test_pipeline))
test_dataloader = val_dataloader
val_evaluator = _base_.ground_pose_evaluator
test_evaluator = val_evaluator
randomness = dict(seed=0)
