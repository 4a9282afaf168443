# mmdet3d's published SMOKE, unchanged but for the CPU-correct KITTI metric: the baseline of
# the SMOKE + MoGDE comparison (../mogde/mogde_smoke_dla34_gn-all_4xb8-6x_kitti-mono3d.py).
_base_ = ['mmdet3d::smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py']

custom_imports = dict(imports=['mogde_plugin'], allow_failed_imports=False)

val_evaluator = dict(type='MoGDEKittiMetric')
test_evaluator = val_evaluator
