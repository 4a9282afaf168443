# M3D-RPN-style + MoGDE WITH camera-pose augmentation: the pose-aug baseline plus GDE + GDF, set
# as in the project's +MoGDE full config (ground depth and fusion at stride 16). Nothing else
# differs from the pose-aug baseline.
_base_ = [
    './m3drpn_dla34_dlaneck-s16_gn-all_1xb2-50ki_kitti-mono3d_pose-aug.py',
    '../../../configs/_base_/models/mogde-s16.py',
]
model = dict(type='MoGDEMono3D', gde=_base_.mogde_gde, fusion=_base_.mogde_fusion)
