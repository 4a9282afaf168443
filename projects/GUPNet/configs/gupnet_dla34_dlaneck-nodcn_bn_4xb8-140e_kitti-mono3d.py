# GUPNet baseline as published (paper Table 2 (a), the core of Tables 1-3): DLA-34 + DLANeck
# (configs/_base_/models/dla34-dlaneck.py, here with plain convs and BatchNorm, as GUPNet's
# DLAUp) at stride 4, MoGDEGUPNetHead (CenterNet 2D stage, 7x7 RoI 3D stage,
# geometry-uncertainty depth), hierarchical task learning, and GUPNet's recipe
# (code/experiments/config.yaml and code/lib of SuperMHP/GUPNet): 1280x384, 3 classes, batch 32
# (4 GPUs x 8), its object filter, flip 0.5 and crop 0.5, Adam 1.25e-3 with weight decay 1e-5
# on every parameter but the biases, a 5-epoch cosine warm-up from 1e-5, 140 epochs, lr x0.1
# from epoch 95 and x0.01 from 125. No camera-pose augmentation: the _pose-aug twin adds it. The
# pipelines are the pose-aware ones of configs/_base_/datasets/kitti-mono3d-ground-pose.py,
# metric the CPU-correct KITTI one. The +MoGDE twin (mogde-gupnet_...) inherits this file and
# changes only the model.
_base_ = ['../../../configs/_base_/kitti-mono3d-dla34.py']

# GUPNet's class mean sizes (l, h, w) in mmdet3d's label order
mean_sizes = {
    'Pedestrian': (0.84422524, 1.76255119, 0.66068622),
    'Cyclist': (1.76282397, 1.73698127, 0.59706367),
    'Car': (3.88311640418, 1.52563191462, 1.62856739989),
}
norm_cfg = dict(type='BN')

model = dict(
    type='SingleStageMono3DDetector',
    backbone=dict(norm_cfg=dict(_delete_=True, **norm_cfg)),
    neck=dict(norm_cfg=dict(_delete_=True, **norm_cfg), use_dcn=False),
    bbox_head=dict(
        type='MoGDEGUPNetHead',
        num_classes=3,
        in_channels=64,
        feat_channels=256,
        roi_size=7,
        train_roi_source='predicted',
        bbox_coder=dict(
            type='MoGDEGUPNetCoder',
            mean_sizes=[mean_sizes[c] for c in _base_.class_names],
            stride=4,
            num_heading_bins=12,
        ),
    ),
    train_cfg=None,
    test_cfg=dict(topk=50, local_maximum_kernel=3, score_thr=0.2),
)

# GUPNet's data: its object filter (objects at KITTI's 'UnKnown' level get no target) right
# after the labels are loaded, and its crop (scale ~ clip(N(1, 0.4^2), 0.6, 1.4), centre shift
# ~ clip(N(0, 0.1^2), -0.2, 0.2) image sizes, probability 0.5) in place of SMOKE's shift-scale
train_pipeline = [
    step
    for p in _base_.ground_pose_train_pipeline
    if p['type'] != 'RandomCameraPose'
    for step in (
        [p, dict(type='MoGDEGUPNetObjectFilter')]
        if p['type'] == 'LoadAnnotations3D'
        else [dict(type='RandomCropScale', scale=0.4, shift=0.1, prob=0.5)]
        if p['type'] == 'RandomShiftScale'
        else [p]
    )
]
# the augmenting steps an overfit run drops: the fragment's, with the crop
ground_pose_augmentations = (*_base_.ground_pose_augmentations, 'RandomCropScale')
test_pipeline = _base_.ground_pose_test_pipeline
train_dataloader = dict(batch_size=8, num_workers=4, dataset=dict(pipeline=train_pipeline))
val_dataloader = dict(dataset=dict(pipeline=test_pipeline))
test_dataloader = val_dataloader

lr = 1.25e-3
max_epochs = 140
optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='Adam', lr=lr, weight_decay=1e-5),
    paramwise_cfg=dict(bias_decay_mult=0.0),  # GUPNet decays every parameter but the biases
    clip_grad=None,
)
# GUPNet's learning rate by epoch e (its warm-up and step schedulers, stepped once per epoch):
# 1e-5 + (lr - 1e-5) (1 - cos(pi e / 5)) / 2 for e = 0..5, then lr, x0.1 from epoch 95, x0.01
# from 125 (its decay list [90, 120] counts the epochs after the warm-up). Here: a one-step
# ConstantLR puts epoch 0 at 1e-5 (its window [0, 1) ends before the step that would undo the
# factor); the cosine then moves the lr towards eta_min = lr (eta_min_ratio 1), reaching it at
# epoch 5.
param_scheduler = [
    dict(type='ConstantLR', factor=1e-5 / lr, by_epoch=True, begin=0, end=1),
    dict(type='CosineAnnealingLR', T_max=5, eta_min_ratio=1.0, by_epoch=True, begin=0, end=6),
    dict(
        type='MultiStepLR', by_epoch=True, begin=0, end=max_epochs, milestones=[95, 125], gamma=0.1
    ),
]
train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=10)
auto_scale_lr = dict(enable=False, base_batch_size=32)

# each task's loss weight from its parents' recent loss drops (GUPNet's HTL, 5-epoch window)
custom_hooks = [dict(type='MoGDEHierarchicalTaskLearningHook', stat_epochs=5)]
default_hooks = dict(checkpoint=dict(type='CheckpointHook', interval=10, max_keep_ckpts=3))
find_unused_parameters = True  # a batch without objects leaves the RoI branches unused
randomness = dict(seed=444)  # GUPNet's seed
