# SMOKE + MoGDE on the synthetic-KITTI benchmark: the synthetic baseline plus GDE + GDF, both at
# the baseline's feature width (32 channels at stride 4).
_base_ = [
    './smoke_r18-w32_dlaneck-nodcn_gn-all_1xb4-2000i_synthetic-kitti.py',
    '../../../configs/_base_/models/mogde.py',
]
model = dict(
    type='MoGDEMono3D',
    gde=dict(
        _base_.mogde_gde,
        pose_head=dict(_base_.mogde_gde.pose_head, in_channels=_base_.synthetic_width),
    ),
    fusion=dict(_base_.mogde_fusion, in_channels=_base_.synthetic_width),
)
