#!/usr/bin/env bash
# The README's main command: MoGDE-GUPNet learns the 6 embedded KITTI frames on CPU.
# It converts demo/data/kitti, trains from random weights with `mim train mmdet3d`, tests the
# checkpoint with `mim test mmdet3d` ON THE SAME 6 FRAMES (train = test set: the run shows
# learning, not generalisation), prints the Car AP40 table of the package's CPU-correct KITTI
# metric and draws the demo picture of one frame (demo/mono_det_demo.py). docs/reports/main_command.md
# has the measured time and table.
#
#   bash tools/demo_kitti_mini.sh [CONFIG] [extra mim train args...]
#
# WORK_DIR (default work_dirs/demo_kitti_mini) holds the logs, the checkpoint and the picture;
# FRAME (default 000008) is the frame drawn; OMP_NUM_THREADS defaults to the machine's cores
# (nproc); on a machine shared with other jobs, OMP_NUM_THREADS=1 avoids threads waiting on
# each other.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
CONFIG=${1:-configs/mogde/mogde_kitti-mini-demo.py}
shift || true
WORK_DIR=${WORK_DIR:-work_dirs/demo_kitti_mini}
FRAME=${FRAME:-000008}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-$(nproc)}
DATA=demo/data/kitti

echo "[main command] MoGDE-GUPNet on the 6 embedded frames of $DATA; train = test set:"
echo "[main command] the AP below shows that the model learns its frames, not how it generalises."
python tools/dataset_converters/create_kitti_infos.py --root "$DATA" --out-dir "$DATA"
mim train mmdet3d "$CONFIG" --work-dir "$WORK_DIR" --launcher none "$@"
CKPT=$(cat "$WORK_DIR/last_checkpoint")
mim test mmdet3d "$CONFIG" --checkpoint "$CKPT" --work-dir "$WORK_DIR" --launcher none

# the newest test run's metrics (mmengine's LoggerHook writes <timestamp>/<timestamp>.json)
METRICS=$(ls -t "$WORK_DIR"/*/[0-9]*_[0-9]*.json | head -n 1)
python - "$METRICS" <<'PY'
import json
import sys

from mogde_plugin.analysis.robustness import DIFFICULTIES, car_ap40

with open(sys.argv[1]) as f:
    metrics = json.load(f)
table = car_ap40(metrics)
print(f'\nCar AP40 (IoU 0.7) on the 6 training frames (train = test set), from {sys.argv[1]}:')
print('| Car AP40 | ' + ' | '.join(DIFFICULTIES) + ' |')
print('|---|' + '---|' * len(DIFFICULTIES))
for kind, row in table.items():
    print(f'| {kind} | ' + ' | '.join(f'{v:.2f}' for v in row) + ' |')
PY

OUT="$WORK_DIR/demo_$FRAME.png"
python demo/mono_det_demo.py "$DATA/training/image_2/$FRAME.png" "$CONFIG" "$CKPT" \
    --calib "$DATA/training/calib/$FRAME.txt" --out "$OUT"
echo "[main command] demo picture: $OUT"
