# MoGDE (configs/_base_/models/mogde.py) set for a 256-channel stride-16 feature map (DLA-34 +
# DLANeck from level 4, the M3D-RPN-style core): the ground depth at stride 16, the pose head
# and the fusion on 256 channels, the fusion's attention on the stride-16 map itself
# (attn_stride=1: it is already as coarse as SMOKE's attention grid). Listed in place of
# mogde.py, it keeps that file's names, so a +MoGDE config adds the same
#
#     model = dict(type='MoGDEMono3D', gde=_base_.mogde_gde, fusion=_base_.mogde_fusion)
#
# (another channel count overrides ``in_channels`` of both, as the DenseNet-121 config does).
_base_ = ['./mogde.py']
mogde_gde = dict(stride=16, pose_head=dict(in_channels=256))
mogde_fusion = dict(in_channels=256, attn_stride=1)
