"""Ground-depth prior against the depth of LiDAR ground points (KITTI frames with velodyne).

For every frame of ROOT/training with a ``velodyne/`` scan:

1. Ground points: the scan is moved to the rectified camera frame and a RANSAC plane is fitted
   to the converter's ground candidate region (``LidarGroundConfig``) extended to
   ``--max-depth`` (80 m) so that every depth bin has points; its inliers (within 0.1 m) are the
   ground points. They are projected with ``K`` (the 3x3 part of P2) and kept where the pixel
   lies inside image 2 (``0 <= u <= W - 1``, ``0 <= v <= H - 1``). Their true depth is ``z``.
2. At each such pixel the ground depth ``ground_depth_at(K, n, EL, uv)`` of a ground pose is
   compared with ``z``: relative error ``|z_hat - z| / z``, median per depth bin (bins by true
   depth), pooled over frames. A ray that misses the plane (``z_hat = inf``) counts as an
   infinite error.

Poses (columns):

* ``nominal``: pitch = roll = 0, EL = 1.65 m.
* ``lidar``: the per-frame plane the converter stores (``fit_lidar_ground``, candidates up to
  40 m). IN-SAMPLE: it is fitted to (nearly) the same LiDAR points it is scored on, so it shows
  how far a single plane is from the LiDAR ground, not how well a pose can be predicted.
* ``objects``: the pose the converter stores when there is no LiDAR: the least-squares plane of
  the frame's labelled objects where there are >= 3 spread over a plane, else nominal.
  OUT-OF-SAMPLE with respect to the LiDAR.
* ``planes``: the third-party ``planes/`` file where present (also LiDAR-derived, by another
  method), else nominal.

Bias to keep in mind: ground points are those within 0.1 m of ONE plane, so non-planar ground
(crests, dips far away) is left out; every column's far-range error is understated alike.

Projecting with K from the rectified frame (not with the full P2, whose last column is camera 2's
6 cm offset) makes the result depend only on the planes; with P2 the pixels move by about
``f * 0.06 / z`` px, which would add an error that no ground pose could remove.

Usage::

    python tools/analysis/lidar_ground_depth.py --root /work/shared/kitti_mini [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from mogde_plugin.datasets.kitti_converter import (  # noqa: E402
    NOMINAL_HEIGHT,
    LidarGroundConfig,
    fit_lidar_ground,
    fit_objects_ground,
)
from mogde_plugin.datasets.kitti_io import (  # noqa: E402
    read_calib_file,
    read_image_size,
    read_label_file,
    read_plane_file,
    read_velodyne,
)
from mogde_plugin.geometry.ground_depth import ground_depth_at  # noqa: E402
from mogde_plugin.geometry.plane import DegeneratePlaneError, normalize_plane  # noqa: E402

BINS = ((0, 10), (10, 20), (20, 30), (30, 40), (40, 50), (50, 80))
COLUMNS = ('nominal', 'lidar', 'objects', 'planes')
NOMINAL_PLANE = np.array([0.0, -1.0, 0.0, NOMINAL_HEIGHT])


def ground_points(
    points: np.ndarray, calib: Dict[str, np.ndarray], image_hw: Sequence[int], max_depth: float
) -> tuple[np.ndarray, np.ndarray]:
    """LiDAR ground points inside image 2: ``(M, 2)`` pixels and ``(M,)`` true depths."""
    config = dataclasses.replace(LidarGroundConfig(), z_max=max_depth)
    fit = fit_lidar_ground(points, calib, config)
    xyz = fit.points_rect[fit.inliers]
    K = calib['P2'][:, :3]
    uvw = xyz @ K.T
    uv = uvw[:, :2] / uvw[:, 2:]
    h, w = image_hw
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    return uv[inside], xyz[inside, 2]


def plane_depth(K: np.ndarray, plane: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Ground depth of a KITTI-sign plane at pixels uv, via ``ground_depth_at``."""
    p = normalize_plane(np.asarray(plane, dtype=np.float64))
    return ground_depth_at(K, -p[:3], float(p[3]), uv)


