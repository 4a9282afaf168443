# SMOKE + MoGDE: mmdet3d's published SMOKE (DLA-34 + DLANeck with DCN, 1280x384, 72 epochs)
# with the ground depth estimator (GDE: camera pose head + virtual-scene ground depth) and the
# ground-aware transformer fusion (GDF) on the stride-4 neck output. Everything else is
# inherited from mmdet3d's own config; only the model type, the two modules and the
# pose-aware transforms (same arguments as the stock ones) are added.
_base_ = ['mmdet3d::smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py']

custom_imports = dict(imports=['mogde_plugin'], allow_failed_imports=False)

backend_args = None
img_scale = (1280, 384)

model = dict(
    type='MoGDEMono3D',
    gde=dict(
        type='MoGDEGroundDepthEstimator',
        pose_head=dict(type='MoGDECameraPoseHead', in_channels=64),
        stride=4,
        pose_source='predicted',  # 'gt' (oracle ablation) or 'nominal' (fixed pose)
    ),
    fusion=dict(type='MoGDEGroundAwareFusion', in_channels=64),
)

train_pipeline = [
    dict(type='LoadImageFromFileMono3D', backend_args=backend_args),
    dict(
        type='LoadAnnotations3D',
        with_bbox=True,
        with_label=True,
        with_attr_label=False,
        with_bbox_3d=True,
        with_label_3d=True,
        with_bbox_depth=True,
    ),
    dict(type='LoadGroundPose'),
    dict(type='MoGDERandomFlip3D', flip_ratio_bev_horizontal=0.5),
    # KITTI's own pose varies only about +-2 degrees: synthetic perturbations train the pose head
    dict(type='RandomCameraPose', pitch=1.0, roll=1.0, prob=0.5),
    dict(type='RandomShiftScale', shift_scale=(0.2, 0.4), aug_prob=0.3),
    dict(type='MoGDEAffineResize', img_scale=img_scale, down_ratio=4),
    dict(
        type='MoGDEPack3DDetInputs',
        keys=[
            'img',
            'gt_bboxes',
            'gt_bboxes_labels',
            'gt_bboxes_3d',
            'gt_labels_3d',
            'centers_2d',
            'depths',
        ],
    ),
]
test_pipeline = [
    dict(type='LoadImageFromFileMono3D', backend_args=backend_args),
    dict(type='LoadGroundPose'),
    dict(type='MoGDEAffineResize', img_scale=img_scale, down_ratio=4),
    dict(type='MoGDEPack3DDetInputs', keys=['img']),
]

train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
val_dataloader = dict(dataset=dict(pipeline=test_pipeline))
test_dataloader = val_dataloader

val_evaluator = dict(type='MoGDEKittiMetric')
test_evaluator = val_evaluator
