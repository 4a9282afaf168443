# Oracle ablation: the ground depth map from the ground-truth pose and camera height of each
# frame (the infos' ground_pose), not from the pose head. An upper bound for the pose head.
_base_ = ['../mogde_smoke_dla34_gn-all_4xb8-6x_kitti-mono3d.py']
model = dict(gde=dict(pose_source='gt', height_source='gt'))
