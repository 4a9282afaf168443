# M3D-RPN's own recipe on this core: the dilated DenseNet-121 (MoGDEDenseNet121: torchvision's
# layout, last dense block dilated, one stride-16 1024-channel map, no neck) and M3D-RPN's two
# training stages in one run (MoGDEM3DRPNTwoStageHook): 50k iterations of the warm-up model
# (global tower only), then 50k of the depth-aware model started from it (banded kernels = the
# global ones), each stage with its own SGD 0.004 poly schedule (M3D-RPN's
# kitti_3d_multi_warmup.py and kitti_3d_multi_main.py). Everything else is the DLA-34 full
# config's (m3drpn_dla34_dlaneck-s16_gn-all_1xb2-50ki_kitti-mono3d.py): data, pipelines,
# anchors, head settings, evaluation. The +MoGDE twin (mogde-<this name>) changes only the model.
#
# ImageNet weights (M3D-RPN's): torchvision's densenet121-a639ec97.pth, a local file; set
# densenet_checkpoint to its path (nothing is downloaded at run time).
_base_ = ['./m3drpn_dla34_dlaneck-s16_gn-all_1xb2-50ki_kitti-mono3d.py']

densenet_checkpoint = 'checkpoints/densenet121-a639ec97.pth'
warmup_iters = 50000
max_iters = 2 * warmup_iters

model = dict(
    backbone=dict(
        _delete_=True,
        type='MoGDEDenseNet121',
        dilate_last_block=True,
        out_indices=(3,),
        init_cfg=dict(type='Pretrained', checkpoint=densenet_checkpoint),
    ),
    neck=None,
    bbox_head=dict(in_channels=1024),
)
train_cfg = dict(max_iters=max_iters)
param_scheduler = [
    dict(type='PolyLR', power=0.9, eta_min=4e-8, by_epoch=False, begin=0, end=warmup_iters),
    dict(type='PolyLR', power=0.9, eta_min=4e-8, by_epoch=False, begin=warmup_iters, end=max_iters),
]
custom_hooks = [dict(type='MoGDEM3DRPNTwoStageHook', warmup_iters=warmup_iters)]
# the warm-up leaves the depth-aware tower without gradients
model_wrapper_cfg = dict(type='MMDistributedDataParallel', find_unused_parameters=True)
