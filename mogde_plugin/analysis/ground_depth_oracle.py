"""Ground-depth prior at the true ground-contact pixel of KITTI Car labels (docs/ground_depth.md).

For every Car label (``location`` = bottom centre in rectified camera coordinates) the bottom
centre is projected into the image with the frame's 3x3 K, the ground depth of that pixel is
computed with :func:`~mogde_plugin.geometry.ground_depth.ground_depth_at` through the same K,
and compared with the label's true depth z: the relative error ``|z_hat - z| / z``, for

* ``nominal``: the fixed pose (zero pitch and roll, camera height :data:`NOMINAL_HEIGHT`);
* ``plane``: a per-frame ground plane ``y = c0 + c1 z + c2 x`` fitted by ordinary least squares
  to the bottom centres of the frame's OTHER Car labels (leave-one-out, at least
  :data:`MIN_OTHERS` of them), turned into (pitch, roll, height) by ``plane_to_pose``.

A ray that misses the ground in front of the camera (``z_hat = inf``) is an infinite error and
stays in the median. The summary keeps the labels whose bottom centre is more than
:data:`MIN_BELOW_CAMERA` m below the camera and reports per depth bin ``[lo, hi)`` the median
(numpy's, mean of the two middle values) of each error. Projection and back-projection share
K, so the result does not depend on K.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from mogde_plugin.datasets.kitti_io import read_calib_file, read_label_collection
from mogde_plugin.geometry.camera import project_points
from mogde_plugin.geometry.ground_depth import ground_depth_at
from mogde_plugin.geometry.plane import DegeneratePlaneError, fit_plane_lstsq
from mogde_plugin.geometry.pose import ground_normal, plane_to_pose, pose_to_plane

#: Camera height of the fixed pose, metres.
NOMINAL_HEIGHT = 1.65
#: A label counts only if its bottom centre is this far below the camera (y > 0.3 m).
MIN_BELOW_CAMERA = 0.3
#: A leave-one-out plane needs at least this many other Car labels in the frame.
MIN_OTHERS = 3
#: Depth bins ``[lo, hi)`` of the summary, metres.
BINS = ((0, 10), (10, 20), (20, 30), (30, 40), (40, 50), (50, 80))
#: P2 of KITTI object training frame 000000 (the stand-in when no calib file is given).
KITTI_P2_000000 = np.array(
    [
        [7.215377e02, 0.0, 6.095593e02, 4.485728e01],
        [0.0, 7.215377e02, 1.728540e02, 2.163791e-01],
        [0.0, 0.0, 1.0, 2.745884e-03],
    ]
)


def car_bottom_centres(objects: Sequence[dict]) -> np.ndarray:
    """The ``(M, 3)`` bottom centres of the ``Car`` objects of one label file.

    Args:
        objects: what :func:`mogde_plugin.datasets.kitti_io.read_label_file` returns (dicts
            with ``type`` and ``location``).
    """
    locs = [o['location'] for o in objects if o['type'] == 'Car']
    return np.asarray(locs, dtype=np.float64).reshape(-1, 3)


def leave_one_out_planes(frames: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """For every bottom centre, the ground plane fitted to the OTHER ones of its frame.

    One batched ``fit_plane_lstsq(method='vertical')``: each label is a batch entry holding its
    frame's bottom centres (padded to the largest frame) with weight 1 for the other labels and
    0 for itself and the padding. A label whose others are collinear in (x, z) gets no plane.

    Args:
        frames: per frame, the ``(M_f, 3)`` Car bottom centres.

    Returns:
        ``planes (L, 4)`` (KITTI sign, unit normal, NaN where none) and ``ok (L,)`` bool,
        L = all labels in frame order.
    """
    sizes = np.array([len(f) for f in frames], dtype=int)
    total, width = int(sizes.sum()), int(sizes.max(initial=0))
    planes = np.full((total, 4), np.nan)
    ok = np.repeat(sizes - 1 >= MIN_OTHERS, sizes)
    if not ok.any():
        return planes, ok
    pts = np.zeros((total, width, 3))
    wts = np.zeros((total, width))
    row = 0
    for f in frames:
        m = len(f)
        pts[row : row + m, :m] = f
        wts[row : row + m, :m] = 1.0 - np.eye(m)
        row += m
    idx = np.flatnonzero(ok)
    try:
        planes[idx] = fit_plane_lstsq(pts[idx], wts[idx], method='vertical')
    except DegeneratePlaneError:  # some label's others are collinear: fit one by one
        for i in idx:
            try:
                planes[i] = fit_plane_lstsq(pts[i], wts[i], method='vertical')
            except DegeneratePlaneError:
                ok[i] = False
    return planes, ok


def relative_depth_errors(
    loc: np.ndarray, K: np.ndarray, plane: np.ndarray, has_plane: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Relative ground-depth error at each label's bottom-centre pixel.

    Args:
        loc: ``(L, 3)`` bottom centres (camera frame, z > 0).
        K: ``(L, 3, 3)`` intrinsics of each label's frame.
        plane: ``(L, 4)`` per-label ground plane (KITTI sign), ignored where not ``has_plane``.
        has_plane: ``(L,)`` bool.

    Returns:
        ``(nominal, plane)``, each ``(L,)``: ``|z_hat - z| / z`` with the fixed pose and with
        the label's plane (``inf`` where the ray misses the ground; NaN for the plane error
        where there is no plane).
    """
    loc_t = torch.as_tensor(np.asarray(loc, dtype=np.float64))
    K_t = torch.as_tensor(np.asarray(K, dtype=np.float64))
    has = torch.as_tensor(np.asarray(has_plane, dtype=bool))
    z = loc_t[:, 2]
    uv = project_points(K_t, loc_t[:, None, :])[0]  # (L, 1, 2)

    zero = torch.zeros_like(z)
    z_nom = ground_depth_at(K_t, ground_normal(zero, zero), NOMINAL_HEIGHT, uv)[:, 0]
    err_nom = (z_nom - z).abs() / z

    level = pose_to_plane(0.0, 0.0, 1.0).to(loc_t)  # stand-in where there is no plane
    pl = torch.where(has[:, None], torch.as_tensor(np.asarray(plane, dtype=np.float64)), level)
    pitch, roll, height = plane_to_pose(pl)
    z_pl = ground_depth_at(K_t, ground_normal(pitch, roll), height, uv)[:, 0]
    err_pl = torch.where(has, (z_pl - z).abs() / z, torch.full_like(z, float('nan')))
    return err_nom.numpy(), err_pl.numpy()


