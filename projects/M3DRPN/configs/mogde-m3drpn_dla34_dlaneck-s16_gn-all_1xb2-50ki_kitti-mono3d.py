# M3D-RPN-style core + MoGDE (paper Table 4, M3D-RPN row): the baseline with the ground depth
# estimator (GDE, ground depth map at stride 16, the pose head unchanged) and the ground-aware
# transformer fusion (GDF) on the 256-channel stride-16 neck output; the attention runs on the
# stride-16 map itself (attn_stride=1: it is already as coarse as SMOKE's attention grid).
# Nothing else differs from the baseline.
_base_ = [
    './m3drpn_dla34_dlaneck-s16_gn-all_1xb2-50ki_kitti-mono3d.py',
    '../../../configs/_base_/models/mogde-s16.py',
]
model = dict(type='MoGDEMono3D', gde=_base_.mogde_gde, fusion=_base_.mogde_fusion)
