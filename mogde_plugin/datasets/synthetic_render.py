"""The renderer of a synthetic KITTI-layout frame: sky, textured ground, shaded cuboids, labels.

`render_frame` draws one scene (:mod:`~mogde_plugin.datasets.synthetic_scene`) from its camera:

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

Pure numpy + OpenCV (no mmdet3d import).
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Mapping, Sequence, Tuple

import cv2
import numpy as np

from ..geometry.camera import rotate_yaw
from .synthetic_scene import (
    OCCLUSION_LEVELS,
    SyntheticKittiConfig,
    box_corners,
    clip_polygon,
    pose_rotation,
)

__all__ = ['render_frame']

_NEAR = 0.05  # m: faces are clipped to depth >= _NEAR before projection

# The faces of a box as corner indices of `box_corners`; corner 0 -> 1 runs along a face's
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
    A = pose_rotation(pitch_deg, roll_deg)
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
        corners = box_corners(loc, dims, ry)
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
