"""Compare the converter's ground planes with KITTI's third-party ``planes/`` files.

On every frame of ROOT/training that has both ``velodyne/`` and ``planes/`` files, three planes
(rectified camera frame) are compared pairwise:

* ``lidar``: the converter's RANSAC plane on the LiDAR ground candidates
  (``fit_lidar_ground`` with the default ``LidarGroundConfig``);
* ``objects``: the converter's least-squares plane through the bottom centres of the frame's
  labelled objects (``fit_objects_ground``; needs >= 3 objects spread over a plane);
* ``planes``: the ``planes/NNNNNN.txt`` file (derived from LiDAR by a third party: AVOD's
  "in-house" estimate; NOT ground truth).

For each pair: the angle between the normals (degrees) and the camera-height difference
(first minus second, cm). The summary gives the median angle and the median |height
difference| over the frames where both planes exist.

Usage::

    python tools/analysis/compare_ground_planes.py --root /work/shared/kitti_mini [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from mogde_plugin.datasets.kitti_converter import (  # noqa: E402
    fit_lidar_ground,
    fit_objects_ground,
)
from mogde_plugin.datasets.kitti_io import (  # noqa: E402
    read_calib_file,
    read_label_file,
    read_plane_file,
    read_velodyne,
)
from mogde_plugin.geometry.plane import DegeneratePlaneError, normalize_plane  # noqa: E402

PAIRS = (('lidar', 'planes'), ('objects', 'planes'), ('objects', 'lidar'))


def normal_angle_deg(p: np.ndarray, q: np.ndarray) -> float:
    """Angle between the normals of two planes (either sign), degrees."""
    u = p[:3] / np.linalg.norm(p[:3])
    v = q[:3] / np.linalg.norm(q[:3])
    return math.degrees(math.acos(min(1.0, abs(float(u @ v)))))


def compare_frame(train_dir: Path, frame: str) -> Dict[str, Any]:
    """Planes of one frame and their pairwise differences."""
    calib = read_calib_file(train_dir / 'calib' / f'{frame}.txt')
    planes: Dict[str, Optional[np.ndarray]] = {}
    planes['lidar'] = fit_lidar_ground(
        read_velodyne(train_dir / 'velodyne' / f'{frame}.bin'), calib
    ).plane
    objects = read_label_file(train_dir / 'label_2' / f'{frame}.txt')
    try:
        planes['objects'] = fit_objects_ground(objects)
    except DegeneratePlaneError:
        planes['objects'] = None
    planes['planes'] = normalize_plane(read_plane_file(train_dir / 'planes' / f'{frame}.txt'))
    row: Dict[str, Any] = dict(
        frame=frame,
        n_objects=sum(o['type'] != 'DontCare' for o in objects),
        planes={k: None if v is None else [float(x) for x in v] for k, v in planes.items()},
    )
    for a, b in PAIRS:
        pa, pb = planes[a], planes[b]
        key = f'{a}_vs_{b}'
        if pa is None or pb is None:
            row[key] = None
        else:
            row[key] = dict(
                angle_deg=normal_angle_deg(pa, pb), dheight_cm=100.0 * float(pa[3] - pb[3])
            )
    return row


def summarise(rows: List[Dict[str, Any]]) -> Dict[str, Any]:
    """Medians of each pair over the frames where both planes exist."""
    out = {}
    for a, b in PAIRS:
        key = f'{a}_vs_{b}'
        vals = [r[key] for r in rows if r[key] is not None]
        out[key] = dict(
            frames=len(vals),
            median_angle_deg=float(np.median([v['angle_deg'] for v in vals])) if vals else None,
            median_abs_dheight_cm=(
                float(np.median([abs(v['dheight_cm']) for v in vals])) if vals else None
            ),
        )
    return out


def _fmt(v: Optional[Dict[str, float]]) -> str:
    if v is None:
        return '    -    |    -   '
    return f'{v["angle_deg"]:7.2f}  | {v["dheight_cm"]:+6.1f} '


def main(argv: Optional[List[str]] = None) -> int:
    """Print the per-frame table and the medians (or JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--root', required=True, help='KITTI root with training/')
    parser.add_argument('--json', action='store_true', help='print JSON instead of a table')
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    train_dir = Path(args.root) / 'training'
    frames = sorted(
        p.stem
        for p in (train_dir / 'velodyne').glob('*.bin')
        if (train_dir / 'planes' / f'{p.stem}.txt').is_file()
    )
    if not frames:
        print(f'error: no frame under {train_dir} has both velodyne/ and planes/', file=sys.stderr)
        return 1
    rows = [compare_frame(train_dir, f) for f in frames]
    summary = summarise(rows)
    if args.json:
        print(json.dumps(dict(frames=rows, summary=summary), indent=2))
        return 0
    head = ' | '.join(f'{a} vs {b}: deg | dh cm' for a, b in PAIRS)
    print(f'| frame  | objects | {head} |')
    print('|---|---|' + '---|---|' * len(PAIRS))
    for r in rows:
        cells = ' | '.join(_fmt(r[f'{a}_vs_{b}']) for a, b in PAIRS)
        print(f'| {r["frame"]} | {r["n_objects"]:7d} | {cells} |')
    cells = []
    for a, b in PAIRS:
        s = summary[f'{a}_vs_{b}']
        if s['frames']:
            cells.append(f'{s["median_angle_deg"]:7.2f}  | {s["median_abs_dheight_cm"]:6.1f} ')
        else:
            cells.append('    -    |    -   ')
    print(f'| median (abs dh) | | {" | ".join(cells)} |')
    counts = ', '.join(f'{a} vs {b}: {summary[f"{a}_vs_{b}"]["frames"]}' for a, b in PAIRS)
    print(f'frames per pair: {counts}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
