# Pose-aware KITTI monocular pipelines (detector-independent fragment).
#
# The same steps as mmdet3d's SMOKE pipelines (flip, shift-scale, affine resize to 1280x384 with
# an output stride of 4), done by the package's pose-aware transforms, which keep the frame's
# ground pose and the network's intrinsics right through every augmentation, plus
# RandomCameraPose: KITTI's own pose varies only about +-2 degrees, so synthetic camera rotations
# teach the pose head. A baseline and its +MoGDE twin both use these lists, so that a comparison
# measures the method and nothing else.
#
# The names are prefixed (``ground_pose_*``) so this file can be listed beside a detector's
# own base config (mmengine forbids a key in two bases); a config picks them up with
# ``train_pipeline = _base_.ground_pose_train_pipeline``.
ground_pose_camera_pose = dict(type='RandomCameraPose', pitch=1.0, roll=1.0, prob=0.5)
ground_pose_train_pipeline = [
    dict(type='LoadImageFromFileMono3D', backend_args=None),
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
    ground_pose_camera_pose,
    dict(type='RandomShiftScale', shift_scale=(0.2, 0.4), aug_prob=0.3),
    dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4),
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
ground_pose_test_pipeline = [
    dict(type='LoadImageFromFileMono3D', backend_args=None),
    dict(type='LoadGroundPose'),
    dict(type='MoGDEAffineResize', img_scale=(1280, 384), down_ratio=4),
    dict(type='MoGDEPack3DDetInputs', keys=['img']),
]
# The steps camera-pose augmentation adds, keyed by the step type they follow: a baseline's
# training pipeline (one without RandomCameraPose) becomes its ``_pose-aug`` twin's with
# ``[q for p in train_pipeline for q in (p, *ground_pose_aug_after.get(p['type'], []))]``.
ground_pose_aug_after = dict(MoGDERandomFlip3D=[ground_pose_camera_pose])
# The pose-perturbing and augmenting steps, for configs that switch augmentation off
# (overfit runs) or rescale the input (CPU variants).
ground_pose_augmentations = ('MoGDERandomFlip3D', 'RandomCameraPose', 'RandomShiftScale')
ground_pose_resize = 'MoGDEAffineResize'
# the KITTI metric that is right on CPU and equals the official devkit
ground_pose_evaluator = dict(type='MoGDEKittiMetric')