def binned_medians(
    z: np.ndarray,
    errors: np.ndarray,
    keep: np.ndarray,
    bins: Sequence[tuple[float, float]] = BINS,
) -> list[tuple[int, float | None]]:
    """Per depth bin ``[lo, hi)``: how many kept labels fall in it and their median error.

    Args:
        z: ``(L,)`` depths.
        errors: ``(L,)`` errors (``inf`` counts; a NaN entry must not be kept).
        keep: ``(L,)`` bool, the labels that count.
        bins: ``(lo, hi)`` pairs.

    Returns:
        ``[(n, median or None when n == 0), ...]``, one per bin.

    Raises:
        ValueError: a kept label has a NaN error, or the shapes differ.
    """
    z, errors, keep = np.asarray(z), np.asarray(errors), np.asarray(keep, dtype=bool)
    if not (z.shape == errors.shape == keep.shape) or z.ndim != 1:
        raise ValueError(
            f'z, errors, keep must be (L,) alike, got {z.shape}, {errors.shape}, {keep.shape}'
        )
    if np.isnan(errors[keep]).any():
        raise ValueError('a kept label has a NaN error')
    out = []
    for lo, hi in bins:
        sel = keep & (z >= lo) & (z < hi)
        n = int(sel.sum())
        out.append((n, float(np.median(errors[sel])) if n else None))
    return out


