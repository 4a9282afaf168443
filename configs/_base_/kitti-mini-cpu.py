# CPU settings for a few-frame run on the embedded KITTI frames (demo/data/kitti): a few
# minutes on 2 cores, random init (no ImageNet download on a machine without internet). A
# detector's kitti-mini config lists this file beside its full config and takes the values by
# name (prefixed ``kitti_mini_*``: mmengine forbids a key in two bases).
kitti_mini_data_root = 'demo/data/kitti/'
kitti_mini_img_scale = (320, 96)  # stride-4 output 80x24 (1280x384 / 4)
kitti_mini_loader = dict(batch_size=2, num_workers=0, persistent_workers=False)
kitti_mini_max_epochs = 2
kitti_mini_train_cfg = dict(
    type='EpochBasedTrainLoop', max_epochs=kitti_mini_max_epochs, val_interval=kitti_mini_max_epochs
)
kitti_mini_param_scheduler = [
    dict(type='MultiStepLR', begin=0, end=kitti_mini_max_epochs, by_epoch=True, milestones=[50])
]
kitti_mini_hooks = dict(
    logger=dict(type='LoggerHook', interval=1),
    checkpoint=dict(type='CheckpointHook', interval=1, max_keep_ckpts=2),
    provenance=dict(type='MoGDEProvenanceHook'),  # the commit, in each checkpoint's meta
)
kitti_mini_log_processor = dict(window_size=1)
kitti_mini_env_cfg = dict(dist_cfg=dict(backend='gloo'))  # torch.distributed on CPU
