# M3D-RPN-style baseline (the first core of the paper's Table 4): 2D-3D region proposals on 36
# anchors with 3D priors and depth-aware convolution (MoGDEM3DRPNHead) on a stride-16 feature map,
# M3D-RPN's recipe otherwise (input height 512, random flip, SGD lr 0.004 poly, batch 2, 50k
# iterations). Backbone: DLA-34 with DLANeck (configs/_base_/models/dla34-dlaneck.py) fusing levels
# 4-5 to stride 16 (256 channels), no DCN, in place of M3D-RPN's dilated DenseNet-121
# (projects/M3DRPN/README.md says why). The pipelines are built from the pose-aware transforms
# (ground pose and intrinsics stay right), without camera-pose augmentation (the _pose-aug twin
# adds it); the +MoGDE twin (mogde-m3drpn_...) inherits this file and changes only the model.
#
# Anchor priors: m3drpn_anchor-priors.json, written by
# tools/dataset_converters/m3drpn_anchor_priors.py from the 7481 KITTI training label files
# (docs/reports/m3drpn_anchor_priors.md; projects/M3DRPN/README.md says how to regenerate it).
# Training samples, ignore regions (Van, visibility, height), losses and the yaw refinement are
# M3D-RPN's (MoGDEM3DRPNHead); its 0.75 output threshold is test_cfg.score_thr.
# Random init: for ImageNet weights set model.backbone.init_cfg to
# dict(type='Pretrained', checkpoint=<local dla34-ba72cf86.pth>) (no download at run time).
_base_ = [
    '../../../configs/_base_/kitti-mono3d-dla34.py',
    './m3drpn_anchor-priors.json',
]

img_scale = (1696, 512)  # KITTI 1242x375 -> 1696x512 (M3D-RPN's test_scale 512)
num_bands = 32

model = dict(
    type='SingleStageMono3DDetector',
    backbone=dict(init_cfg=None),
    neck=dict(start_level=4, use_dcn=False),
    bbox_head=dict(
        type='MoGDEM3DRPNHead',
        num_classes=3,
        in_channels=256,
        feat_channels=512,
        num_bands=num_bands,
        bbox_coder=dict(
            type='MoGDEM3DRPNAnchorCoder', anchors=_base_.m3drpn_anchor_priors, stride=16
        ),
    ),
    train_cfg=dict(
        fg_iou=0.5,
        bg_iou=0.5,
        best_iou=0.35,
        ignore_ioa=0.5,
        box_samples=0.2,
        fg_fraction=0.2,
        min_visibility=0.65,
        min_height=0.0625,
        max_cls_loss=2000.0,
    ),
    test_cfg=dict(
        score_thr=0.75,
        nms_pre=3000,
        nms_thr=0.4,
        max_per_img=40,
        class_agnostic_nms=True,
        refine_yaw=True,
        yaw_candidates=25,
    ),
)

# the fragment's pose-aware pipelines with M3D-RPN's aspect-keeping resize instead of the
# affine one, without SMOKE's shift-scale augmentation and without RandomCameraPose
_resize = dict(type='MoGDEResize3D', scale=img_scale, keep_ratio=True)
train_pipeline = [
    _resize if p['type'] == _base_.ground_pose_resize else p
    for p in _base_.ground_pose_train_pipeline
    if p['type'] not in ('RandomShiftScale', 'RandomCameraPose')
]
# M3D-RPN's ignore regions: the Van objects (label -1) and every object's KITTI occlusion state
# (attr_labels) right after the labels are loaded, packed for the head
_ignore_regions = dict(
    type='MoGDEM3DRPNIgnoreRegions', classes=_base_.class_names, ignore_classes=('Van',)
)
train_pipeline = [
    step
    for p in train_pipeline
    for step in (
        [p, _ignore_regions]
        if p['type'] == 'LoadAnnotations3D'
        else [dict(p, keys=[*p['keys'], 'attr_labels'])]
        if p['type'] == 'MoGDEPack3DDetInputs'
        else [p]
    )
]
test_pipeline = [
    _resize if p['type'] == _base_.ground_pose_resize else p
    for p in _base_.ground_pose_test_pipeline
]
# its augmenting steps (those of ground_pose_augmentations this training pipeline keeps)
augmentations = ('MoGDERandomFlip3D',)

train_dataloader = dict(
    batch_size=2,
    num_workers=2,
    sampler=dict(type='InfiniteSampler', shuffle=True),
    dataset=dict(pipeline=train_pipeline),
)
val_dataloader = dict(dataset=dict(pipeline=test_pipeline))
test_dataloader = val_dataloader

max_iters = 50000
train_cfg = dict(type='IterBasedTrainLoop', max_iters=max_iters, val_interval=10000)
optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='SGD', lr=0.004, momentum=0.9, weight_decay=0.0005),
    clip_grad=dict(max_norm=35, norm_type=2),
)
param_scheduler = [
    dict(type='PolyLR', power=0.9, eta_min=4e-8, by_epoch=False, begin=0, end=max_iters)
]
default_hooks = dict(
    logger=dict(type='LoggerHook', interval=50),
    checkpoint=dict(type='CheckpointHook', interval=10000, by_epoch=False, max_keep_ckpts=2),
)
log_processor = dict(window_size=50, by_epoch=False)
randomness = dict(seed=0)
