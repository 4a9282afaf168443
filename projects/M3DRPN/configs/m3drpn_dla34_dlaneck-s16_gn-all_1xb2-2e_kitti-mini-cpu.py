# The M3D-RPN-style baseline shrunk for a CPU run on the embedded KITTI frames (demo/data/kitti):
# 640x192 input (a 40x12 stride-16 map), 4 row bands instead of 32 (3 rows each), random init,
# batch 2, 2 epochs (configs/_base_/kitti-mini-cpu.py). Same pipelines as the full config
# otherwise; the +MoGDE twin inherits this file.
_base_ = [
    './m3drpn_dla34_dlaneck-s16_gn-all_1xb2-50ki_kitti-mono3d.py',
    '../../../configs/_base_/kitti-mini-cpu.py',
]
data_root = _base_.kitti_mini_data_root
img_scale = (640, 192)

model = dict(backbone=dict(init_cfg=None), bbox_head=dict(num_bands=4))

train_pipeline = [
    dict(p, scale=img_scale) if p['type'] == 'MoGDEResize3D' else p for p in _base_.train_pipeline
]
test_pipeline = [
    dict(p, scale=img_scale) if p['type'] == 'MoGDEResize3D' else p for p in _base_.test_pipeline
]
train_dataloader = dict(
    **_base_.kitti_mini_loader,
    sampler=dict(_delete_=True, type='DefaultSampler', shuffle=True),
    dataset=dict(data_root=data_root, ann_file='kitti_infos_train.pkl', pipeline=train_pipeline),
)
val_dataloader = dict(
    **_base_.kitti_mini_loader,
    dataset=dict(data_root=data_root, ann_file='kitti_infos_val.pkl', pipeline=test_pipeline),
)
test_dataloader = val_dataloader
val_evaluator = dict(ann_file=data_root + 'kitti_infos_val.pkl')
test_evaluator = val_evaluator

train_cfg = dict(_delete_=True, **_base_.kitti_mini_train_cfg)
param_scheduler = _base_.kitti_mini_param_scheduler
default_hooks = dict(
    logger=_base_.kitti_mini_hooks['logger'],
    checkpoint=dict(_base_.kitti_mini_hooks['checkpoint'], by_epoch=True),
    provenance=_base_.kitti_mini_hooks['provenance'],
)
log_processor = dict(_base_.kitti_mini_log_processor, by_epoch=True)
env_cfg = _base_.kitti_mini_env_cfg
