# mmdet3d's own SMOKE (DLA-34 + DLANeck, no MoGDE), shrunk for a CPU run on the embedded
# KITTI frames (demo/data/kitti). Inherits mmdet3d's published config and changes only:
#   - DLANeck without deformable convolution (DCN's CPU kernel is ~10x slower; DESIGN.md §6),
#   - 320x96 input (stride-4 output 80x24) instead of 1280x384,
#   - data on demo/data/kitti, a short schedule, the CPU-correct KITTI metric.
_base_ = ['mmdet3d::smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py']

custom_imports = dict(imports=['mogde_plugin'], allow_failed_imports=False)

data_root = 'demo/data/kitti/'
img_scale = (320, 96)
backend_args = None

model = dict(neck=dict(use_dcn=False))

train_pipeline = [
    dict(type='LoadImageFromFileMono3D', backend_args=backend_args),
    dict(
        type='LoadAnnotations3D',
        with_bbox=True,
        with_label=True,
        with_attr_label=False,
        with_bbox_3d=True,
        with_label_3d=True,
        with_bbox_depth=True),
    dict(type='AffineResize', img_scale=img_scale, down_ratio=4),
    dict(
        type='Pack3DDetInputs',
        keys=[
            'img', 'gt_bboxes', 'gt_bboxes_labels', 'gt_bboxes_3d', 'gt_labels_3d', 'centers_2d',
            'depths'
        ]),
]
test_pipeline = [
    dict(type='LoadImageFromFileMono3D', backend_args=backend_args),
    dict(type='AffineResize', img_scale=img_scale, down_ratio=4),
    dict(type='Pack3DDetInputs', keys=['img']),
]

train_dataloader = dict(
    batch_size=2,
    num_workers=0,
    persistent_workers=False,
    dataset=dict(data_root=data_root, ann_file='kitti_infos_train.pkl', pipeline=train_pipeline))
val_dataloader = dict(
    num_workers=0,
    persistent_workers=False,
    dataset=dict(data_root=data_root, ann_file='kitti_infos_val.pkl', pipeline=test_pipeline))
test_dataloader = val_dataloader

val_evaluator = dict(type='MoGDEKittiMetric', ann_file=data_root + 'kitti_infos_val.pkl')
test_evaluator = val_evaluator

max_epochs = 2
train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=max_epochs)
param_scheduler = [
    dict(type='MultiStepLR', begin=0, end=max_epochs, by_epoch=True, milestones=[50], gamma=0.1)
]
default_hooks = dict(
    logger=dict(type='LoggerHook', interval=1),
    checkpoint=dict(type='CheckpointHook', interval=1, max_keep_ckpts=2))
log_processor = dict(window_size=1)
