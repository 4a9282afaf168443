# Paper Table 4 (d): ground depth from a constant (nominal) pose, ground-aware transformer fusion.
_base_ = ['../mogde_smoke_dla34_gn-all_4xb8-6x_kitti-mono3d.py']
model = dict(gde=dict(pose_source='nominal', pose_head=None))
