# The main command's config with a small backbone: ResNet-18 at a quarter of its width (the
# synthetic benchmark's, configs/_base_/synthetic-kitti.py) under DLANeck without DCN, instead
# of DLA-34, so that the 300 iterations fit the 5-minute aim on slower 2-core machines too.
# Everything else is configs/mogde/mogde_kitti-mini-demo.py: MoGDE-GUPNet trained from random
# weights on the 6 embedded frames and tested ON THE SAME 6 FRAMES (train = test set: it shows
# learning, not generalisation). Measured: docs/reports/main_command.md.
_base_ = ['./mogde_kitti-mini-demo.py', '../_base_/synthetic-kitti.py']

demo_width = _base_.synthetic_width
model = dict(
    backbone=_base_.synthetic_backbone,
    neck=dict(in_channels=_base_.synthetic_neck_channels, start_level=0, end_level=3),
    bbox_head=dict(in_channels=demo_width),
    gde=dict(pose_head=dict(in_channels=demo_width)),
    fusion=dict(in_channels=demo_width),
)
