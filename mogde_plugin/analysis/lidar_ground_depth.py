"""Ground-depth prior against the depth of LiDAR ground points, per depth bin.

Behind ``tools/analysis_tools/lidar_ground_depth.py``. Ground points are the inliers of the
LiDAR ground fit (:func:`~mogde_plugin.datasets.ground_pose_labels.fit_lidar_ground`) with the
candidate region extended to ``max_depth``, projected with ``K`` (the 3x3 part of P2) and kept
inside image 2. At each such pixel the ground depth of a plane (``ground_depth_at``) is compared
with the point's true depth ``z``: relative error ``|z_hat - z| / z`` (a ray that misses the
plane gives ``inf``). Projecting with ``K`` rather than the full P2 (whose last column is
camera 2's 6 cm offset) makes the error depend on the plane alone.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple, Union

import numpy as np

from ..datasets.ground_pose_labels import (
    NOMINAL_HEIGHT,
    LidarGroundConfig,
    fit_lidar_ground,
    fit_objects_ground,
)
from ..datasets.kitti_io import (
    read_calib_file,
    read_image_size,
    read_label_file,
    read_plane_file,
    read_velodyne,
)
from ..geometry.ground_depth import ground_depth_at
from ..geometry.plane import DegeneratePlaneError, normalize_plane

PathLike = Union[str, Path]

__all__ = [
    'BINS',
    'COLUMNS',
    'NOMINAL_PLANE',
    'bin_table',
    'depth_report',
    'format_bin_table',
    'format_depth_report',
    'frame_errors',
    'ground_points',
    'plane_depth',
]

#: Depth bins (metres, ``lo <= z < hi``).
BINS: Tuple[Tuple[float, float], ...] = ((0, 10), (10, 20), (20, 30), (30, 40), (40, 50), (50, 80))
#: The poses compared (see :func:`frame_errors`).
COLUMNS: Tuple[str, ...] = ('nominal', 'lidar', 'objects', 'planes')
#: KITTI-sign plane of the nominal pose.
NOMINAL_PLANE = np.array([0.0, -1.0, 0.0, NOMINAL_HEIGHT])


def ground_points(
    points: np.ndarray,
    calib: Dict[str, np.ndarray],
    image_hw: Sequence[int],
    max_depth: float,
    config: LidarGroundConfig = LidarGroundConfig(),
) -> Tuple[np.ndarray, np.ndarray]:
    """LiDAR ground points inside image 2.

    Args:
        points: ``(N, 4)`` Velodyne scan.
        calib: calibration.
        image_hw: ``(H, W)`` of image 2.
        max_depth: ``z_max`` of the candidate region, metres.
        config: the other fit settings.

    Returns:
        ``(M, 2)`` pixels ``(u, v)`` (``0 <= u <= W - 1``, ``0 <= v <= H - 1``) and ``(M,)``
        true depths ``z``.
    """
    fit = fit_lidar_ground(points, calib, dataclasses.replace(config, z_max=max_depth))
    xyz = fit.points_rect[fit.inliers]
    K = calib['P2'][:, :3]
    uvw = xyz @ K.T
    uv = uvw[:, :2] / uvw[:, 2:]
    h, w = image_hw
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    return uv[inside], xyz[inside, 2]


def plane_depth(K: np.ndarray, plane: Sequence[float], uv: np.ndarray) -> np.ndarray:
    """``(M,)`` ground depth of a plane (any sign or scale) at pixels ``(M, 2)``, via ``K``."""
    p = normalize_plane(np.asarray(plane, dtype=np.float64))
    return ground_depth_at(K, -p[:3], float(p[3]), uv).reshape(-1)


def frame_errors(train_dir: PathLike, frame: str, max_depth: float) -> Dict[str, Any]:
    """Relative ground-depth errors of each pose of :data:`COLUMNS` on one frame.

    ``nominal``: the nominal pose; ``lidar``: the converter's LiDAR plane (default config,
    IN-SAMPLE: fitted to nearly the points it is scored on); ``objects``: the objects plane, or
    nominal without one; ``planes``: the planes file, or nominal without one.

    Returns:
        dict(frame, depth ``(M,)``, errors: column -> ``(M,)``, sources: column -> the source
        actually used).
    """
    train_dir = Path(train_dir)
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


def bin_table(
    results: Sequence[Dict[str, Any]],
    bins: Sequence[Tuple[float, float]] = BINS,
    columns: Sequence[str] = COLUMNS,
) -> List[Dict[str, Any]]:
    """Median relative error per depth bin and column, pooled over frames.

    Args:
        results: dicts with ``depth`` ``(M,)`` and ``errors`` (column -> ``(M,)``), e.g. from
            :func:`frame_errors`.
        bins: ``(lo, hi)`` depth bins, ``lo <= z < hi``.
        columns: the error columns.

    Returns:
        One dict per bin: ``bin`` (``'lo-hi'``), ``points``, ``frames`` (frames with a point in
        the bin) and per column the median (``None`` for an empty bin).
    """
    depth = np.concatenate([r['depth'] for r in results])
    rows = []
    for lo, hi in bins:
        sel = (depth >= lo) & (depth < hi)
        row: Dict[str, Any] = dict(
            bin=f'{lo:g}-{hi:g}',
            points=int(sel.sum()),
            frames=sum(int(((r['depth'] >= lo) & (r['depth'] < hi)).any()) for r in results),
        )
        for c in columns:
            err = np.concatenate([r['errors'][c] for r in results])[sel]
            row[c] = float(np.median(err)) if err.size else None
        rows.append(row)
    return rows


def depth_report(root: PathLike, max_depth: float = 80.0) -> Dict[str, Any]:
    """:func:`frame_errors` of every frame of ``root/training`` with a velodyne scan, binned.

    Returns:
        ``frames`` (ids), ``bins`` (:func:`bin_table` of all frames),
        ``bins_objects_frames`` (of the frames whose objects column is a fitted plane; empty
        without such frames) and ``sources`` (frame -> column -> pose source).

    Raises:
        FileNotFoundError: no velodyne scan under ``root/training``.
    """
    train_dir = Path(root) / 'training'
    frames = sorted(p.stem for p in (train_dir / 'velodyne').glob('*.bin'))
    if not frames:
        raise FileNotFoundError(f'no velodyne scans under {train_dir}')
    results = [frame_errors(train_dir, f, max_depth) for f in frames]
    with_objects = [r for r in results if r['sources']['objects'] == 'objects']
    return dict(
        frames=frames,
        bins=bin_table(results),
        bins_objects_frames=bin_table(with_objects) if with_objects else [],
        sources={r['frame']: r['sources'] for r in results},
    )


def format_bin_table(table: Sequence[Dict[str, Any]], title: str) -> str:
    """A :func:`bin_table` as a titled markdown table (``-`` for an empty bin)."""
    lines = [
        f'Median relative ground-depth error at LiDAR ground pixels, {title}:',
        '| depth (m) | ground points | frames | nominal | lidar (in-sample) | objects | planes |',
        '|---|---|---|---|---|---|---|',
    ]
    for row in table:
        vals = ' | '.join('-' if row[c] is None else f'{row[c]:.3f}' for c in COLUMNS)
        lines.append(f'| {row["bin"]} | {row["points"]} | {row["frames"]} | {vals} |')
    return '\n'.join(lines)


def format_depth_report(report: Dict[str, Any]) -> str:
    """The tables of a :func:`depth_report` and the frames whose columns fell back."""
    sources = report['sources']
    lines = [format_bin_table(report['bins'], f'all {len(report["frames"])} frames with LiDAR')]
    nominal = [f for f, s in sources.items() if s['objects'] == 'nominal']
    lines.append(
        f'objects column is the nominal pose on {len(nominal)} frames (< 3 objects): {nominal}'
    )
    missing = [f for f, s in sources.items() if s['planes'] == 'nominal']
    if missing:
        lines.append(f'planes column is the nominal pose on (no planes file): {missing}')
    if report['bins_objects_frames']:
        with_objects = sum(s['objects'] == 'objects' for s in sources.values())
        title = f'the {with_objects} frames with an objects plane'
        lines += ['', format_bin_table(report['bins_objects_frames'], title)]
    return '\n'.join(lines)
