"""Ground-depth prior at the true ground-contact pixel of KITTI Car labels (DESIGN.md section 7).

For every ``Car`` label (KITTI label_2 format; ``location`` is the bottom centre in rectified
camera coordinates) the bottom centre is projected into the image, the ground depth of that
pixel is computed with the geometry library (``ground_depth_at``), and compared with the
label's true depth z. Reported per depth bin: the median relative error ``|z_hat - z| / z`` of

* ``nominal``: the fixed pose (zero pitch and roll, camera height 1.65 m).
* ``plane``: a per-frame ground plane ``y = c0 + c1 z + c2 x`` fitted by least squares
  (``fit_plane_lstsq(method='vertical')``) to the bottom centres of the frame's OTHER Car labels
  (leave-one-out), where at least 3 exist; the plane is turned into (pitch, roll, height) by
  ``plane_to_pose``.

A ground ray that misses the plane in front of the camera (``z_hat = inf``) counts as an
infinite error, i.e. it stays in the median.

Projection: a label's bottom centre X is projected with the 3x3 K of the frame's P2,
``uv = proj(K, X)``, and the ground depth is read at uv through the same K, so the result does
not depend on K at all (another K changes the medians by ~1e-15). Projecting with the full P2
``P2 [X; 1]`` instead (its last column is camera 2's small offset from the reference camera)
changes each median by at most 0.0005. Without calibration files the P2 of KITTI training frame
000000 is used (f = 721.5377, c = (609.5593, 172.854)).

Which labels: the table's labels are the Car labels whose bottom centre is more than 0.3 m below
the camera (``y > 0.3``; 190 of the 28,742 KITTI training Cars are not, among them 5 with
y = 0.30 exactly) and whose z lies in a bin ``[lo, hi)``; ``n`` counts them. The ``plane`` median
is over those of them with at least 3 other Cars in the frame (``n_plane``); the plane is fitted
to ALL other Car labels of the frame (whatever their y). This reproduces DESIGN.md section 7.

Usage::

    python tools/analysis/ground_depth_oracle.py --label-dir ../shared/kitti_labels [--json]
    python tools/analysis/ground_depth_oracle.py --label-dir data/kitti/training/label_2 \
        --calib-dir data/kitti/training/calib

``--label-dir`` is a directory of ``NNNNNN.txt`` label files, or one holding a ``.tar.gz`` /
``.tgz`` archive of them (unpacked to a temporary directory; every ``*.txt`` member is a label
file). Files are read with ``mogde_plugin.datasets.kitti_io`` (strict: a malformed file raises
an error naming it).
"""

from __future__ import annotations

import argparse
import json
import sys
import tarfile
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from mogde_plugin.datasets.kitti_io import (  # noqa: E402
    KittiFormatError,
    read_calib_file,
    read_label_file,
)
from mogde_plugin.geometry.camera import project_points  # noqa: E402
from mogde_plugin.geometry.ground_depth import ground_depth_at  # noqa: E402
from mogde_plugin.geometry.plane import DegeneratePlaneError, fit_plane_lstsq  # noqa: E402
from mogde_plugin.geometry.pose import ground_normal, plane_to_pose, pose_to_plane  # noqa: E402

#: P2 of KITTI object training frame 000000 (the stand-in when no calib file is given).
KITTI_P2_000000 = np.array(
    [
        [7.215377e02, 0.0, 6.095593e02, 4.485728e01],
        [0.0, 7.215377e02, 1.728540e02, 2.163791e-01],
        [0.0, 0.0, 1.0, 2.745884e-03],
    ]
)
NOMINAL_HEIGHT = 1.65
MIN_BELOW_CAMERA = 0.3
MIN_OTHERS = 3
BINS = ((0, 10), (10, 20), (20, 30), (30, 40), (40, 50), (50, 80))


# --------------------------------------------------------------------------------------------
def car_bottom_centres(objects: list[dict]) -> np.ndarray:
    """``(M, 3)`` locations (bottom centres) of the ``Car`` objects of ``read_label_file``."""
    locs = [o['location'] for o in objects if o['type'] == 'Car']
    return np.asarray(locs, dtype=np.float64).reshape(-1, 3)


def read_p2(path: Path) -> np.ndarray:
    """``P2`` (3, 4) of a KITTI calib file (``read_calib_file``; only P2 is required)."""
    return read_calib_file(path, required=('P2',))['P2']


@contextmanager
def label_files(label_dir: Path) -> Iterator[list[tuple[str, Path, str]]]:
    """The label files of ``label_dir`` as ``(frame_id, path, name for messages)``, sorted.

    A directory without ``*.txt`` files but with ``.tar.gz`` / ``.tgz`` archives is unpacked
    into a temporary directory for the duration of the context.

    Raises:
        FileNotFoundError: not a directory, or neither label files nor an archive in it.
    """
    if not label_dir.is_dir():
        raise FileNotFoundError(f'--label-dir {label_dir}: not a directory')
    files = sorted(label_dir.glob('*.txt'))
    if files:
        yield [(f.stem, f, str(f)) for f in files]
        return
    archives = sorted(label_dir.glob('*.tar.gz')) + sorted(label_dir.glob('*.tgz'))
    if not archives:
        raise FileNotFoundError(f'--label-dir {label_dir}: no *.txt label files and no .tar.gz')
    with tempfile.TemporaryDirectory() as tmp:
        out = []
        for k, archive in enumerate(archives):
            dest = Path(tmp) / str(k)
            with tarfile.open(archive, 'r:gz') as tar:
                members = [m for m in tar.getmembers() if m.isfile() and m.name.endswith('.txt')]
                tar.extractall(dest, members=members, filter='data')
            out += [(Path(m.name).stem, dest / m.name, f'{archive}:{m.name}') for m in members]
        yield sorted(out)


