# Pose-robustness evaluation (paper Table 5, docs/robustness.md): the SMOKE baseline with no
# perturbation (sigma = 0), the parent of the ..._pose-{tiny,medium,large}.py baseline configs.
#
# mmdet3d's stock SMOKE test pipeline keeps no camera bookkeeping, which RandomCameraPose (the
# K of the image it warps) and MoGDEKittiMetric (the cam_rotation it undoes) need. So the test
# pipeline gets LoadGroundPose after the image loading (it starts the bookkeeping and loads the
# frame's ground pose, with which RandomCameraPose composes its deltas exactly as for SMOKE +
# MoGDE, so both models see the same perturbed images) and the MoGDE variants of AffineResize
# and Pack3DDetInputs (same arguments and the same pixels and SMOKE inputs; they also update
# and pack the camera entries). SMOKE reads none of the added keys: its predictions are those
# of ../../smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py.
_base_ = ['../../smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py']

_mogde_variant = dict(AffineResize='MoGDEAffineResize', Pack3DDetInputs='MoGDEPack3DDetInputs')
test_pipeline = [
    q
    for p in _base_.test_pipeline
    for q in (
        [dict(p, type=_mogde_variant.get(p['type'], p['type']))]
        + ([dict(type='LoadGroundPose')] if p['type'] == 'LoadImageFromFileMono3D' else [])
    )
]
test_dataloader = dict(dataset=dict(pipeline=test_pipeline))
test_evaluator = dict(type='MoGDEKittiMetric', undo_camera_perturbation=True)
