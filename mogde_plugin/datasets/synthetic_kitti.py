"""KITTI-layout synthetic scenes: real object layouts rendered under a known camera pose.

A world we control, to test on CPU whether ground depth helps (docs/synthetic.md). Each frame
takes the objects of one real KITTI label file (all 7481 training files, DontCare dropped) and a
real P2, puts every object's bottom centre on a flat ground plane ``camera height`` below the
camera, and renders the scene from a camera with its own pitch, roll and height:

- sky (a gradient above the horizon) and a textured ground (asphalt noise, dashed lane marks,
  kerbs and verges) found per pixel by casting the pixel's ray onto the ground plane, hazier
  with distance, so the horizon and the ground's perspective are visible;
- objects as shaded, textured cuboids (per-class colours, windows, wheels and lights on cars,
  vans and trucks, heads and legs on people), back faces culled, drawn far to near (painter's
  order) with a per-pixel depth test, so occlusion is exact;
- the label of every object recomputed from the render: 2D box (the projected box clipped to
  the image), truncation (share of that box outside the image), occlusion level (share of the
  object's own pixels hidden by nearer objects: < 10 % -> 0, < 50 % -> 1, else 2); objects
  with fewer than ``min_visible_pixels`` visible pixels (hidden, outside the image, behind the
  camera) are left out.

The camera (docs/conventions.md): the rendered camera frame is the ground-aligned frame P0
rotated by ``A = R_x(pitch) R_z(roll)``; the ground is ``n . X = EL`` with ``n = A e_y``. A
label's bottom centre is ``A (x, EL, z)`` for its source ``(x, z)``; its yaw is the source yaw
carried through A (:func:`~mogde_plugin.geometry.camera.rotate_yaw`). The rendered box IS the
labelled box (upright in the camera frame, as KITTI's labels are), so the labels are exactly the
ground truth of the image; its bottom face is tilted against the ground by the pose (a corner
of a 4 m car sits 7 cm off the ground at 2 degrees).

Each frame also gets the planes file of its ground (KITTI format) and a synthetic ground scan
(``velodyne/``: points on the visible ground in front of the camera, through the source
calibration's ``Tr_velo_to_cam`` and ``R0_rect``), so that
:func:`~mogde_plugin.datasets.kitti_converter.create_kitti_infos` reads the output unchanged and
fits the frame's exact ground pose (source ``lidar``).

Determinism: frame ``i`` (its id) draws everything (source layout, textures, colours, the
standard-normal / uniform variates of its pitch and roll, its height) from
``numpy.random.default_rng([seed, i])`` and the seed's permutation of the label files; its
angles are ``pose_sigma * variate``. The same ``seed`` and ids at another ``pose_sigma``
therefore render the same scenes under a scaled pose perturbation.

Pure numpy + OpenCV (no mmdet3d import).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import cv2
import numpy as np

from ..geometry.camera import rotate_yaw
from ..geometry.pose import pose_to_plane, pose_to_rotation
from .kitti_io import (
    KittiMissingFileError,
    read_calib_file,
    read_image_size,
    read_label_collection,
)

__all__ = [
    'META_FILE',
    'OCCLUSION_LEVELS',
    'POSE_DISTRIBUTIONS',
    'SyntheticKittiConfig',
    'clip_polygon',
    'draw_pose_variates',
    'frame_pose',
    'kitti_label_line',
    'render_frame',
    'scaled_projection',
    'write_synthetic_kitti',
]

#: the file holding the generator's arguments and every frame's pose, in the output root
META_FILE = 'synthetic_meta.json'
#: occluded share thresholds of KITTI occlusion levels 0 and 1 (level 2 above the second)
OCCLUSION_LEVELS = (0.1, 0.5)
#: pitch / roll distributions: ``normal`` (std sigma, cut at 3 sigma), ``uniform`` (|x| <= sigma)
POSE_DISTRIBUTIONS = ('normal', 'uniform')
#: KITTI's image size, assumed for a calibration file without an image beside it
KITTI_IMAGE_SIZE = (1242, 375)
_NEAR = 0.05  # m: faces are clipped to depth >= _NEAR before projection

# The faces of a box as corner indices of `_box_corners`; corner 0 -> 1 runs along a face's
# bottom (or first) edge and 0 -> 3 up it. A face is drawn when its outward normal (face centre
# minus box centre) points towards the camera.
_FACES = (
    ('front', (0, 1, 5, 4)),  # +x (heading) end
    ('back', (3, 2, 6, 7)),  # -x end
    ('left', (0, 3, 7, 4)),  # +z side
    ('right', (1, 2, 6, 5)),  # -z side
    ('top', (4, 5, 6, 7)),
    ('bottom', (0, 1, 2, 3)),
)

_CLASS_STYLE = {  # base colour (BGR, 0-255) and texture kind
    'Car': ((150, 60, 40), 'vehicle'),
    'Van': ((170, 170, 160), 'vehicle'),
    'Truck': ((60, 110, 170), 'vehicle'),
    'Tram': ((40, 150, 200), 'vehicle'),
    'Pedestrian': ((60, 60, 150), 'person'),
    'Person_sitting': ((80, 120, 150), 'person'),
    'Cyclist': ((40, 160, 60), 'person'),
    'Misc': ((120, 120, 120), 'plain'),
}


@dataclass(frozen=True)
class SyntheticKittiConfig:
    """Rendering settings of one synthetic data set.

    Attributes:
        size: ``(width, height)`` of the rendered images; the source P2 is rescaled to it.
            KITTI's own size by default: the KITTI difficulty levels count objects by their
            2D box height in pixels (25 px for moderate), so at a reduced size (e.g. 640 x 192)
            they count only near objects; a detector's pipeline resizes the input anyway.
        pose_sigma: degrees; scale of the per-frame pitch and roll.
        pose_dist: one of :data:`POSE_DISTRIBUTIONS`.
        height: nominal camera height above the ground (m).
        height_sigma: std of the per-frame camera height (m, cut at 3 sigma).
        lidar_points: points of the synthetic ground scan.
        min_visible_pixels: an object with fewer visible pixels is left out of the labels.
        noise: std of the per-pixel image noise (grey levels).
    """

    size: Tuple[int, int] = (1242, 375)
    pose_sigma: float = 1.0
    pose_dist: str = 'normal'
    height: float = 1.65
    height_sigma: float = 0.03
    lidar_points: int = 1500
    min_visible_pixels: int = 4
    noise: float = 2.0

    def __post_init__(self) -> None:
        w, h = self.size
        if int(w) < 16 or int(h) < 16:
            raise ValueError(f'size must be at least 16 x 16 pixels, got {self.size}')
        if not (math.isfinite(self.pose_sigma) and self.pose_sigma >= 0):
            raise ValueError(
                f'pose_sigma must be a finite angle >= 0 degrees, got {self.pose_sigma}'
            )
        if self.pose_dist not in POSE_DISTRIBUTIONS:
            raise ValueError(
                f'pose_dist must be one of {POSE_DISTRIBUTIONS}, got {self.pose_dist!r}'
            )
        if not (0.5 <= self.height <= 5.0) or not (0 <= self.height_sigma <= 0.5):
            raise ValueError(
                f'height {self.height} m / height_sigma {self.height_sigma} m out of range '
                '(0.5-5 m / 0-0.5 m)'
            )


# --------------------------------------------------------------------------- geometry


def scaled_projection(
    P: np.ndarray, src_size: Sequence[int], dst_size: Sequence[int]
) -> np.ndarray:
    """A 3x4 projection matrix for the image resized from ``src_size`` to ``dst_size``.

    Pixel-centre convention (docs/conventions.md): ``u' = s (u + 0.5) - 0.5``.

    Args:
        P: ``(3, 4)``.
        src_size / dst_size: ``(width, height)``.

    Returns:
        ``(3, 4)`` = ``T @ P``, ``T = [[sx, 0, (sx-1)/2], [0, sy, (sy-1)/2], [0, 0, 1]]``.
    """
    sx = float(dst_size[0]) / float(src_size[0])
    sy = float(dst_size[1]) / float(src_size[1])
    T = np.array([[sx, 0.0, (sx - 1) / 2], [0.0, sy, (sy - 1) / 2], [0.0, 0.0, 1.0]])
    return T @ np.asarray(P, dtype=np.float64)


def clip_polygon(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The part of a convex polygon in the half-space ``normal . p + offset >= 0``.

    Sutherland-Hodgman against one plane (3D) or line (2D).

    Args:
        poly: ``(N, D)`` vertices in order.
        normal: ``(D,)``.
        offset: scalar.

    Returns:
        ``(M, D)`` vertices in order (``M = 0`` when nothing is left).
    """
    if len(poly) == 0:
        return poly
    dist = poly @ normal + offset
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        da, db = dist[i], dist[(i + 1) % n]
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            out.append(a + (b - a) * (da / (da - db)))
    return np.asarray(out, dtype=poly.dtype).reshape(-1, poly.shape[1])


