# SMOKE + MoGDE overfitting a handful of KITTI frames on CPU (tools/overfit_kitti_mini.py,
# docs/overfit.md): "does it learn?". Inherits the kitti-mini config (320x96 input, no DCN,
# random init, 2 images per batch) and changes only what overfitting needs:
#   - no augmentation: RandomCameraPose, MoGDERandomFlip3D and RandomShiftScale are removed
#     (the training images must be exactly the evaluation images; RandomShiftScale would also
#     switch off the box regression loss of the images it augments, SMOKE's `affine_aug`);
#   - an iteration-based schedule: Adam 1e-3 (SMOKE's is 2.5e-4 at batch 32) after a short
#     linear warm-up, gradient clipping (random init), and x0.1 for the last fifth of the
#     run. At 1e-3 the batch-to-batch noise keeps the boxes ~0.5 m off; the drop settles them
#     within ~100 iterations. Dropping at half the run, or training at 2e-3, ended lower
#     (docs/overfit.md).
# The tool sets data_root / ann_file to the frames it overfits (train = evaluation set) and may
# override the input size, the learning rate and the number of iterations (the LR drop moves
# with it).
_base_ = ['./mogde_smoke_dla34_nodcn_kitti-mini-cpu.py']

max_iters = 1000
lr = 1e-3

_no_aug = ('RandomCameraPose', 'MoGDERandomFlip3D', 'RandomShiftScale')
train_pipeline = [p for p in _base_.train_pipeline if p['type'] not in _no_aug]

train_dataloader = dict(
    batch_size=2,
    sampler=dict(type='InfiniteSampler', shuffle=True),
    dataset=dict(ann_file='kitti_infos_train.pkl', pipeline=train_pipeline),
)
val_dataloader = dict(batch_size=1, dataset=dict(ann_file='kitti_infos_train.pkl'))
test_dataloader = val_dataloader
val_evaluator = dict(ann_file=_base_.data_root + 'kitti_infos_train.pkl')
test_evaluator = val_evaluator

optim_wrapper = dict(
    _delete_=True,
    type='OptimWrapper',
    optimizer=dict(type='Adam', lr=lr),
    clip_grad=dict(max_norm=35, norm_type=2),
)
train_cfg = dict(
    _delete_=True, type='IterBasedTrainLoop', max_iters=max_iters, val_interval=max_iters
)
param_scheduler = [
    dict(type='LinearLR', start_factor=0.1, by_epoch=False, begin=0, end=50),
    dict(
        type='MultiStepLR',
        by_epoch=False,
        begin=0,
        end=max_iters,
        milestones=[max_iters * 4 // 5],
        gamma=0.1,
    ),
]
default_hooks = dict(
    logger=dict(type='LoggerHook', interval=10),
    checkpoint=dict(type='CheckpointHook', interval=max_iters, by_epoch=False, max_keep_ckpts=1),
)
log_processor = dict(window_size=10, by_epoch=False)
