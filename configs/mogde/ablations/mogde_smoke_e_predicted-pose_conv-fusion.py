# Paper Table 4 (e): full model but the ground depth is fused by convolutions.
_base_ = ['../mogde_smoke_dla34_gn-all_4xb8-6x_kitti-mono3d.py']
model = dict(fusion=dict(_delete_=True, type='MoGDEConvFusion', in_channels=64))
