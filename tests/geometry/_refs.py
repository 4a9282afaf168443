"""Independent numpy references for the geometry tests (written out from first principles)."""

from __future__ import annotations

import numpy as np


def rot_x(a: float) -> np.ndarray:
    """Elementary rotation about x, as written in docs/conventions.md."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Elementary rotation about y (KITTI's rotation_y convention)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Elementary rotation about z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def random_K(rng: np.random.Generator, skew: bool = True) -> np.ndarray:
    """A plausible random intrinsics matrix (optionally with a small skew)."""
    fx, fy = rng.uniform(400, 1200, size=2)
    cx, cy = rng.uniform(300, 700), rng.uniform(100, 300)
    s = rng.uniform(-3, 3) if skew else 0.0
    return np.array([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def ray_cast_depth(K: np.ndarray, A: np.ndarray, height: float, uv: np.ndarray) -> np.ndarray:
    """Depth of the ground seen at pixels uv by an explicit ray cast in the ground frame.

    The ground is y0 = height in the ground-aligned frame P0 (X_cam = A X_0). Each pixel's ray
    direction d = K^-1 (u, v, 1) is taken to P0 (A^T d), intersected with y0 = height
    parametrically (X_0 = t A^T d, t = height / (A^T d)_y), taken back (X = A X_0) and its
    camera z returned; NaN where t <= 0 (no intersection in front of the camera).
    """
    out = np.full(len(uv), np.nan)
    for i, (u, v) in enumerate(uv):
        d = np.linalg.solve(K, np.array([u, v, 1.0]))
        d0 = A.T @ d
        if d0[1] == 0:
            continue
        t = height / d0[1]
        if t <= 0:
            continue
        X = A @ (t * d0)
        out[i] = X[2]
    return out
