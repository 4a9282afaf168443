# GUPNet + MoGDE WITH camera-pose augmentation: the pose-aug baseline plus GDE + GDF, set as in
# the project's +MoGDE full config. Nothing else differs from the pose-aug baseline.
_base_ = [
    './gupnet_dla34_dlaneck-nodcn_bn_4xb8-140e_kitti-mono3d_pose-aug.py',
    '../../../configs/_base_/models/mogde.py',
]
model = dict(type='MoGDEMono3D', gde=_base_.mogde_gde, fusion=_base_.mogde_fusion)
