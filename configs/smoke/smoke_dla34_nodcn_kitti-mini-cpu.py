# mmdet3d's own SMOKE (DLA-34 + DLANeck, no MoGDE), shrunk for a CPU run on the embedded
# KITTI frames (demo/data/kitti). Inherits mmdet3d's published config and changes only:
#   - DLANeck without deformable convolution (DCN's CPU kernel is ~10x slower; DESIGN.md §6),
#   - 320x96 input (stride-4 output 80x24) instead of 1280x384,
#   - no flip / shift-scale augmentation (a few frames, a few iterations),
#   - data on demo/data/kitti, a short schedule.
_base_ = ['./smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py']

data_root = 'demo/data/kitti/'
img_scale = (320, 96)

# no ImageNet download on a machine without internet: DLA-34 starts from random weights
model = dict(backbone=dict(init_cfg=None), neck=dict(use_dcn=False))
env_cfg = dict(dist_cfg=dict(backend='gloo'))

train_pipeline = [
    dict(p, img_scale=img_scale) if p['type'] == 'AffineResize' else p
    for p in _base_.train_pipeline
    if p['type'] not in ('RandomFlip3D', 'RandomShiftScale')  # deterministic few-frame runs
]
test_pipeline = [
    dict(p, img_scale=img_scale) if p['type'] == 'AffineResize' else p for p in _base_.test_pipeline
]

train_dataloader = dict(
    batch_size=2,
    num_workers=0,
    persistent_workers=False,
    dataset=dict(data_root=data_root, ann_file='kitti_infos_train.pkl', pipeline=train_pipeline),
)
val_dataloader = dict(
    num_workers=0,
    persistent_workers=False,
    dataset=dict(data_root=data_root, ann_file='kitti_infos_val.pkl', pipeline=test_pipeline),
)
test_dataloader = val_dataloader

val_evaluator = dict(ann_file=data_root + 'kitti_infos_val.pkl')
test_evaluator = val_evaluator

max_epochs = 2
train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=max_epochs)
param_scheduler = [
    dict(type='MultiStepLR', begin=0, end=max_epochs, by_epoch=True, milestones=[50], gamma=0.1)
]
default_hooks = dict(
    logger=dict(type='LoggerHook', interval=1),
    checkpoint=dict(type='CheckpointHook', interval=1, max_keep_ckpts=2),
)
log_processor = dict(window_size=1)
