# The README's main command (tools/demo_kitti_mini.sh): MoGDE-GUPNet trained from random weights
# on the 6 embedded KITTI frames (demo/data/kitti) on CPU, then tested ON THE SAME 6 FRAMES.
# Train = test set on purpose: the run shows that the model learns its frames (memorises them)
# within a few minutes on 2 cores; its AP says nothing about generalisation. The overfit run of
# the GUPNet MoGDE kitti-mini config (mogde_plugin.analysis.config_variants.overfit_variant
# with the settings of configs/_base_/kitti-mini-overfit.py: no augmentation, Adam 1e-3 after a
# linear warm-up, iteration-based, batch 2, 320x96), written out here because a config file
# cannot call the package, with a schedule short enough for the 5-minute budget: 300
# iterations, a 30-iteration warm-up, lr x0.1 from 240 (measured: docs/reports/main_command.md).
# No validation during training: the script's `mim test` scores the same frames once, at the
# end.
_base_ = [
    '../../projects/GUPNet/configs/mogde-gupnet_dla34_dlaneck-nodcn_bn_1xb2-2e_kitti-mini-cpu.py',
    '../_base_/kitti-mini-overfit.py',
]

demo_max_iters = 300
demo_lr = 1e-3
demo_warmup_iters = 30

train_pipeline = [
    p for p in _base_.train_pipeline if p['type'] not in _base_.ground_pose_augmentations
]
train_dataloader = dict(
    sampler=_base_.overfit_sampler,
    dataset=dict(ann_file=_base_.overfit_ann_file, pipeline=train_pipeline),
)
test_dataloader = dict(batch_size=1, dataset=dict(ann_file=_base_.overfit_ann_file))
test_evaluator = dict(ann_file=_base_.data_root + _base_.overfit_ann_file)

# torch's fused Adam: the same update in one kernel per step (the plain loop over the
# parameters took 12 % of an iteration at 320x96, the fused one 4 %: docs/main_command.md)
optim_wrapper = dict(
    _base_.overfit_optim_wrapper, optimizer=dict(type='Adam', lr=demo_lr, fused=True)
)
train_cfg = dict(_base_.overfit_train_cfg, max_iters=demo_max_iters, val_interval=demo_max_iters)
param_scheduler = [  # the overfit warm-up and LR drop, shortened
    dict(_base_.overfit_param_scheduler[0], end=demo_warmup_iters),
    dict(
        _base_.overfit_param_scheduler[1],
        end=demo_max_iters,
        milestones=[demo_max_iters * 4 // 5],
    ),
]
default_hooks = dict(
    logger=dict(_base_.overfit_hooks['logger'], interval=20),
    checkpoint=dict(_base_.overfit_hooks['checkpoint'], interval=demo_max_iters),
)
log_processor = _base_.overfit_log_processor
# AP ranks detections by score, so the evaluation keeps every peak above 0.05 (the full
# config's 0.2 drops the not-yet-confident cars of so short a run); the demo picture draws
# only boxes above its own --score-thr (0.3).
model = dict(test_cfg=dict(score_thr=0.05))
val_cfg = None
val_dataloader = None
val_evaluator = None
