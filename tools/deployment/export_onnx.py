"""Export a MoGDE detector (SMOKE, GUPNet, M3D-RPN or MonoPair core) to ONNX at a fixed input size.

    python tools/deployment/export_onnx.py CONFIG [CHECKPOINT] --out model.onnx
        [--image IMG --calib CALIB] [--verify] [--mmcv-dcn]

Inputs of the graph: ``img`` (1, 3, H, W), normalised as the config's data preprocessor does,
and ``cam2img`` (1, 3, 4), the projection of that input image (the pipeline's input_cam2img).
The example frame (default: the first embedded KITTI frame) fixes H, W. Outputs: the raw head
outputs and the GDE's ground depth and pose; decoding stays in Python
(``mogde_plugin.deployment.predict_from_raw``). --verify runs onnxruntime and prints the
largest absolute difference of each output against PyTorch (the model as built, mmcv's DCN
kernel included).

Deformable convolutions (DLANeck with use_dcn=True, e.g. the full SMOKE configs): by default
every mmcv DCNv2 is exported as MoGDEDCNv2 (mogde_plugin.models.layers.deform_conv), the same
layer and parameters computed with standard ONNX operators, so onnxruntime runs the graph.
--mmcv-dcn keeps mmcv's custom operator (mmcv::MMCVModulatedDeformConv2d) instead, for
runtimes that have mmcv's operators; onnxruntime cannot run that graph (no --verify).

A bad input (a missing or malformed config, checkpoint, image or calib; a config without the
model or the test pipeline; a checkpoint of another model; an image whose size is not the
calib's) stops the export with one ``error:`` line naming it and exit status 2. The graph is
written under a temporary name and moved onto --out when the export has finished.
"""

from __future__ import annotations

import argparse
import sys

import torch

from mogde_plugin.deployment import (
    MoGDEOnnxWrapper,
    export_onnx,
    max_abs_differences,
    run_onnxruntime,
)
from mogde_plugin.utils.command_line import run_command
from mogde_plugin.utils.data_paths import embedded_kitti_root
from mogde_plugin.visualization import build_detector, load_camera, prepare_sample


def main(argv: list[str] | None = None) -> int:
    """Export (and optionally verify) the model."""
    frame = embedded_kitti_root() / 'training'
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config')
    p.add_argument('checkpoint', nargs='?', default=None)
    p.add_argument('--out', required=True, help='.onnx file to write')
    p.add_argument('--image', default=str(frame / 'image_2' / '000008.png'))
    p.add_argument('--calib', default=str(frame / 'calib' / '000008.txt'))
    p.add_argument('--verify', action='store_true', help='compare onnxruntime with PyTorch')
    p.add_argument(
        '--mmcv-dcn',
        action='store_true',
        help="keep mmcv's DCNv2 custom operator (default: standard operators, MoGDEDCNv2)",
    )
    args = p.parse_args(argv)
    if args.verify and args.mmcv_dcn:
        p.error('--verify runs onnxruntime, which has no mmcv DCNv2 operator: drop --mmcv-dcn')
    model = build_detector(args.config, args.checkpoint)
    data = prepare_sample(model, args.image, load_camera(args.calib))
    img = data['inputs']['imgs']
    cam2img = torch.as_tensor(data['data_samples'][0].metainfo['input_cam2img'])[None, :3].float()
    names = export_onnx(model, args.out, img, cam2img, pure_dcn=not args.mmcv_dcn)
    print(f'wrote {args.out}: inputs img {tuple(img.shape)}, cam2img (1, 3, 4); outputs {names}')
    if args.verify:
        with torch.no_grad():
            ref = MoGDEOnnxWrapper(model).eval()(img, cam2img)
        diffs = max_abs_differences(names, run_onnxruntime(args.out, img, cam2img), ref)
        print(
            'largest |onnxruntime - pytorch|: '
            + ', '.join(f'{k} {v:.2e}' for k, v in diffs.items())
        )
    return 0


if __name__ == '__main__':
    sys.exit(run_command(main))