def oracle_table(loc: np.ndarray, K: np.ndarray, plane: np.ndarray, has_plane: np.ndarray) -> dict:
    """The per-bin summary (docs/reports/ground_depth.md) of :func:`relative_depth_errors`.

    Args: as :func:`relative_depth_errors`.

    Returns:
        ``{'bins': [{'lo', 'hi', 'n', 'nominal', 'plane', 'n_plane'}, ...], 'n_cars', 'n_kept'}``:
        ``n`` kept labels per bin and their median fixed-pose error, ``n_plane`` of them with a
        plane and their median plane error.
    """
    loc = np.asarray(loc, dtype=np.float64)
    has = np.asarray(has_plane, dtype=bool)
    err_nom, err_pl = relative_depth_errors(loc, K, plane, has)
    z = loc[:, 2]
    kept = loc[:, 1] > MIN_BELOW_CAMERA
    nominal = binned_medians(z, err_nom, kept)
    with_plane = binned_medians(z, err_pl, kept & has)
    rows = [
        dict(lo=lo, hi=hi, n=n, nominal=med, plane=med_pl, n_plane=n_pl)
        for (lo, hi), (n, med), (n_pl, med_pl) in zip(BINS, nominal, with_plane)
    ]
    return dict(bins=rows, n_cars=int(len(z)), n_kept=int(kept.sum()))


# --------------------------------------------------------------------------- files


def read_p2(path: Path) -> np.ndarray:
    """``P2`` (3, 4) of a KITTI calib file (``read_calib_file``; only P2 is required)."""
    return read_calib_file(path, required=('P2',))['P2']


def collect(
    label_dir: Path, calib: Optional[Path], calib_dir: Optional[Path]
) -> dict[str, np.ndarray]:
    """Every Car label of a label folder with its K and its leave-one-out ground plane.

    Args:
        label_dir: a folder of ``NNNNNN.txt`` label files, or one holding a ``.tar.gz`` /
            ``.tgz`` archive of them (read by
            :func:`~mogde_plugin.datasets.kitti_io.read_label_collection`).
        calib: one KITTI calib file whose P2 every frame uses (None: `KITTI_P2_000000`).
        calib_dir: per-frame calib files ``NNNNNN.txt`` instead.

    Returns:
        dict of arrays over all Car labels: ``loc (L, 3)``, ``K (L, 3, 3)``,
        ``plane (L, 4)`` (NaN where no plane), ``has_plane (L,)`` bool.

    Raises:
        FileNotFoundError: ``label_dir`` is not a directory; no label files in it.
        KittiFormatError / KittiMissingFileError: a malformed or missing label / calib file
            (an archive member named ``archive:member``).
        ValueError: no Car label at all.
    """
    label_dir = Path(label_dir)
    if not label_dir.is_dir():
        raise FileNotFoundError(f'--label-dir {label_dir}: not a directory')
    fixed = read_p2(calib) if calib is not None else KITTI_P2_000000
    frames, Ks = [], []
    for frame, objects in read_label_collection(label_dir).items():
        loc = car_bottom_centres(objects)
        if not len(loc):
            continue
        P2 = read_p2(Path(calib_dir) / f'{frame}.txt') if calib_dir is not None else fixed
        frames.append(loc)
        Ks.append(np.repeat(P2[None, :, :3], len(loc), axis=0))
    if not frames:
        raise ValueError(f'--label-dir {label_dir}: no Car labels found')
    planes, ok = leave_one_out_planes(frames)
    return dict(loc=np.concatenate(frames), K=np.concatenate(Ks), plane=planes, has_plane=ok)


def format_table(table: dict) -> str:
    """Markdown table of `oracle_table`'s result, with the label counts below it."""

    def f(x: Optional[float]) -> str:
        return '-' if x is None else f'{x:.3f}'

    lines = [
        '| depth (m) | cars | fixed pose, EL = 1.65 | per-frame plane from the other cars |'
        ' cars with >= 3 others |',
        '|---|---|---|---|---|',
    ]
    for r in table['bins']:
        lines.append(
            f'| {r["lo"]}-{r["hi"]} | {r["n"]} | {f(r["nominal"])} | {f(r["plane"])} '
            f'| {r["n_plane"]} |'
        )
    in_bins = sum(r['n'] for r in table['bins'])
    lines.append(
        f'\nCar labels: {table["n_cars"]}; {table["n_kept"]} with the bottom centre more than '
        f'{MIN_BELOW_CAMERA} m below the camera (y > {MIN_BELOW_CAMERA}), {in_bins} of them in '
        f'{BINS[0][0]}-{BINS[-1][1]} m.'
    )
    return '\n'.join(lines)
