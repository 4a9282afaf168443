# MonoPair-style baseline (paper Table 4, MonoPair row): DLA-34 + DLANeck with DCN at stride 4
# (configs/_base_/models/dla34-dlaneck.py), mogde_plugin's MoGDEMonoPairHead (CenterNet object
# keypoints, range-circle pair keypoints, uncertainty-weighted least-squares locations at
# inference), on mmdet3d's KITTI mono3d data with the pose-aware pipelines of
# configs/_base_/datasets/kitti-mono3d-ground-pose.py without camera-pose augmentation (the
# _pose-aug twin adds it) and the CPU-correct KITTI metric. Schedule:
# SMOKE's (1280x384, 4 GPUs x 8, Adam 2.5e-4, 72 epochs, x0.1 at 50); MonoPair's own recipe was not
# published. The detector is MoGDEMono3D without GDE (the plain SingleStageMono3DDetector); the
# +MoGDE twin (mogde-monopair_...) inherits this file and changes only the model.
_base_ = ['../../../configs/_base_/kitti-mono3d-dla34.py']

model = dict(
    type='MoGDEMono3D',
    bbox_head=dict(
        type='MoGDEMonoPairHead',
        num_classes=3,
        in_channels=64,
        feat_channels=256,
        bbox_coder=dict(type='MoGDEMonoPairCoder', stride=4, num_heading_bins=4),
    ),
    train_cfg=None,
    test_cfg=dict(
        topk=50, local_maximum_kernel=3, score_thr=0.25, pair_score_thr=0.3, adjust_locations=True
    ),
)

train_pipeline = [p for p in _base_.ground_pose_train_pipeline if p['type'] != 'RandomCameraPose']
test_pipeline = _base_.ground_pose_test_pipeline
train_dataloader = dict(batch_size=8, num_workers=4, dataset=dict(pipeline=train_pipeline))
val_dataloader = dict(dataset=dict(pipeline=test_pipeline))
test_dataloader = val_dataloader

max_epochs = 72
train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=5)
param_scheduler = [
    dict(type='MultiStepLR', begin=0, end=max_epochs, by_epoch=True, milestones=[50], gamma=0.1)
]
optim_wrapper = dict(type='OptimWrapper', optimizer=dict(type='Adam', lr=2.5e-4), clip_grad=None)
find_unused_parameters = True
randomness = dict(seed=0)
