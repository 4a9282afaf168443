# The SMOKE baseline on the synthetic-KITTI benchmark (docs/synthetic.md): its kitti-mini CPU
# config (DLANeck without DCN, random init) with the detector-independent settings of
# configs/_base_/synthetic-kitti.py: a quarter-width ResNet-18 under DLANeck (32-channel stride-4
# features), 640x192 input, batch 4, flip only (the rendered frames carry the pose variation),
# 2000 iterations, distance-binned KITTI metric. The +MoGDE twin inherits this file and adds
# only the MoGDE parts.
_base_ = [
    './smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py',
    '../../../configs/_base_/synthetic-kitti.py',
]
data_root = _base_.synthetic_data_root

model = dict(
    backbone=_base_.synthetic_backbone,
    neck=dict(in_channels=_base_.synthetic_neck_channels, start_level=0, end_level=3),
    bbox_head=dict(in_channels=_base_.synthetic_width, feat_channels=_base_.synthetic_width),
)

train_pipeline = [
    dict(p, img_scale=_base_.synthetic_img_scale) if p['type'] == 'MoGDEAffineResize' else p
    for p in _base_.train_pipeline
    if p['type'] not in _base_.synthetic_augmentations_dropped
]
test_pipeline = [
    dict(p, img_scale=_base_.synthetic_img_scale) if p['type'] == 'MoGDEAffineResize' else p
    for p in _base_.test_pipeline
]
train_dataloader = dict(
    **_base_.synthetic_train_loader,
    dataset=dict(
        data_root=data_root, ann_file=_base_.synthetic_train_ann_file, pipeline=train_pipeline
    ),
)
val_dataloader = dict(
    **_base_.synthetic_test_loader,
    dataset=dict(
        data_root=data_root, ann_file=_base_.synthetic_val_ann_file, pipeline=test_pipeline
    ),
)
test_dataloader = val_dataloader
val_evaluator = dict(
    **_base_.synthetic_evaluator, ann_file=data_root + _base_.synthetic_val_ann_file
)
test_evaluator = val_evaluator

optim_wrapper = _base_.synthetic_optim_wrapper
train_cfg = _base_.synthetic_train_cfg
param_scheduler = _base_.synthetic_param_scheduler
default_hooks = _base_.synthetic_hooks
log_processor = _base_.synthetic_log_processor
