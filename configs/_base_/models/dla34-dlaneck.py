# DLA-34 + DLANeck at stride 4, as mmdet3d's SMOKE builds it: the image normalisation (ImageNet
# mean / std, RGB, padded to a multiple of 32), DLA-34 from ImageNet weights, DLANeck fusing
# levels 2-5 to a 64-channel stride-4 map, GroupNorm (32 groups) throughout, DCN in the neck
# (DLANeck's default). A core's full config lists this file beside its other bases and adds its
# detector type and head (nothing else of its own defines ``model``), and changes here what its
# name says: ``bn`` (``norm_cfg=dict(_delete_=True, type='BN')``), ``nodcn``
# (``neck=dict(use_dcn=False)``), ``s16`` (``neck=dict(start_level=4)``).
model = dict(
    data_preprocessor=dict(
        type='Det3DDataPreprocessor',
        mean=[123.675, 116.28, 103.53],
        std=[58.395, 57.12, 57.375],
        bgr_to_rgb=True,
        pad_size_divisor=32,
    ),
    backbone=dict(
        type='DLANet',
        depth=34,
        in_channels=3,
        norm_cfg=dict(type='GN', num_groups=32),
        init_cfg=dict(
            type='Pretrained', checkpoint='http://dl.yf.io/dla/models/imagenet/dla34-ba72cf86.pth'
        ),
    ),
    neck=dict(
        type='DLANeck',
        in_channels=[16, 32, 64, 128, 256, 512],
        start_level=2,
        end_level=5,
        norm_cfg=dict(type='GN', num_groups=32),
    ),
)
