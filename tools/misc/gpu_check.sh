#!/usr/bin/env bash
# The GPU check, on a CUDA machine (a few minutes on one GPU):
#   - metric: the KITTI evaluation of the embedded frames (demo/data/kitti), on the ground truth
#     and on two noisy copies of it, by the package on CPU, by the package with its rotated IoU
#     on CUDA and by mmdet3d's own kitti_eval (numba CUDA kernel): every AP must agree to 0.01;
#   - speed: each core's baseline and +MoGDE full-KITTI config, inference at 1280 x 384,
#     batch 1, fp32 and fp16 autocast: frames per second and the +MoGDE / baseline time ratio;
#   - training: a short overfit run of +MoGDE SMOKE on the embedded frames through mmengine's
#     Runner: the loss must fall (mean of the first iterations against the last ones).
# Writes docs/reports/gpu_check.json and .md (moved into place at the end) and exits 1 when a
# check fails; without CUDA it prints one line, writes nothing and exits 2.
#
#   bash tools/misc/gpu_check.sh [--quick] [--device cuda:N] [--out FILE.json] [--use-dcn]
#
# --quick: fewer timed rounds and training iterations. --out is relative to the repository
# root. The work is mogde_plugin.analysis.gpu_check (python -m mogde_plugin.analysis.gpu_check).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
exec "${PYTHON:-python}" -m mogde_plugin.analysis.gpu_check "$@"