def leave_one_out_planes(frames: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """For every bottom centre, the ground plane fitted to the OTHER ones of its frame.

    ``fit_plane_lstsq(method='vertical')`` (ordinary least squares ``y = c0 + c1 z + c2 x``)
    on all labels at once: each label is one batch entry holding its frame's bottom centres
    (padded to the largest frame) with weight 1 for the other labels and 0 for itself and the
    padding. A label whose others are collinear in (x, z) gets no plane.

    Args:
        frames: per frame, the ``(M_f, 3)`` Car bottom centres.

    Returns:
        (planes ``(L, 4)`` KITTI sign, NaN where no plane; ok ``(L,)`` bool), L = all labels.
    """
    sizes = np.array([len(f) for f in frames])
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


def collect(label_dir: Path, calib: Path | None, calib_dir: Path | None) -> dict[str, np.ndarray]:
    """Gather every Car label with its K and its leave-one-out ground plane.

    Returns:
        dict of arrays over all Car labels: ``loc (L, 3)``, ``K (L, 3, 3)``,
        ``plane (L, 4)`` (NaN where no plane), ``has_plane (L,)`` bool.

    Raises:
        KittiFormatError / KittiMissingFileError: a malformed or missing label / calib file.
        ValueError: no Car label at all.
    """
    fixed = read_p2(calib) if calib is not None else KITTI_P2_000000
    frames, Ks = [], []
    with label_files(label_dir) as files:
        for frame, path, name in files:
            try:
                loc = car_bottom_centres(read_label_file(path))
            except KittiFormatError as err:  # name the archive member, not the temporary copy
                raise KittiFormatError(name, err.problem, err.line) from None
            if not len(loc):
                continue
            P2 = read_p2(calib_dir / f'{frame}.txt') if calib_dir is not None else fixed
            frames.append(loc)
            Ks.append(np.repeat(P2[None, :, :3], len(loc), axis=0))
    if not frames:
        raise ValueError(f'--label-dir {label_dir}: no Car labels found')
    planes, ok = leave_one_out_planes(frames)
    return dict(loc=np.concatenate(frames), K=np.concatenate(Ks), plane=planes, has_plane=ok)


def oracle_table(data: dict[str, np.ndarray]) -> dict:
    """Per-bin medians of the relative ground-depth error (see module docstring).

    Returns:
        ``{'bins': [{'lo', 'hi', 'n', 'nominal', 'plane', 'n_plane'}, ...], 'n_cars', 'n_kept'}``.
    """
    loc = torch.from_numpy(data['loc'])
    K = torch.from_numpy(data['K'])
    z = loc[:, 2]
    # Pixel of each bottom centre (same K as the back-projection below).
    uv = project_points(K, loc[:, None, :])[0]  # (M, 1, 2)

    zero = torch.zeros_like(z)
    z_nom = ground_depth_at(K, ground_normal(zero, zero), NOMINAL_HEIGHT, uv)[:, 0]
    err_nom = (z_nom - z).abs() / z

    has = torch.from_numpy(data['has_plane'])
    plane = torch.where(has[:, None], torch.from_numpy(data['plane']), pose_to_plane(0.0, 0.0, 1.0))
    pitch, roll, height = plane_to_pose(plane)
    z_pl = ground_depth_at(K, ground_normal(pitch, roll), height, uv)[:, 0]
    err_pl = (z_pl - z).abs() / z

    kept = loc[:, 1] > MIN_BELOW_CAMERA  # the table's labels: bottom > 0.3 m below the camera

    def med(x: torch.Tensor) -> float | None:
        # numpy's median (mean of the two middle values), not torch's lower median.
        return float(np.median(x.numpy())) if x.numel() else None

    rows = []
    for lo, hi in BINS:
        sel = kept & (z >= lo) & (z < hi)
        rows.append(
            dict(
                lo=lo,
                hi=hi,
                n=int(sel.sum()),
                nominal=med(err_nom[sel]),
                plane=med(err_pl[sel & has]),
                n_plane=int((sel & has).sum()),
            )
        )
    return dict(bins=rows, n_cars=int(len(z)), n_kept=int(kept.sum()))


def format_table(table: dict) -> str:
    """Markdown table of :func:`oracle_table`'s result."""

    def f(x: float | None) -> str:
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


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--label-dir', type=Path, required=True, help='label_2 dir (or .tar.gz)')
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--calib', type=Path, help='one KITTI calib file whose P2 all frames use')
    group.add_argument('--calib-dir', type=Path, help='per-frame calib dir (NNNNNN.txt)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    table = oracle_table(collect(args.label_dir, args.calib, args.calib_dir))
    print(json.dumps(table) if args.json else format_table(table))
    return 0


if __name__ == '__main__':
    sys.exit(main())
