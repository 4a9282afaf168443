# The SMOKE baseline shrunk for a CPU run on the embedded KITTI frames (demo/data/kitti):
# DLANeck without deformable convolution (DCN's CPU kernel is ~10x slower, docs/stack.md), 320x96
# input, random init, batch 2, 2 epochs (configs/_base_/kitti-mini-cpu.py). Same pipelines as
# the full config otherwise; the +MoGDE twin inherits this file.
_base_ = [
    './smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py',
    '../../../configs/_base_/kitti-mini-cpu.py',
]
data_root = _base_.kitti_mini_data_root

model = dict(backbone=dict(init_cfg=None), neck=dict(use_dcn=False))

train_pipeline = [
    dict(p, img_scale=_base_.kitti_mini_img_scale) if p['type'] == 'MoGDEAffineResize' else p
    for p in _base_.train_pipeline
]
test_pipeline = [
    dict(p, img_scale=_base_.kitti_mini_img_scale) if p['type'] == 'MoGDEAffineResize' else p
    for p in _base_.test_pipeline
]
train_dataloader = dict(
    **_base_.kitti_mini_loader,
    dataset=dict(data_root=data_root, ann_file='kitti_infos_train.pkl', pipeline=train_pipeline),
)
val_dataloader = dict(
    **_base_.kitti_mini_loader,
    dataset=dict(data_root=data_root, ann_file='kitti_infos_val.pkl', pipeline=test_pipeline),
)
test_dataloader = val_dataloader
val_evaluator = dict(ann_file=data_root + 'kitti_infos_val.pkl')
test_evaluator = val_evaluator

train_cfg = _base_.kitti_mini_train_cfg
param_scheduler = _base_.kitti_mini_param_scheduler
default_hooks = _base_.kitti_mini_hooks
log_processor = _base_.kitti_mini_log_processor
env_cfg = _base_.kitti_mini_env_cfg
