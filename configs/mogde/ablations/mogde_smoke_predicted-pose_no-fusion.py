# GDE only: the pose head is trained (pose loss) but the head sees the plain features. Shows
# what the fusion, not the auxiliary pose task, contributes.
_base_ = ['../mogde_smoke_dla34_gn-all_4xb8-6x_kitti-mono3d.py']
model = dict(fusion=None)
