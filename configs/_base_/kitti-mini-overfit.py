# Overfit settings ("does it learn?", tools/analysis_tools/overfit_kitti_mini.py), detector-
# independent: a few frames are both the training and the evaluation set, so nothing is
# augmented and the schedule is iteration-based: Adam 1e-3 after a 50-iteration linear warm-up,
# gradient clipping (random init), x0.1 for the last fifth of the run, one checkpoint at the
# end. mogde_plugin.analysis.config_variants.overfit_variant applies these values to a
# detector's kitti-mini config (tools/misc/derive_config.py --variant overfit writes the result
# to a file); the demo config (configs/mogde/mogde_kitti-mini-demo.py) lists this file beside
# its kitti-mini config and takes them by name (prefixed ``overfit_*``: mmengine forbids a key
# in two bases).
overfit_max_iters = 1000
overfit_lr = 1e-3
overfit_sampler = dict(type='InfiniteSampler', shuffle=True)
overfit_ann_file = 'kitti_infos_train.pkl'  # train = evaluation set
overfit_optim_wrapper = dict(
    _delete_=True,
    type='OptimWrapper',
    optimizer=dict(type='Adam', lr=overfit_lr),
    clip_grad=dict(max_norm=35, norm_type=2),
)
overfit_train_cfg = dict(
    _delete_=True,
    type='IterBasedTrainLoop',
    max_iters=overfit_max_iters,
    val_interval=overfit_max_iters,
)
overfit_param_scheduler = [
    dict(type='LinearLR', start_factor=0.1, by_epoch=False, begin=0, end=50),
    dict(
        type='MultiStepLR',
        by_epoch=False,
        begin=0,
        end=overfit_max_iters,
        milestones=[overfit_max_iters * 4 // 5],
        gamma=0.1,
    ),
]
overfit_hooks = dict(
    logger=dict(type='LoggerHook', interval=10),
    checkpoint=dict(
        type='CheckpointHook', interval=overfit_max_iters, by_epoch=False, max_keep_ckpts=1
    ),
)
overfit_log_processor = dict(window_size=10, by_epoch=False)
