# Pose-robustness evaluation (paper Table 5, "large"): SMOKE + MoGDE tested on images whose
# camera pitch and roll are perturbed by N(0, 3^2) degrees each (RandomCameraPose, seeded: the
# same draw per image file for every model and run). MoGDEKittiMetric maps the predictions
# back to the original camera frame of the ground truth (docs/robustness.md).
_base_ = ['../mogde_smoke_dla34_gn-all_4xb8-6x_kitti-mono3d.py']

_sigma = 3.0  # degrees
test_pipeline = [
    q
    for p in _base_.test_pipeline
    for q in (
        [p, dict(type='RandomCameraPose', pitch=_sigma, roll=_sigma, dist='normal', seed=0)]
        if p['type'] == 'LoadGroundPose'
        else [p]
    )
]
test_dataloader = dict(dataset=dict(pipeline=test_pipeline))
test_evaluator = dict(type='MoGDEKittiMetric', undo_camera_perturbation=True)