def frame_errors(train_dir: Path, frame: str, max_depth: float) -> Dict[str, Any]:
    """Relative errors of each column at the LiDAR ground pixels of one frame."""
    calib = read_calib_file(train_dir / 'calib' / f'{frame}.txt')
    points = read_velodyne(train_dir / 'velodyne' / f'{frame}.bin')
    hw = read_image_size(train_dir / 'image_2' / f'{frame}.png')
    uv, depth = ground_points(points, calib, hw, max_depth)
    planes = dict(nominal=NOMINAL_PLANE, lidar=fit_lidar_ground(points, calib).plane)
    sources = dict(nominal='nominal', lidar='lidar')
    try:
        planes['objects'] = fit_objects_ground(
            read_label_file(train_dir / 'label_2' / f'{frame}.txt')
        )
        sources['objects'] = 'objects'
    except DegeneratePlaneError:
        planes['objects'], sources['objects'] = NOMINAL_PLANE, 'nominal'
    plane_file = train_dir / 'planes' / f'{frame}.txt'
    if plane_file.is_file():
        planes['planes'], sources['planes'] = read_plane_file(plane_file), 'planes'
    else:
        planes['planes'], sources['planes'] = NOMINAL_PLANE, 'nominal'
    K = calib['P2'][:, :3]
    errors = {c: np.abs(plane_depth(K, planes[c], uv) - depth) / depth for c in COLUMNS}
    return dict(frame=frame, depth=depth, errors=errors, sources=sources)


def bin_table(results: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """Median relative error per depth bin and column, pooled over frames."""
    depth = np.concatenate([r['depth'] for r in results])
    rows = []
    for lo, hi in BINS:
        sel = (depth >= lo) & (depth < hi)
        row: Dict[str, Any] = dict(
            bin=f'{lo}-{hi}',
            points=int(sel.sum()),
            frames=sum(int(((r['depth'] >= lo) & (r['depth'] < hi)).any()) for r in results),
        )
        for c in COLUMNS:
            err = np.concatenate([r['errors'][c] for r in results])[sel]
            row[c] = float(np.median(err)) if err.size else None
        rows.append(row)
    return rows


def main(argv: Optional[List[str]] = None) -> int:
    """Print the per-bin table (or JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--root', required=True, help='KITTI root with training/')
    parser.add_argument('--max-depth', type=float, default=80.0, help='ground points up to (m)')
    parser.add_argument('--json', action='store_true', help='print JSON instead of a table')
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    train_dir = Path(args.root) / 'training'
    frames = sorted(p.stem for p in (train_dir / 'velodyne').glob('*.bin'))
    if not frames:
        print(f'error: no velodyne scans under {train_dir}', file=sys.stderr)
        return 1
    results = [frame_errors(train_dir, f, args.max_depth) for f in frames]
    table = bin_table(results)
    with_objects = [r for r in results if r['sources']['objects'] == 'objects']
    table_objects = bin_table(with_objects) if with_objects else []
    sources = {r['frame']: r['sources'] for r in results}
    if args.json:
        out = dict(frames=frames, bins=table, bins_objects_frames=table_objects, sources=sources)
        print(json.dumps(out, indent=2))
        return 0
    _print_table(table, f'all {len(frames)} frames with LiDAR')
    nominal = [f for f, s in sources.items() if s['objects'] == 'nominal']
    print(f'objects column is the nominal pose on {len(nominal)} frames (< 3 objects): {nominal}')
    missing = [f for f, s in sources.items() if s['planes'] == 'nominal']
    if missing:
        print(f'planes column is the nominal pose on (no planes file): {missing}')
    if table_objects:
        print()
        _print_table(table_objects, f'the {len(with_objects)} frames with an objects plane')
    return 0


def _print_table(table: List[Dict[str, Any]], title: str) -> None:
    print(f'Median relative ground-depth error at LiDAR ground pixels, {title}:')
    print('| depth (m) | ground points | frames | nominal | lidar (in-sample) | objects | planes |')
    print('|---|---|---|---|---|---|---|')
    for row in table:
        vals = ' | '.join('-' if row[c] is None else f'{row[c]:.3f}' for c in COLUMNS)
        print(f'| {row["bin"]} | {row["points"]} | {row["frames"]} | {vals} |')


if __name__ == '__main__':
    sys.exit(main())
