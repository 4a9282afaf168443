"""Ground planes of the pose labels against KITTI's ``planes/`` files, and the leave-one-out.

Behind ``tools/analysis_tools/compare_ground_planes.py`` (pairwise comparison of the ``lidar``,
``objects`` and ``planes`` planes per frame) and ``tools/analysis_tools/pose_label_loo.py``
(leave-one-out choice of the LiDAR fit settings). A plane difference is the angle between the
normals (degrees, either sign) and the camera-height difference (cm, first minus second, both
planes in KITTI's sign). The ``planes/`` files are a third party's LiDAR estimate, not ground
truth (docs/pose_labels.md).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ..datasets.ground_pose_labels import LidarGroundConfig, fit_lidar_ground, fit_objects_ground
from ..datasets.kitti_io import read_calib_file, read_label_file, read_plane_file, read_velodyne
from ..geometry.plane import DegeneratePlaneError, normalize_plane

PathLike = Union[str, Path]

__all__ = [
    'CRITERIA',
    'NEAR_REGIONS',
    'format_near_heights',
    'near_ground_heights',
    'GOAL_ANGLE_DEG',
    'GOAL_DHEIGHT_CM',
    'SELECTION_CRITERIA',
    'choose_setting',
    'format_split_table',
    'goal_cost',
    'split_report',
    'PAIRS',
    'LidarPlaneFrame',
    'compare_frame_planes',
    'compare_planes',
    'config_grid',
    'format_comparison',
    'format_loo_table',
    'leave_one_out',
    'leave_one_out_report',
    'lidar_plane_frame_ids',
    'load_lidar_plane_frames',
    'normal_angle_deg',
    'plane_difference',
    'score_configs',
    'summarise_pairs',
]

#: Plane pairs compared per frame (first minus second for the height).
PAIRS: Tuple[Tuple[str, str], ...] = (
    ('lidar', 'planes'),
    ('objects', 'planes'),
    ('objects', 'lidar'),
)

#: Selection criteria of :func:`leave_one_out`: ``(G, F')`` angles -> ``(G,)`` cost.
CRITERIA: Dict[str, Callable[[np.ndarray], np.ndarray]] = {
    'mean': lambda a: a.mean(axis=1),
    'median': lambda a: np.median(a, axis=1),
    'max': lambda a: a.max(axis=1),
}


#: The held-out goal of the LiDAR labels against the planes files: angle (deg), |height| (cm).
GOAL_ANGLE_DEG = 1.0
GOAL_DHEIGHT_CM = 5.0
#: Criteria a setting can be chosen by: the angle statistics of `CRITERIA`, or ``'goal'``: the
#: largest `goal_cost` over the frames (both goals at once, the worst frame counting).
SELECTION_CRITERIA = (*CRITERIA, 'goal')


def goal_cost(angles: np.ndarray, dheights: np.ndarray) -> np.ndarray:
    """Each (setting, frame) error as a fraction of its goal, the larger of the two.

    Args:
        angles: ``(G, F)`` angle between normals (deg); dheights: ``(G, F)`` height
            difference (cm).

    Returns:
        ``(G, F)`` ``max(angle / GOAL_ANGLE_DEG, |dheight| / GOAL_DHEIGHT_CM)``: at most 1 where
        both goals hold.
    """
    a, d = np.asarray(angles, np.float64), np.abs(np.asarray(dheights, np.float64))
    return np.maximum(a / GOAL_ANGLE_DEG, d / GOAL_DHEIGHT_CM)


def choose_setting(
    angles: np.ndarray, dheights: np.ndarray, frames: Sequence[int], criterion: str = 'mean'
) -> int:
    """The setting chosen on some frames only.

    Args:
        angles, dheights: ``(G, F)`` errors of every setting on every frame.
        frames: the column indices the choice may look at (the tuning frames).
        criterion: one of `SELECTION_CRITERIA`.

    Returns:
        The index of the setting with the lowest cost on ``frames`` (ties: the lowest index).
    """
    if criterion not in SELECTION_CRITERIA:
        raise ValueError(f'criterion must be one of {list(SELECTION_CRITERIA)}, got {criterion!r}')
    cols = list(frames)
    if not cols:
        raise ValueError('choose_setting: no frames to choose on')
    if criterion == 'goal':
        return int(np.argmin(goal_cost(angles, dheights)[:, cols].max(axis=1)))
    return int(np.argmin(CRITERIA[criterion](np.asarray(angles, np.float64)[:, cols])))


def normal_angle_deg(p: Sequence[float], q: Sequence[float]) -> float:
    """Angle between the normals of two planes ``(a, b, c, d)`` (either sign), degrees."""
    u = np.asarray(p, dtype=np.float64)[:3]
    v = np.asarray(q, dtype=np.float64)[:3]
    cos = abs(float(u @ v)) / (np.linalg.norm(u) * np.linalg.norm(v))
    return math.degrees(math.acos(min(1.0, cos)))


def plane_difference(p: Sequence[float], q: Sequence[float]) -> Dict[str, float]:
    """``dict(angle_deg, dheight_cm)`` of plane ``p`` against plane ``q`` (any scale or sign)."""
    hp = float(normalize_plane(np.asarray(p, dtype=np.float64))[3])
    hq = float(normalize_plane(np.asarray(q, dtype=np.float64))[3])
    return dict(angle_deg=normal_angle_deg(p, q), dheight_cm=100.0 * (hp - hq))


def compare_frame_planes(train_dir: PathLike, frame: str) -> Dict[str, Any]:
    """The ``lidar``, ``objects`` and ``planes`` planes of one frame and their differences.

    Args:
        train_dir: ``ROOT/training`` (``calib``, ``velodyne``, ``label_2``, ``planes``).
        frame: e.g. ``'000008'``.

    Returns:
        dict with ``frame``, ``n_objects`` (labels other than DontCare), ``planes`` (name ->
        list or ``None`` where the objects plane is undetermined) and one
        ``'{a}_vs_{b}'`` entry per pair of :data:`PAIRS` (:func:`plane_difference` or ``None``).
    """
    train_dir = Path(train_dir)
    calib = read_calib_file(train_dir / 'calib' / f'{frame}.txt')
    points = read_velodyne(train_dir / 'velodyne' / f'{frame}.bin')
    planes: Dict[str, Optional[np.ndarray]] = dict(lidar=fit_lidar_ground(points, calib).plane)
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
        row[f'{a}_vs_{b}'] = None if pa is None or pb is None else plane_difference(pa, pb)
    return row


def summarise_pairs(rows: Sequence[Dict[str, Any]]) -> Dict[str, Dict[str, Any]]:
    """Per pair of :data:`PAIRS`: frames, median angle and median ``|dheight|`` over the rows.

    Args:
        rows: from :func:`compare_frame_planes`.

    Returns:
        ``'{a}_vs_{b}'`` -> ``dict(frames, median_angle_deg, median_abs_dheight_cm)`` (medians
        ``None`` when no row has both planes).
    """
    out = {}
    for a, b in PAIRS:
        vals = [r[f'{a}_vs_{b}'] for r in rows if r[f'{a}_vs_{b}'] is not None]
        out[f'{a}_vs_{b}'] = dict(
            frames=len(vals),
            median_angle_deg=float(np.median([v['angle_deg'] for v in vals])) if vals else None,
            median_abs_dheight_cm=(
                float(np.median([abs(v['dheight_cm']) for v in vals])) if vals else None
            ),
        )
    return out


def lidar_plane_frame_ids(train_dir: PathLike) -> List[str]:
    """The frames of ``train_dir`` (a KITTI ``training/`` folder) that have both a
    ``velodyne/NNNNNN.bin`` scan and a ``planes/NNNNNN.txt`` file, sorted.

    Raises:
        FileNotFoundError: no such frame (naming the folder).
    """
    train_dir = Path(train_dir)
    frames = sorted(
        p.stem
        for p in (train_dir / 'velodyne').glob('*.bin')
        if (train_dir / 'planes' / f'{p.stem}.txt').is_file()
    )
    if not frames:
        raise FileNotFoundError(f'no frame under {train_dir} has both velodyne/ and planes/')
    return frames


def compare_planes(root: PathLike) -> Dict[str, Any]:
    """:func:`compare_frame_planes` on every frame of ``root/training`` with both a velodyne
    scan and a planes file, and :func:`summarise_pairs` of them.

    Returns:
        ``dict(frames=rows, summary=summary)``.

    Raises:
        FileNotFoundError: no frame has both files.
    """
    train_dir = Path(root) / 'training'
    rows = [compare_frame_planes(train_dir, f) for f in lidar_plane_frame_ids(train_dir)]
    return dict(frames=rows, summary=summarise_pairs(rows))


def _pair_cells(v: Optional[Dict[str, float]]) -> str:
    if v is None:
        return '    -    |    -   '
    return f'{v["angle_deg"]:7.2f}  | {v["dheight_cm"]:+6.1f} '


def format_comparison(report: Dict[str, Any]) -> str:
    """A :func:`compare_planes` report as a per-frame markdown table with the medians below."""
    rows, summary = report['frames'], report['summary']
    head = ' | '.join(f'{a} vs {b}: deg | dh cm' for a, b in PAIRS)
    lines = [f'| frame  | objects | {head} |', '|---|---|' + '---|---|' * len(PAIRS)]
    for r in rows:
        cells = ' | '.join(_pair_cells(r[f'{a}_vs_{b}']) for a, b in PAIRS)
        lines.append(f'| {r["frame"]} | {r["n_objects"]:7d} | {cells} |')
    cells = []
    for a, b in PAIRS:
        s = summary[f'{a}_vs_{b}']
        if s['frames']:
            cells.append(f'{s["median_angle_deg"]:7.2f}  | {s["median_abs_dheight_cm"]:6.1f} ')
        else:
            cells.append('    -    |    -   ')
    lines.append(f'| median (abs dh) | | {" | ".join(cells)} |')
    counts = ', '.join(f'{a} vs {b}: {summary[f"{a}_vs_{b}"]["frames"]}' for a, b in PAIRS)
    lines.append(f'frames per pair: {counts}')
    return '\n'.join(lines)


@dataclass
class LidarPlaneFrame:
    """One frame with a LiDAR scan and a ``planes/`` file.

    Attributes:
        frame: e.g. ``'000008'``.
        points: ``(N, 4)`` Velodyne scan.
        calib: calibration (:func:`~mogde_plugin.datasets.kitti_io.read_calib_file`).
        reference: ``(4,)`` the planes file, KITTI sign, unit normal.
    """

    frame: str
    points: np.ndarray
    calib: Dict[str, np.ndarray]
    reference: np.ndarray


def load_lidar_plane_frames(root: PathLike) -> List[LidarPlaneFrame]:
    """Every frame of ``root/training`` that has both ``velodyne/`` and ``planes/`` files, sorted.

    Raises:
        FileNotFoundError: no such frame (naming the folder).
    """
    train_dir = Path(root) / 'training'
    frames = lidar_plane_frame_ids(train_dir)
    return [
        LidarPlaneFrame(
            frame=f,
            points=read_velodyne(train_dir / 'velodyne' / f'{f}.bin'),
            calib=read_calib_file(train_dir / 'calib' / f'{f}.txt'),
            reference=normalize_plane(read_plane_file(train_dir / 'planes' / f'{f}.txt')),
        )
        for f in frames
    ]


def config_grid(
    base: LidarGroundConfig = LidarGroundConfig(), **values: Sequence[Any]
) -> List[LidarGroundConfig]:
    """All combinations of the given :class:`LidarGroundConfig` field values.

    Args:
        base: fields not named keep this config's values.
        **values: field name -> values to try, e.g. ``x_max=(8, 20), robust_scale=(None, 0.05)``.

    Returns:
        The configs, in ``itertools.product`` order of the keyword order (the last field varies
        fastest).

    Raises:
        ValueError: an unknown field name or an empty value list.
    """
    fields = {f.name for f in dataclasses.fields(LidarGroundConfig)}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise ValueError(f'config_grid: unknown LidarGroundConfig field(s) {unknown}')
    empty = sorted(k for k, v in values.items() if len(v) == 0)
    if empty:
        raise ValueError(f'config_grid: no values for {empty}')
    names = list(values)
    return [
        dataclasses.replace(base, **dict(zip(names, combo)))
        for combo in itertools.product(*(values[n] for n in names))
    ]


def score_configs(
    frames: Sequence[LidarPlaneFrame], configs: Sequence[LidarGroundConfig]
) -> Tuple[np.ndarray, np.ndarray]:
    """LiDAR ground plane of every frame under every config, against the frame's planes file.

    A config that finds no plane on a frame (:class:`DegeneratePlaneError`) scores ``inf``.

    Returns:
        (angles, dheights): ``(G, F)`` angle between normals (deg) and height difference
        (cm, ours minus the planes file), ``G = len(configs)``, ``F = len(frames)``.
    """
    angles = np.full((len(configs), len(frames)), np.inf)
    dheights = np.full((len(configs), len(frames)), np.inf)
    for g, config in enumerate(configs):
        for f, fr in enumerate(frames):
            try:
                plane = fit_lidar_ground(fr.points, fr.calib, config).plane
            except DegeneratePlaneError:
                continue
            diff = plane_difference(plane, fr.reference)
            angles[g, f], dheights[g, f] = diff['angle_deg'], diff['dheight_cm']
    return angles, dheights


def leave_one_out(angles: np.ndarray, criterion: str = 'mean') -> np.ndarray:
    """For each frame, the setting chosen on all the other frames.

    Args:
        angles: ``(G, F)`` error of setting ``g`` on frame ``f`` (e.g. from
            :func:`score_configs`), ``F >= 2``.
        criterion: a key of :data:`CRITERIA`: the chosen setting minimises this statistic of
            its errors on the ``F - 1`` other frames (ties: the lowest index).

    Returns:
        ``(F,)`` int: the chosen setting index per held-out frame; its held-out error is
        ``angles[chosen[f], f]``.
    """
    angles = np.asarray(angles, dtype=np.float64)
    if angles.ndim != 2 or angles.shape[1] < 2 or angles.shape[0] < 1:
        raise ValueError(f'leave_one_out: need a (G, F) array with F >= 2, got {angles.shape}')
    if criterion not in CRITERIA:
        raise ValueError(f'leave_one_out: criterion must be one of {sorted(CRITERIA)}')
    n_frames = angles.shape[1]
    chosen = np.empty(n_frames, dtype=np.int64)
    for f in range(n_frames):
        others = np.delete(angles, f, axis=1)
        chosen[f] = int(np.argmin(CRITERIA[criterion](others)))
    return chosen


def leave_one_out_report(
    frames: Sequence[LidarPlaneFrame],
    values: Dict[str, Sequence[Any]],
    criterion: str = 'mean',
) -> Dict[str, Any]:
    """The leave-one-out choice of the LiDAR fit settings over a grid, scored per frame.

    Args:
        frames: the frames (:func:`load_lidar_plane_frames`), at least 2.
        values: the grid, as :func:`config_grid`'s keyword arguments (field -> values).
        criterion: one of `SELECTION_CRITERIA` (`choose_setting` on the other frames).

    Returns:
        ``rows`` (per frame: ``frame``, ``setting`` (field -> value of the setting chosen on
        the other frames), ``angle_deg`` and ``dheight_cm`` of that setting on the frame);
        ``summary`` (``frames``, ``settings``, ``criterion``, median / worst held-out angle
        and absolute height difference); ``grid`` (every setting's fields of ``values``);
        ``base_config`` (the defaults of the other fields); ``frames``; ``angles_deg`` /
        ``dheights_cm``: the ``(G, F)`` matrices of :func:`score_configs`.
    """
    configs = config_grid(**values)
    angles, dheights = score_configs(frames, configs)
    n = len(frames)
    chosen = [
        choose_setting(angles, dheights, [j for j in range(n) if j != f], criterion)
        for f in range(n)
    ]
    names = list(values)
    rows = []
    for f, fr in enumerate(frames):
        g = int(chosen[f])
        rows.append(
            dict(
                frame=fr.frame,
                setting={n: getattr(configs[g], n) for n in names},
                angle_deg=float(angles[g, f]),
                dheight_cm=float(dheights[g, f]),
            )
        )
    held_angle = np.array([r['angle_deg'] for r in rows])
    held_dh = np.abs([r['dheight_cm'] for r in rows])
    summary = dict(
        frames=len(rows),
        settings=len(configs),
        criterion=criterion,
        median_angle_deg=float(np.median(held_angle)),
        worst_angle_deg=float(held_angle.max()),
        median_abs_dheight_cm=float(np.median(held_dh)),
        worst_abs_dheight_cm=float(held_dh.max()),
    )
    return dict(
        rows=rows,
        summary=summary,
        grid=[{n: getattr(c, n) for n in names} for c in configs],
        base_config=dataclasses.asdict(LidarGroundConfig()),
        frames=[fr.frame for fr in frames],
        angles_deg=angles.tolist(),
        dheights_cm=dheights.tolist(),
    )


#: The near-camera regions of `near_ground_heights`: (z_max, |x| max) in metres.
NEAR_REGIONS: Tuple[Tuple[float, float], ...] = ((10.0, 3.0), (15.0, 4.0), (20.0, 4.0))


def near_ground_heights(
    frames: Sequence[LidarPlaneFrame],
    regions: Sequence[Tuple[float, float]] = NEAR_REGIONS,
    band: float = 0.15,
    config: LidarGroundConfig = LidarGroundConfig(),
) -> Dict[str, Any]:
    """How far the planes file lies from the LiDAR ground right in front of the camera.

    The LiDAR plane's normal is kept; its offset is replaced by the median offset of the scan
    points in a near region (``0 < z < z_max``, ``|x| < x_max``) within ``band`` of the plane.
    That plane passes through the measured road next to the car, so its height difference to
    the planes file is what no plane through that road can undercut (up to the small change
    of normal): a lower bound of what any fit of this ground can reach against that file.

    Args:
        frames: the frames (:func:`load_lidar_plane_frames`).
        regions: ``(z_max, x_max)`` near regions, metres.
        band: points farther than this from the LiDAR plane are not ground (m).
        config: the LiDAR fit.

    Returns:
        ``rows``: per frame ``frame``, ``lidar`` (``angle_deg`` / ``dheight_cm`` of the LiDAR
        plane) and ``near`` (per region ``z_max``, ``x_max``, ``points``, ``dheight_cm``:
        the near-ground plane minus the planes file, None with fewer than 30 points).
    """
    rows = []
    for fr in frames:
        fit = fit_lidar_ground(fr.points, fr.calib, config)
        normal, pts = fit.plane[:3], fit.points_rect
        near_ground = np.abs(pts @ normal + fit.plane[3]) < band
        near = []
        for z_max, x_max in regions:
            m = near_ground & (pts[:, 2] > 0) & (pts[:, 2] < z_max) & (np.abs(pts[:, 0]) < x_max)
            dh = None
            if m.sum() >= 30:
                plane = np.r_[normal, -np.median(pts[m] @ normal)]
                dh = plane_difference(plane, fr.reference)['dheight_cm']
            near.append(dict(z_max=z_max, x_max=x_max, points=int(m.sum()), dheight_cm=dh))
        rows.append(
            dict(frame=fr.frame, lidar=plane_difference(fit.plane, fr.reference), near=near)
        )
    return dict(rows=rows, band_m=band)


def format_near_heights(report: Dict[str, Any]) -> str:
    """The table of :func:`near_ground_heights` (markdown)."""
    regions = (
        [(n['z_max'], n['x_max']) for n in report['rows'][0]['near']] if report['rows'] else []
    )
    head = ['frame', 'LiDAR plane: deg', 'dh cm'] + [
        f'near ground z < {z:g} m, |x| < {x:g} m: dh cm' for z, x in regions
    ]
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for r in report['rows']:
        cells = [r['frame'], f'{r["lidar"]["angle_deg"]:.2f}', f'{r["lidar"]["dheight_cm"]:+.1f}']
        cells += ['-' if n['dheight_cm'] is None else f'{n["dheight_cm"]:+.1f}' for n in r['near']]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def split_report(
    frames: Sequence[LidarPlaneFrame],
    values: Dict[str, Sequence[Any]],
    tune_frames: Sequence[str],
    criterion: str = 'goal',
) -> Dict[str, Any]:
    """The LiDAR fit settings chosen on some frames and scored on the others, never seen.

    Args:
        frames: the frames (:func:`load_lidar_plane_frames`).
        values: the grid, as :func:`config_grid`'s keyword arguments.
        tune_frames: the ids of the frames the setting is chosen on; every other frame is
            held out.
        criterion: one of `SELECTION_CRITERIA` (`choose_setting`).

    Returns:
        ``setting`` (field -> value of the chosen setting), ``tune`` and ``held_out`` (per
        frame: ``frame``, ``angle_deg``, ``dheight_cm``), ``summary`` (the worst and median
        held-out angle and absolute height, and whether both goals hold on every held-out
        frame: ``goal_met``), ``grid``, ``frames``, ``angles_deg`` / ``dheights_cm``.

    Raises:
        ValueError: a tuning frame that is not among ``frames``, or no frame left to hold out.
    """
    ids = [fr.frame for fr in frames]
    unknown = sorted(set(tune_frames) - set(ids))
    if unknown:
        raise ValueError(f'tuning frames {unknown} have no LiDAR scan and planes file here')
    tune = [ids.index(f) for f in tune_frames]
    held = [j for j in range(len(ids)) if j not in tune]
    if not held:
        raise ValueError('every frame is a tuning frame: none is left to hold out')
    configs = config_grid(**values)
    angles, dheights = score_configs(frames, configs)
    g = choose_setting(angles, dheights, tune, criterion)
    names = list(values)

    def rows(cols: Sequence[int]) -> List[Dict[str, Any]]:
        return [
            dict(frame=ids[j], angle_deg=float(angles[g, j]), dheight_cm=float(dheights[g, j]))
            for j in cols
        ]

    held_a = np.array([angles[g, j] for j in held])
    held_d = np.abs([dheights[g, j] for j in held])
    summary = dict(
        criterion=criterion,
        settings=len(configs),
        tune_frames=len(tune),
        held_out_frames=len(held),
        median_angle_deg=float(np.median(held_a)),
        worst_angle_deg=float(held_a.max()),
        median_abs_dheight_cm=float(np.median(held_d)),
        worst_abs_dheight_cm=float(held_d.max()),
        goal_met=bool(held_a.max() < GOAL_ANGLE_DEG and held_d.max() < GOAL_DHEIGHT_CM),
    )
    return dict(
        setting={n: getattr(configs[g], n) for n in names},
        tune=rows(tune),
        held_out=rows(held),
        summary=summary,
        grid=[{n: getattr(c, n) for n in names} for c in configs],
        base_config=dataclasses.asdict(LidarGroundConfig()),
        frames=ids,
        angles_deg=angles.tolist(),
        dheights_cm=dheights.tolist(),
    )


def format_split_table(report: Dict[str, Any]) -> str:
    """The tuning and held-out frames of :func:`split_report` (markdown) and its summary."""
    s = report['summary']
    lines = [
        f'setting chosen on {s["tune_frames"]} frames by {s["criterion"]!r} among '
        f'{s["settings"]}: ' + ', '.join(f'{k}={v}' for k, v in report['setting'].items()),
        '',
        '| frame | used for | deg | dh cm |',
        '|---|---|---|---|',
    ]
    for part, name in (('tune', 'tuning'), ('held_out', 'held out')):
        for r in report[part]:
            lines.append(
                f'| {r["frame"]} | {name} | {r["angle_deg"]:.2f} | {r["dheight_cm"]:+.1f} |'
            )
    lines += [
        '',
        f'held out: median {s["median_angle_deg"]:.2f} deg, worst {s["worst_angle_deg"]:.2f} deg '
        f'(goal < {GOAL_ANGLE_DEG:g}); |dh| median {s["median_abs_dheight_cm"]:.1f} cm, worst '
        f'{s["worst_abs_dheight_cm"]:.1f} cm (goal < {GOAL_DHEIGHT_CM:g}): '
        + ('goals met' if s['goal_met'] else 'goals NOT met'),
    ]
    return '\n'.join(lines) + '\n'


def format_loo_table(report: Dict[str, Any]) -> str:
    """The per-frame table of :func:`leave_one_out_report` (markdown) and its summary line."""
    rows, summary = report['rows'], report['summary']
    names = list(report['grid'][0])
    lines = [
        f'| frame | chosen on the other {len(rows) - 1} ({", ".join(names)}) | deg | dh cm |',
        '|---|---|---|---|',
    ]
    for r in rows:
        setting = ', '.join(str(v) for v in r['setting'].values())
        lines.append(
            f'| {r["frame"]} | {setting} | {r["angle_deg"]:.2f} | {r["dheight_cm"]:+.1f} |'
        )
    lines.append(
        f'held-out median {summary["median_angle_deg"]:.2f} deg, worst '
        f'{summary["worst_angle_deg"]:.2f} deg; |dh| median {summary["median_abs_dheight_cm"]:.1f}'
        f' cm, worst {summary["worst_abs_dheight_cm"]:.1f} cm ({summary["settings"]} settings, '
        f'criterion {summary["criterion"]})'
    )
    return '\n'.join(lines)
