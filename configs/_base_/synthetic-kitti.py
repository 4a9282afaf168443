# Synthetic-KITTI benchmark settings ("does ground depth help?", docs/synthetic.md,
# tools/analysis_tools/synthetic_benchmark.py), detector-independent: KITTI-layout scenes
# rendered from real KITTI label layouts (mogde_plugin/datasets/synthetic_kitti.py), each frame
# with its own camera pitch / roll, trained from random init on CPU. The rendered frames already
# carry the pose variation (their ground truth pose is exact), so the training pipeline keeps
# the flip and drops the synthetic camera rotation (RandomCameraPose) and RandomShiftScale.
# Iteration-based schedule: Adam 1e-3 after a 50-iteration linear warm-up, gradient clipping
# (random init), x0.1 for the last fifth of the run, one checkpoint at the end. A detector's
# synthetic config lists this file beside its kitti-mini config and takes these values by name
# (prefixed ``synthetic_*``: mmengine forbids a key in two bases). The tool points data_root at
# the generated folders and may override the number of iterations (the LR drop moves with it).
#
# A small backbone, so the comparison fits about an hour on 2 CPU cores (docs/reports/synthetic.md
# has the measured time): ResNet-18 at a
# quarter of its width (32 base channels; 3.8 M parameters with SMOKE's head, against 18.9 M
# with DLA-34) under DLANeck (no DCN), stride-4 output of 32 channels. A detector's synthetic
# config builds it from these values; its +MoGDE twin gives the same width to GDE and GDF.
synthetic_width = 32
synthetic_backbone = dict(
    _delete_=True,
    type='mmdet.ResNet',
    depth=18,
    base_channels=synthetic_width,
    num_stages=4,
    out_indices=(0, 1, 2, 3),
    norm_cfg=dict(type='GN', num_groups=8, requires_grad=True),
    norm_eval=False,
    init_cfg=None,  # random init: no ImageNet download
)
synthetic_neck_channels = [synthetic_width * 2**i for i in range(4)]  # strides 4, 8, 16, 32
synthetic_data_root = 'data/synthetic_kitti/'
synthetic_img_scale = (640, 192)  # network input (frames rendered at 1242x375); stride 4: 160x48
synthetic_augmentations_dropped = ('RandomCameraPose', 'RandomShiftScale')
synthetic_max_iters = 2000
synthetic_lr = 1e-3
synthetic_train_ann_file = 'kitti_infos_train.pkl'
synthetic_val_ann_file = 'kitti_infos_val.pkl'
synthetic_train_loader = dict(
    batch_size=4,
    num_workers=0,
    persistent_workers=False,
    sampler=dict(type='InfiniteSampler', shuffle=True),
)
synthetic_test_loader = dict(batch_size=1, num_workers=0, persistent_workers=False)
synthetic_evaluator = dict(type='MoGDEDistanceKittiMetric')
synthetic_optim_wrapper = dict(
    _delete_=True,
    type='OptimWrapper',
    optimizer=dict(type='Adam', lr=synthetic_lr),
    clip_grad=dict(max_norm=35, norm_type=2),
)
synthetic_train_cfg = dict(
    _delete_=True,
    type='IterBasedTrainLoop',
    max_iters=synthetic_max_iters,
    val_interval=synthetic_max_iters,
)
synthetic_param_scheduler = [
    dict(type='LinearLR', start_factor=0.1, by_epoch=False, begin=0, end=50),
    dict(
        type='MultiStepLR',
        by_epoch=False,
        begin=0,
        end=synthetic_max_iters,
        milestones=[synthetic_max_iters * 4 // 5],
        gamma=0.1,
    ),
]
synthetic_hooks = dict(
    logger=dict(type='LoggerHook', interval=20),
    checkpoint=dict(
        type='CheckpointHook', interval=synthetic_max_iters, by_epoch=False, max_keep_ckpts=1
    ),
    provenance=dict(type='MoGDEProvenanceHook'),  # the commit, in each checkpoint's meta
)
synthetic_log_processor = dict(window_size=20, by_epoch=False)
