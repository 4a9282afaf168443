# SMOKE baseline WITH camera-pose augmentation: the baseline full config
# (smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py, the published recipe) with the
# RandomCameraPose of configs/_base_/datasets/kitti-mono3d-ground-pose.py inserted right after the
# flip, nothing else changed. The pose-robustness study's middle arm (baseline / baseline + pose
# augmentation / MoGDE, paper Table 3, docs/robustness.md): it separates what the augmentation
# buys from what the method buys. The +MoGDE twin (mogde-<this name>) inherits this file.
_base_ = ['./smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py']

train_pipeline = [
    q for p in _base_.train_pipeline for q in (p, *_base_.ground_pose_aug_after.get(p['type'], []))
]
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