def _box_corners(loc: np.ndarray, dims_hwl: np.ndarray, ry: float) -> np.ndarray:
    """``(8, 3)`` corners of a KITTI box: bottom 0-3, top 4-7 (0: +x +z, 1: +x -z, 2: -x -z,
    3: -x +z in the box frame; x along the heading, y down, bottom centre at ``loc``)."""
    h, w, length = dims_hwl
    x = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * length / 2
    z = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * w / 2
    y = np.array([0, 0, 0, 0, -h, -h, -h, -h], dtype=np.float64)
    c, s = math.cos(ry), math.sin(ry)
    # rotation about the camera y axis by ry: heading (cos ry, 0, -sin ry)
    xr = c * x + s * z
    zr = -s * x + c * z
    return np.stack([xr, y, zr], axis=1) + loc


def _rotation(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """``(3, 3)`` float64 ``A`` of a pose given in degrees."""
    return np.asarray(
        pose_to_rotation(np.array(math.radians(pitch_deg)), np.array(math.radians(roll_deg))),
        dtype=np.float64,
    )


def draw_pose_variates(rng: np.random.Generator) -> Dict[str, np.ndarray]:
    """The frame's pose variates of every distribution, drawn in a fixed order.

    Returns:
        dict ``normal`` (``(2,)`` standard normal, cut at +-3) and ``uniform`` (``(2,)`` in
        [-1, 1]), each for (pitch, roll); ``height`` (standard normal, cut at +-3).
    """
    normal = np.clip(rng.standard_normal(2), -3.0, 3.0)
    uniform = rng.uniform(-1.0, 1.0, 2)
    height = float(np.clip(rng.standard_normal(), -3.0, 3.0))
    return dict(normal=normal, uniform=uniform, height=np.float64(height))


def frame_pose(
    variates: Mapping[str, np.ndarray], config: SyntheticKittiConfig
) -> Tuple[float, float, float]:
    """``(pitch_deg, roll_deg, height_m)`` of a frame from its variates."""
    pitch, roll = (float(v) * config.pose_sigma for v in variates[config.pose_dist])
    height = config.height + config.height_sigma * float(variates['height'])
    return pitch, roll, height


# --------------------------------------------------------------------------- textures


def _hash_noise(ix: np.ndarray, iz: np.ndarray, salt: int) -> np.ndarray:
    """Deterministic value in [0, 1) per integer cell (a 32-bit integer hash)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iz.astype(np.int64) * 19349663) ^ (salt * 83492791)
    h &= 0xFFFFFFFF
    h ^= h >> 13
    h = (h * 1274126177) & 0xFFFFFFFF
    h ^= h >> 16
    return (h & 0xFFFF).astype(np.float32) / 65536.0


def _ground_colour(
    x: np.ndarray, z: np.ndarray, dist: np.ndarray, style: Mapping[str, Any]
) -> np.ndarray:
    """BGR colour ``(..., 3)`` float of ground points at world ``(x, z)`` seen from ``dist`` m."""
    road_half = style['road_half']
    on_road = np.abs(x - style['road_shift']) <= road_half
    fine = _hash_noise(np.floor(x / 0.25), np.floor(z / 0.25), style['salt'])
    coarse = _hash_noise(np.floor(x / 2.0), np.floor(z / 2.0), style['salt'] + 1)
    tone = 0.75 * fine + 0.25 * coarse
    road = np.asarray(style['road'], np.float32) * (0.85 + 0.3 * tone[..., None])
    verge = np.asarray(style['verge'], np.float32) * (0.7 + 0.6 * tone[..., None])
    colour = np.where(on_road[..., None], road, verge)
    # lane marks: dashed lines between lanes, solid lines at the road edges
    rel = x - style['road_shift'] + road_half
    lane = style['lane_width']
    to_mark = np.abs(((rel + lane / 2) % lane) - lane / 2)
    dashed = (to_mark < 0.075) & (((z + style['dash_phase']) % 9.0) < 3.0)
    edge = np.abs(np.abs(x - style['road_shift']) - road_half + 0.3) < 0.1
    mark = (dashed | edge) & on_road
    colour = np.where(mark[..., None], np.float32(215.0), colour)
    # far texture averages out: blend to its mean colour, then haze to the horizon colour
    mean = np.where(
        on_road[..., None],
        np.asarray(style['road'], np.float32),
        np.asarray(style['verge'], np.float32),
    )
    fade = np.clip((dist[..., None] - 25.0) / 60.0, 0.0, 1.0)
    colour = colour * (1 - fade) + mean * fade
    haze = 1.0 - np.exp(-dist[..., None] / 180.0)
    return colour * (1 - haze) + np.asarray(style['horizon'], np.float32) * haze


def _face_colour(
    kind: str, face: str, a: np.ndarray, b: np.ndarray, base: np.ndarray, shade: float
) -> np.ndarray:
    """BGR colour ``(N, 3)`` of face points at face coordinates ``(a, b)`` in [0, 1]^2
    (``b`` up the face from its bottom edge, ``a`` along it)."""
    col = np.broadcast_to(base * shade, a.shape + (3,)).astype(np.float32).copy()
    if kind == 'vehicle' and face != 'top':
        if face in ('left', 'right'):
            window = (b > 0.55) & (b < 0.9) & (a > 0.12) & (a < 0.88)
            wheel = (b < 0.28) & ((np.abs(a - 0.2) < 0.09) | (np.abs(a - 0.8) < 0.09))
            col[wheel] = 25.0
        else:
            window = (b > 0.5) & (b < 0.88) & (a > 0.08) & (a < 0.92)
            light = (b > 0.25) & (b < 0.4) & ((a < 0.18) | (a > 0.82))
            lamp = (235, 235, 225) if face == 'front' else (40, 40, 210)
            col[light] = lamp
        col[window] = np.array([70, 55, 45], np.float32) * (0.6 + 0.4 * shade)
    elif kind == 'vehicle':
        col *= 0.8
    elif kind == 'person':
        head = b > 0.84
        legs = b < 0.45
        col[head] = np.array([120, 150, 200], np.float32) * shade
        col[legs] = np.array([60, 40, 30], np.float32) * shade
    return col


# --------------------------------------------------------------------------- rendering


def _ground_style(rng: np.random.Generator) -> Dict[str, Any]:
    g = rng.uniform(80, 115)
    lanes = int(rng.integers(2, 5))
    lane_width = float(rng.uniform(3.2, 3.8))
    return dict(
        salt=int(rng.integers(0, 2**20)),
        road=(g, g * rng.uniform(0.97, 1.03), g * rng.uniform(0.97, 1.05)),
        verge=(rng.uniform(40, 70), rng.uniform(90, 130), rng.uniform(70, 110)),
        horizon=(rng.uniform(200, 235), rng.uniform(195, 225), rng.uniform(185, 215)),
        zenith=(rng.uniform(170, 220), rng.uniform(110, 150), rng.uniform(60, 100)),
        lane_width=lane_width,
        road_half=lanes * lane_width / 2,
        road_shift=float(rng.uniform(-2.0, 2.0)),
        dash_phase=float(rng.uniform(0, 9.0)),
    )


def render_frame(
    objects: Sequence[Mapping[str, Any]],
    P: np.ndarray,
    pitch_deg: float,
    roll_deg: float,
    height: float,
    rng: np.random.Generator,
    config: SyntheticKittiConfig = SyntheticKittiConfig(),
) -> Tuple[np.ndarray, List[Dict[str, Any]], np.ndarray]:
    """Render one scene and recompute its labels.

    Args:
        objects: source objects (:func:`~mogde_plugin.datasets.kitti_io.read_label_file`
            dicts); ``DontCare`` is skipped; ``location`` x and z and ``rotation_y`` are used as
            ground-aligned (P0) coordinates, the height is replaced by the ground's.
        P: ``(3, 4)`` projection matrix of the rendered image (``config.size``).
        pitch_deg, roll_deg, height: the camera's pose (docs/conventions.md).
        rng: the frame's generator (textures, colours, noise).
        config: settings.

    Returns:
        ``(image, labels, instance)``: ``image`` ``(H, W, 3)`` uint8 BGR; ``labels`` the
        visible objects, far to near, as dicts with ``type``, ``truncated``, ``occluded``,
        ``alpha``, ``bbox`` ``(4,)``, ``dimensions`` ``(3,)`` (h, w, l), ``location`` ``(3,)``,
        ``rotation_y``, ``visible_pixels``, ``occluded_share``, ``source_index`` (its line
        in the source file, 1-based); ``instance`` ``(H, W)`` int32, the index into ``labels``
        of the object seen at each pixel (-1: ground or sky).
    """
    W, H = (int(v) for v in config.size)
    P = np.asarray(P, dtype=np.float64)
    K = P[:, :3]
    Kinv = np.linalg.inv(K)
    centre = -(Kinv @ P[:, 3])  # camera centre in the rectified frame
    A = _rotation(pitch_deg, roll_deg)
    normal = A[:, 1]  # ground normal, pointing down

    us, vs = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = np.stack([us, vs, np.ones_like(us)], axis=-1) @ Kinv.T  # (H, W, 3), z = 1

    # --- sky and ground
    style = _ground_style(rng)
    dot = rays @ normal
    s_ground = (height - normal @ centre) / np.where(dot > 1e-9, dot, np.nan)
    ground = np.isfinite(s_ground) & (s_ground > 0)
    image = np.empty((H, W, 3), np.float32)
    # sky: horizon colour at the horizon, zenith colour higher up (by the ray's elevation)
    up = -dot / np.linalg.norm(rays, axis=-1)
    t = np.clip(up / 0.25, 0.0, 1.0)[..., None]
    image[:] = (
        np.asarray(style['horizon'], np.float32) * (1 - t)
        + np.asarray(style['zenith'], np.float32) * t
    )
    if ground.any():
        pts = centre + s_ground[ground][:, None] * rays[ground]  # rectified frame
        world = pts @ A  # A^T X: ground-aligned frame
        dist = np.linalg.norm(pts - centre, axis=1)
        image[ground] = _ground_colour(world[:, 0], world[:, 2], dist, style)

    # --- objects
    sun = A @ np.array([-0.4, -0.8, 0.45])
    sun /= np.linalg.norm(sun)
    items = []
    for idx, obj in enumerate(objects):
        if obj['type'] == 'DontCare':
            continue
        x0, _, z0 = (float(v) for v in obj['location'])
        loc = A @ np.array([x0, height, z0])
        ry = float(rotate_yaw(np.array([float(obj['rotation_y'])]), A)[0])
        items.append((float(np.linalg.norm(loc - centre)), idx, obj, loc, ry))
    items.sort(key=lambda it: -it[0])  # far to near

    zbuf = np.full((H, W), np.inf)
    instance = np.full((H, W), -1, np.int32)
    drawn = []
    for _, idx, obj, loc, ry in items:
        dims = np.asarray(obj['dimensions'], dtype=np.float64)
        corners = _box_corners(loc, dims, ry)
        box_centre = corners.mean(axis=0)
        kind_base, kind = _CLASS_STYLE.get(obj['type'], _CLASS_STYLE['Misc'])
        base = np.clip(np.asarray(kind_base, np.float32) * rng.uniform(0.6, 1.4, 3), 10, 245)
        silhouette = np.zeros((H, W), bool)
        extent = []  # projected vertices of every near-clipped face (the full 2D extent)
        for face, ids in _FACES:
            quad = corners[list(ids)]
            fc = quad.mean(axis=0)
            out_normal = fc - box_centre
            out_normal /= np.linalg.norm(out_normal)
            if out_normal @ (fc - centre) >= 0:  # back face
                continue
            # depth along the optical axis of the projected point: (P [X; 1])_z
            clipped = clip_polygon(quad, P[2, :3], float(P[2, 3]) - _NEAR)
            if len(clipped) < 3:
                continue
            proj = np.c_[clipped, np.ones(len(clipped))] @ P.T
            uv = proj[:, :2] / proj[:, 2:3]
            extent.append(uv)
            # clip to the image (a margin keeps fillPoly's fixed-point coordinates small)
            for nrm, off in (((1, 0), 1.0), ((-1, 0), W), ((0, 1), 1.0), ((0, -1), H)):
                uv = clip_polygon(uv, np.array(nrm, np.float64), off)
            if len(uv) < 3:
                continue
            x1, y1 = np.floor(uv.min(axis=0)).astype(int)
            x2, y2 = np.ceil(uv.max(axis=0)).astype(int)
            x1, y1, x2, y2 = max(x1, 0), max(y1, 0), min(x2, W - 1), min(y2, H - 1)
            if x2 < x1 or y2 < y1:
                continue
            mask = np.zeros((y2 - y1 + 1, x2 - x1 + 1), np.uint8)
            cv2.fillPoly(mask, [np.round((uv - [x1, y1]) * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
            rows, cols = np.nonzero(mask)
            if len(rows) == 0:
                continue
            rows, cols = rows + y1, cols + x1
            d = rays[rows, cols]
            s = (out_normal @ (fc - centre)) / (d @ out_normal)  # ray parameter (= depth - c_z)
            silhouette[rows, cols] = True
            near = s < zbuf[rows, cols]
            if not near.any():
                continue
            rows, cols, s, d = rows[near], cols[near], s[near], d[near]
            hit = centre + s[:, None] * d
            e_a = quad[1] - quad[0]
            e_b = quad[3] - quad[0]  # up the face for the sides and ends (see _FACES)
            a = np.clip((hit - quad[0]) @ e_a / (e_a @ e_a), 0, 1)
            b = np.clip((hit - quad[0]) @ e_b / (e_b @ e_b), 0, 1)
            shade = 0.45 + 0.55 * max(0.0, float(-(out_normal @ sun)))
            image[rows, cols] = _face_colour(kind, face, a, b, base, shade)
            zbuf[rows, cols] = s
            instance[rows, cols] = len(drawn)
        drawn.append(
            dict(obj=obj, idx=idx, loc=loc, ry=ry, dims=dims, extent=extent, sil=silhouette)
        )

    if config.noise > 0:
        image += rng.normal(0.0, config.noise, image.shape).astype(np.float32)
    image = np.clip(np.round(image), 0, 255).astype(np.uint8)

    labels: List[Dict[str, Any]] = []
    remap = np.full(len(drawn) + 1, -1, np.int32)
    for k, item in enumerate(drawn):
        visible = int((instance == k).sum())
        own = int(item['sil'].sum())
        if visible < config.min_visible_pixels or not item['extent']:
            continue
        pts = np.concatenate(item['extent'])
        fx1, fy1 = pts.min(axis=0)
        fx2, fy2 = pts.max(axis=0)
        bx1, by1 = max(fx1, 0.0), max(fy1, 0.0)
        bx2, by2 = min(fx2, W - 1.0), min(fy2, H - 1.0)
        full_area = max(fx2 - fx1, 1e-9) * max(fy2 - fy1, 1e-9)
        in_area = max(bx2 - bx1, 0.0) * max(by2 - by1, 0.0)
        share = 1.0 - visible / max(own, 1)
        occluded = int(np.searchsorted(OCCLUSION_LEVELS, share, side='right'))
        loc = item['loc']
        alpha = item['ry'] - math.atan2(loc[0], loc[2])
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        remap[k] = len(labels)
        labels.append(
            dict(
                type=item['obj']['type'],
                truncated=float(np.clip(1.0 - in_area / full_area, 0.0, 1.0)),
                occluded=occluded,
                alpha=alpha,
                bbox=np.array([bx1, by1, bx2, by2]),
                dimensions=item['dims'].copy(),
                location=loc.copy(),
                rotation_y=item['ry'],
                visible_pixels=visible,
                occluded_share=share,
                source_index=int(item['obj'].get('line', item['idx'] + 1)),
            )
        )
    return image, labels, remap[instance]


def kitti_label_line(label: Mapping[str, Any]) -> str:
    """One KITTI label line (15 fields, 2 decimals as the official files)."""
    h, w, length = label['dimensions']
    x, y, z = label['location']
    x1, y1, x2, y2 = label['bbox']
    return (
        f'{label["type"]} {label["truncated"]:.2f} {label["occluded"]:d} {label["alpha"]:.2f} '
        f'{x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} {h:.2f} {w:.2f} {length:.2f} '
        f'{x:.2f} {y:.2f} {z:.2f} {label["rotation_y"]:.2f}'
    )


# --------------------------------------------------------------------------- writing


def _matrix_line(name: str, mat: np.ndarray) -> str:
    return f'{name}: ' + ' '.join(f'{v:.12e}' for v in np.asarray(mat).reshape(-1))


def _ground_scan(
    rng: np.random.Generator, A: np.ndarray, height: float, calib: Mapping[str, np.ndarray], n: int
) -> np.ndarray:
    """``(n, 4)`` float32 Velodyne points on the ground ahead (x in +-20 m, z in 3-40 m of the
    ground-aligned frame), in the source calibration's Velodyne frame, reflectance 0.5."""
    ground = np.stack(
        [rng.uniform(-20.0, 20.0, n), np.full(n, height), rng.uniform(3.0, 40.0, n)], axis=1
    )
    rect = ground @ A.T
    R0 = np.eye(4)
    R0[:3, :3] = calib['R0_rect']
    tr = np.eye(4)
    tr[:3, :4] = calib['Tr_velo_to_cam']
    rect_from_velo = R0 @ tr
    velo = np.c_[rect, np.ones(n)] @ np.linalg.inv(rect_from_velo).T
    return np.c_[velo[:, :3], np.full(n, 0.5)].astype(np.float32)


_CTX: Dict[str, Any] = {}


def _set_context(ctx: Dict[str, Any]) -> None:
    _CTX.clear()
    _CTX.update(ctx)


def _render_task(frame_id: int) -> Dict[str, Any]:
    return _write_frame(frame_id, **_CTX)


def _write_frame(
    frame_id: int,
    out: str,
    seed: int,
    source_ids: Sequence[str],
    labels: Mapping[str, List[Dict[str, Any]]],
    calib: Mapping[str, np.ndarray],
    P_all: Mapping[str, np.ndarray],
    config: SyntheticKittiConfig,
) -> Dict[str, Any]:
    rng = np.random.default_rng([seed, frame_id])
    variates = draw_pose_variates(rng)
    pitch, roll, height = frame_pose(variates, config)
    source = source_ids[frame_id % len(source_ids)]
    image, objs, _ = render_frame(labels[source], P_all['P2'], pitch, roll, height, rng, config)
    name = f'{frame_id:06d}'
    base = Path(out) / 'training'
    cv2.imwrite(str(base / 'image_2' / f'{name}.png'), image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    (base / 'label_2' / f'{name}.txt').write_text(''.join(kitti_label_line(o) + '\n' for o in objs))
    lines = [_matrix_line(k, P_all[k]) for k in ('P0', 'P1', 'P2', 'P3')]
    lines += [_matrix_line(k, calib[k]) for k in ('R0_rect', 'Tr_velo_to_cam', 'Tr_imu_to_velo')]
    (base / 'calib' / f'{name}.txt').write_text('\n'.join(lines) + '\n')
    A = _rotation(pitch, roll)
    plane = pose_to_plane(
        np.array(math.radians(pitch)), np.array(math.radians(roll)), np.array(height)
    )
    (base / 'planes' / f'{name}.txt').write_text(
        '# Matrix\nWIDTH 4\nHEIGHT 1\n' + ' '.join(f'{v:.6e}' for v in plane) + '\n'
    )
    _ground_scan(rng, A, height, calib, config.lidar_points).tofile(
        base / 'velodyne' / f'{name}.bin'
    )
    return dict(
        id=name,
        source=source,
        pitch=pitch,
        roll=roll,
        height=height,
        num_objects=len(objs),
        num_source_objects=sum(o['type'] != 'DontCare' for o in labels[source]),
    )


def write_synthetic_kitti(
    out: str | os.PathLike,
    num: int,
    seed: int = 0,
    *,
    first: int = 0,
    val_fraction: float = 0.2,
    pose_sigma: float = 1.0,
    pose_dist: str = 'normal',
    size: Sequence[int] = (1242, 375),
    label_dir: Optional[str | os.PathLike] = None,
    calib_file: Optional[str | os.PathLike] = None,
    workers: int = 1,
    progress: bool = True,
    config: Optional[SyntheticKittiConfig] = None,
) -> Dict[str, Any]:
    """Render a KITTI-format synthetic data set (see the module docstring).

    Writes ``out/training/{image_2,label_2,calib,planes,velodyne}/NNNNNN.*`` for the frame ids
    ``first .. first + num - 1``, ``out/ImageSets/{train,val,trainval}.txt`` (the last
    ``round(num * val_fraction)`` frames are ``val``; an empty list is not written) and
    ``out/synthetic_meta.json`` (the arguments, the source files and each frame's pose).

    Args:
        out: output KITTI root (created; existing frame files are overwritten).
        num: number of frames.
        seed: seed of the layout permutation and of every frame's generator.
        first: id of the first frame (frames of another range use other layouts).
        val_fraction: share of the frames listed in ``val.txt``.
        pose_sigma / pose_dist / size: see :class:`SyntheticKittiConfig`.
        label_dir: the KITTI label files (folder or archive,
            :func:`~mogde_plugin.datasets.kitti_io.read_label_collection`); default: the
            resolver's ``kitti_labels`` (all 7481), else the labels of its KITTI root.
        calib_file: the calibration whose P2 (rescaled to ``size``), R0_rect and Velodyne
            transform every frame uses; default: frame 000008 of the resolver's KITTI root.
        workers: processes (1: serial).
        progress: show a progress bar.
        config: every setting at once (overrides ``pose_sigma``, ``pose_dist``, ``size``).

    Returns:
        The meta dict written to ``out/synthetic_meta.json``.

    Raises:
        ValueError: ``num < 1``, ``first < 0``, a bad ``val_fraction`` or setting.
        KittiMissingFileError / KittiFormatError: missing or malformed labels or calibration.
    """
    from ..utils import data_paths

    if num < 1 or first < 0:
        raise ValueError(f'need num >= 1 and first >= 0, got num={num}, first={first}')
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError(f'val_fraction must be in [0, 1], got {val_fraction}')
    if config is None:
        config = SyntheticKittiConfig(
            size=(int(size[0]), int(size[1])), pose_sigma=float(pose_sigma), pose_dist=pose_dist
        )
    if label_dir is None:
        label_dir = data_paths.kitti_labels_dir() or (
            data_paths.kitti_root() / 'training' / 'label_2'
        )
    if calib_file is None:
        calib_file = data_paths.kitti_root() / 'training' / 'calib' / '000008.txt'
    calib_file = Path(calib_file)
    labels = read_label_collection(label_dir)
    calib = read_calib_file(calib_file)
    image = calib_file.parent.parent / 'image_2' / f'{calib_file.stem}.png'
    if image.is_file():
        src_h, src_w = read_image_size(image)
        src_size = (src_w, src_h)
    else:
        src_size = KITTI_IMAGE_SIZE
    P_all = {
        k: scaled_projection(calib[k], src_size, config.size) for k in ('P0', 'P1', 'P2', 'P3')
    }
    ordered = sorted(labels)
    source_ids = [ordered[i] for i in np.random.default_rng(seed).permutation(len(ordered))]
    if not any(any(o['type'] != 'DontCare' for o in labels[s]) for s in source_ids):
        raise KittiMissingFileError(label_dir, 'label files with at least one object')

    out = Path(out)
    for sub in ('image_2', 'label_2', 'calib', 'planes', 'velodyne'):
        (out / 'training' / sub).mkdir(parents=True, exist_ok=True)
    used = {source_ids[i % len(source_ids)] for i in range(first, first + num)}
    ctx = dict(
        out=str(out),
        seed=int(seed),
        source_ids=source_ids,
        labels={k: labels[k] for k in used},
        calib=calib,
        P_all=P_all,
        config=config,
    )
    ids = list(range(first, first + num))
    if workers > 1:
        from multiprocessing import get_context

        method = 'fork' if os.name == 'posix' else 'spawn'
        with get_context(method).Pool(workers, _set_context, (ctx,)) as pool:
            frames = _with_progress(pool.imap(_render_task, ids, chunksize=8), num, progress)
    else:
        _set_context(ctx)
        frames = _with_progress(map(_render_task, ids), num, progress)

    num_val = int(round(num * val_fraction))
    names = [f'{i:06d}' for i in ids]
    splits = dict(train=names[: num - num_val], val=names[num - num_val :], trainval=names)
    (out / 'ImageSets').mkdir(exist_ok=True)
    for split, listing in splits.items():
        path = out / 'ImageSets' / f'{split}.txt'
        if listing:
            path.write_text(''.join(f'{n}\n' for n in listing))
        elif path.exists():
            path.unlink()
    meta = dict(
        generator='mogde_plugin.datasets.synthetic_kitti',
        num=int(num),
        seed=int(seed),
        first=int(first),
        val_fraction=float(val_fraction),
        config=dict(asdict(config), size=list(config.size)),
        label_dir=os.path.basename(os.path.normpath(str(label_dir))),
        calib_file=calib_file.name,
        source_image_size=list(src_size),
        splits={k: len(v) for k, v in splits.items()},
        frames=frames,
    )
    (out / META_FILE).write_text(json.dumps(meta, indent=1) + '\n')
    return meta


def _with_progress(it, total: int, progress: bool) -> List[Dict[str, Any]]:
    if not progress:
        return list(it)
    from mmengine.utils import ProgressBar

    bar = ProgressBar(total)
    done = []
    for item in it:
        done.append(item)
        bar.update()
    return done
