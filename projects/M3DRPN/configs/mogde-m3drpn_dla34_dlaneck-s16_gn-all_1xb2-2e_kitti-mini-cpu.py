# M3D-RPN-style core + MoGDE on the embedded KITTI frames on CPU: the kitti-mini baseline
# plus GDE + GDF (as in mogde-m3drpn_dla34_dlaneck-s16_gn-all_1xb2-50ki_kitti-mono3d.py).
_base_ = [
    './m3drpn_dla34_dlaneck-s16_gn-all_1xb2-2e_kitti-mini-cpu.py',
    '../../../configs/_base_/models/mogde-s16.py',
]
model = dict(type='MoGDEMono3D', gde=_base_.mogde_gde, fusion=_base_.mogde_fusion)
