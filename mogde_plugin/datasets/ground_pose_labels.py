"""Per-frame ground-pose labels of KITTI frames: LiDAR plane, objects plane, nominal pose.

:func:`estimate_ground_pose` gives the ``ground_pose`` dict the info files carry::

    ground_pose = dict(pitch=deg, roll=deg, height=m, plane=[a, b, c, d],
                       source='lidar' | 'objects' | 'nominal')

``plane`` is in the rectified camera frame with KITTI's sign (unit normal pointing up,
``b < 0``, ``d`` = camera height); ``pitch``/``roll``/``height`` follow docs/conventions.md
(via :func:`mogde_plugin.geometry.pose.plane_to_pose`). Sources, tried in this order:

- ``lidar``: RANSAC + robust plane (:func:`fit_lidar_ground`) on the Velodyne points of the ground
  candidate region (:class:`LidarGroundConfig`), in the rectified camera frame;
- ``objects``: total-least-squares plane through the bottom centres of the frame's labelled
  objects (not ``DontCare``), when there are at least 3 and they span a plane;
- ``nominal``: pitch = roll = 0, height :data:`NOMINAL_HEIGHT`.

A fitted plane whose pose is absurd (:class:`PoseLimits`: ``|pitch|`` or ``|roll|`` above
10 degrees, height outside 1.0-2.5 m) is rejected with a logged warning and the next source is
tried. Pure numpy / torch (no mmdet3d); the info writing is in
:mod:`mogde_plugin.datasets.kitti_converter`, which imports this module (never the reverse).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np

from ..geometry.plane import (
    DegeneratePlaneError,
    fit_plane_lstsq,
    fit_plane_ransac,
    normalize_plane,
    point_plane_distance,
    refine_plane_irls,
)
from ..geometry.pose import plane_to_pose
from .kitti_io import pad_to_4x4

__all__ = [
    'NOMINAL_HEIGHT',
    'SOURCES',
    'LidarGroundConfig',
    'LidarGroundFit',
    'PoseLimits',
    'estimate_ground_pose',
    'fit_lidar_ground',
    'fit_objects_ground',
    'ground_candidates',
    'lidar_to_rect',
    'plane_to_ground_pose',
    'range_weights',
]

logger = logging.getLogger(__name__)

#: KITTI's nominal camera height above the ground, metres (KITTI setup page).
NOMINAL_HEIGHT = 1.65
#: The ``ground_pose`` sources, in the order they are tried.
SOURCES: Tuple[str, ...] = ('lidar', 'objects', 'nominal')


@dataclass(frozen=True)
class LidarGroundConfig:
    """Ground candidate region and plane-fit settings of the ``lidar`` ground pose.

    Candidates (:func:`ground_candidates`) are the Velodyne points, in the rectified camera
    frame, in front of the camera (``z_min < z <= z_max``), within ``|x| <= x_max`` of its axis
    and at least ``y_min`` below it (``y >= y_min``: the ground is about 1.65 m below the camera,
    car roofs about 0.2 m, so this drops most car bodies, walls and trees).

    The fit (:func:`fit_lidar_ground`) has two stages:

    1. RANSAC (:func:`~mogde_plugin.geometry.plane.fit_plane_ransac`): ``iterations``
       three-point hypotheses drawn with ``seed``, only those within ``max_angle_deg`` of the
       nominal normal, scored by the candidates within ``threshold`` (on at most
       ``max_score_points`` of them), then up to ``refit_rounds`` least-squares refits;
    2. with ``robust_scale`` set, a Tukey-biweight refinement
       (:func:`~mogde_plugin.geometry.plane.refine_plane_irls`) of that plane on all the
       candidates: points farther than ``robust_scale`` from the plane (kerbs, pavements,
       banks beside the road) get no weight, and with ``weight_range`` set every point is also
       weighted by :func:`range_weights` (more weight near the camera). ``None`` skips it.

    The ground inliers are the candidates within ``threshold`` of the final plane; a fit needs
    at least ``min_inliers`` candidates and inliers. The defaults and how they were chosen
    (leave-one-out against KITTI's planes files) are in docs/pose_labels.md.
    """

    z_min: float = 0.0
    z_max: float = 40.0
    x_max: float = 20.0
    y_min: float = 1.0
    threshold: float = 0.1
    iterations: int = 200
    seed: int = 0
    max_angle_deg: float = 15.0
    refit_rounds: int = 10
    max_score_points: int = 5000
    robust_scale: Optional[float] = 0.05
    weight_range: Optional[float] = None
    robust_iterations: int = 50
    min_inliers: int = 100


@dataclass(frozen=True)
class PoseLimits:
    """A fitted ground pose outside these limits is rejected (next source is tried)."""

    max_pitch_deg: float = 10.0
    max_roll_deg: float = 10.0
    min_height: float = 1.0
    max_height: float = 2.5

    def violation(self, pose: Dict[str, Any]) -> Optional[str]:
        """Return why ``pose`` (degrees / metres) is absurd, or ``None`` when it is plausible."""
        problems = []
        if not abs(pose['pitch']) <= self.max_pitch_deg:
            problems.append(f'|pitch| = {abs(pose["pitch"]):.2f} > {self.max_pitch_deg} deg')
        if not abs(pose['roll']) <= self.max_roll_deg:
            problems.append(f'|roll| = {abs(pose["roll"]):.2f} > {self.max_roll_deg} deg')
        if not self.min_height <= pose['height'] <= self.max_height:
            problems.append(
                f'height {pose["height"]:.3f} m outside {self.min_height}-{self.max_height} m'
            )
        return '; '.join(problems) if problems else None


@dataclass
class LidarGroundFit:
    """Result of :func:`fit_lidar_ground`.

    Attributes:
        plane: ``(4,)`` KITTI-sign plane in the rectified camera frame.
        points_rect: ``(N, 3)`` all scan points in the rectified camera frame.
        candidates: ``(N,)`` bool, points of the candidate region.
        inliers: ``(N,)`` bool, candidates within ``threshold`` of ``plane`` (ground points).
    """

    plane: np.ndarray
    points_rect: np.ndarray
    candidates: np.ndarray
    inliers: np.ndarray


def lidar_to_rect(points: np.ndarray, calib: Dict[str, np.ndarray]) -> np.ndarray:
    """Velodyne points to the rectified camera frame: ``X_rect = R0_rect @ Tr_velo_to_cam @ X``.

    Args:
        points: ``(N, 3+)`` Velodyne points (extra columns ignored).
        calib: from :func:`.kitti_io.read_calib_file`.

    Returns:
        ``(N, 3)`` float64.
    """
    lidar2cam = pad_to_4x4(calib['R0_rect']) @ pad_to_4x4(calib['Tr_velo_to_cam'])
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    return xyz @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]


def ground_candidates(points_rect: np.ndarray, config: LidarGroundConfig) -> np.ndarray:
    """The ground candidate region of :class:`LidarGroundConfig`.

    Args:
        points_rect: ``(N, 3)`` points in the rectified camera frame.
        config: the region (``z_min``, ``z_max``, ``x_max``, ``y_min``).

    Returns:
        ``(N,)`` bool: ``z_min < z <= z_max``, ``|x| <= x_max`` and ``y >= y_min``.
    """
    x, y, z = points_rect[:, 0], points_rect[:, 1], points_rect[:, 2]
    in_depth = (z > config.z_min) & (z <= config.z_max)
    return in_depth & (np.abs(x) <= config.x_max) & (y >= config.y_min)


def range_weights(points_rect: np.ndarray, weight_range: float) -> np.ndarray:
    """Weights that fall off with the distance from the camera on the ground.

    Args:
        points_rect: ``(N, 3)`` points in the rectified camera frame.
        weight_range: ``r0``, metres: the distance at which the weight has halved.

    Returns:
        ``(N,)`` float64 ``1 / (1 + (r / r0)^2)``, ``r = sqrt(x^2 + z^2)``.
    """
    if not weight_range > 0:
        raise ValueError(f'range_weights: weight_range must be > 0, got {weight_range}')
    r = np.hypot(points_rect[:, 0], points_rect[:, 2])
    return 1.0 / (1.0 + (r / weight_range) ** 2)


def fit_lidar_ground(
    points: np.ndarray,
    calib: Dict[str, np.ndarray],
    config: LidarGroundConfig = LidarGroundConfig(),
) -> LidarGroundFit:
    """Ground plane of a Velodyne scan, in the rectified camera frame.

    RANSAC on the candidate region, then (with ``config.robust_scale``) a robust refinement;
    see :class:`LidarGroundConfig`. Deterministic: the same scan and config give the same plane.

    Args:
        points: ``(N, 3+)`` Velodyne points (:func:`.kitti_io.read_velodyne`).
        calib: from :func:`.kitti_io.read_calib_file`.
        config: candidate region and fit settings.

    Returns:
        LidarGroundFit (plane, the points in the rectified frame, candidate and inlier masks).

    Raises:
        DegeneratePlaneError: fewer than ``config.min_inliers`` candidates or inliers.
    """
    rect = lidar_to_rect(points, calib)
    cand = ground_candidates(rect, config)
    if int(cand.sum()) < config.min_inliers:
        raise DegeneratePlaneError(
            f'only {int(cand.sum())} LiDAR points in the ground candidate region '
            f'(need {config.min_inliers})'
        )
    cand_pts = rect[cand]
    plane, mask = fit_plane_ransac(
        cand_pts,
        threshold=config.threshold,
        iterations=config.iterations,
        seed=config.seed,
        reference_normal=np.array([0.0, 1.0, 0.0]),
        max_angle_deg=config.max_angle_deg,
        refit_rounds=config.refit_rounds,
        max_score_points=config.max_score_points,
    )
    if config.robust_scale is not None:
        prior = None
        if config.weight_range is not None:
            prior = range_weights(cand_pts, config.weight_range)
        plane, _ = refine_plane_irls(
            cand_pts,
            plane,
            config.robust_scale,
            weights=prior,
            loss='tukey',
            max_iterations=config.robust_iterations,
        )
        mask = np.abs(point_plane_distance(cand_pts, plane)) < config.threshold
    if int(mask.sum()) < config.min_inliers:
        raise DegeneratePlaneError(
            f'only {int(mask.sum())} LiDAR ground inliers (need {config.min_inliers})'
        )
    inliers = np.zeros(len(rect), dtype=bool)
    inliers[np.flatnonzero(cand)[mask]] = True
    return LidarGroundFit(plane=plane, points_rect=rect, candidates=cand, inliers=inliers)


def fit_objects_ground(
    objects: Sequence[Dict[str, Any]], min_objects: int = 3, min_spread: float = 0.5
) -> np.ndarray:
    """Total-least-squares plane through the bottom centres of labelled objects.

    Args:
        objects: from :func:`.kitti_io.read_label_file`; ``DontCare`` entries are ignored.
        min_objects: fewest objects to fit.
        min_spread: the objects must spread at least this much (metres, RMS distance from
            their best-fit line on the ground, in ``(x, z)``) across their main direction;
            objects nearly in one line (e.g. a queue in one lane) leave the roll (or pitch)
            undetermined (the 0.5 m default is measured in docs/reports/pose_labels.md).

    Returns:
        ``(4,)`` KITTI-sign plane.

    Raises:
        DegeneratePlaneError: too few objects, or too little spread.
    """
    bottoms = np.array(
        [o['location'] for o in objects if o['type'] != 'DontCare'], dtype=np.float64
    ).reshape(-1, 3)
    if len(bottoms) < min_objects:
        raise DegeneratePlaneError(
            f'{len(bottoms)} labelled object(s), need {min_objects} for a ground plane'
        )
    xz = bottoms[:, [0, 2]] - bottoms[:, [0, 2]].mean(0)
    spread = np.linalg.svd(xz, compute_uv=False)[1] / math.sqrt(len(bottoms))
    if spread < min_spread:
        raise DegeneratePlaneError(
            f'the {len(bottoms)} objects lie nearly on one line (spread {spread:.2f} m < '
            f'{min_spread} m)'
        )
    return fit_plane_lstsq(bottoms)


def plane_to_ground_pose(plane: Sequence[float], source: str) -> Dict[str, Any]:
    """The ``ground_pose`` dict of a plane.

    Args:
        plane: ``(4,)`` plane, either sign (stored in KITTI's: unit normal up, ``b < 0``).
        source: ``'lidar'``, ``'objects'`` or ``'nominal'``.

    Returns:
        dict(pitch=deg, roll=deg, height=m, plane=[a, b, c, d], source=source), plain floats.
    """
    stored = normalize_plane(np.asarray(plane, dtype=np.float64))  # d is now the height
    pitch, roll, height = plane_to_pose(stored)
    # ``+ 0.0`` turns the -0.0 of sign flips into 0.0.
    return dict(
        pitch=math.degrees(float(pitch)) + 0.0,
        roll=math.degrees(float(roll)) + 0.0,
        height=float(height),
        plane=[float(v) + 0.0 for v in stored],
        source=source,
    )


def estimate_ground_pose(
    objects: Optional[Sequence[Dict[str, Any]]],
    calib: Optional[Dict[str, np.ndarray]] = None,
    points: Optional[np.ndarray] = None,
    *,
    lidar_config: LidarGroundConfig = LidarGroundConfig(),
    limits: PoseLimits = PoseLimits(),
    nominal_height: float = NOMINAL_HEIGHT,
    frame: str = '',
) -> Dict[str, Any]:
    """Per-frame ground pose: ``lidar`` if possible, else ``objects``, else ``nominal``.

    Args:
        objects: labelled objects (:func:`.kitti_io.read_label_file`), or ``None`` (no labels).
        calib: calibration (needed with ``points``).
        points: ``(N, 4)`` Velodyne scan or ``None``.
        lidar_config: see :class:`LidarGroundConfig`.
        limits: a fitted pose outside them is rejected with a warning.
        nominal_height: camera height of the ``nominal`` pose.
        frame: frame name for the warnings.

    Returns:
        The ``ground_pose`` dict (see the module docstring).
    """
    if points is not None:
        if calib is None:
            raise ValueError('estimate_ground_pose: points given without calib')
        try:
            pose = plane_to_ground_pose(
                fit_lidar_ground(points, calib, lidar_config).plane, 'lidar'
            )
        except DegeneratePlaneError as exc:
            logger.warning('frame %s: no lidar ground plane (%s); trying objects', frame, exc)
        else:
            reason = limits.violation(pose)
            if reason is None:
                return pose
            logger.warning(
                'frame %s: lidar ground plane rejected (%s); trying objects', frame, reason
            )
    if objects is not None:
        try:
            pose = plane_to_ground_pose(fit_objects_ground(objects), 'objects')
        except DegeneratePlaneError as exc:
            logger.debug('frame %s: no objects ground plane (%s); nominal pose', frame, exc)
        else:
            reason = limits.violation(pose)
            if reason is None:
                return pose
            logger.warning(
                'frame %s: objects ground plane rejected (%s); nominal pose', frame, reason
            )
    return plane_to_ground_pose([0.0, -1.0, 0.0, nominal_height], 'nominal')
