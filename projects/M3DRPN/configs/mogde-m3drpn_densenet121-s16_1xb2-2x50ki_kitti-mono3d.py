# M3D-RPN's recipe (dilated DenseNet-121, two training stages) + MoGDE (paper Table 4, M3D-RPN
# row): the baseline with the ground depth estimator (GDE: ground depth map at stride 16, the
# pose head on the 1024-channel map) and the ground-aware transformer fusion (GDF) on that map,
# its attention on the stride-16 map itself (attn_stride=1). Nothing else differs.
_base_ = [
    './m3drpn_densenet121-s16_1xb2-2x50ki_kitti-mono3d.py',
    '../../../configs/_base_/models/mogde-s16.py',
]
model = dict(
    type='MoGDEMono3D',
    gde=dict(_base_.mogde_gde, pose_head=dict(_base_.mogde_gde.pose_head, in_channels=1024)),
    fusion=dict(_base_.mogde_fusion, in_channels=1024),
)
