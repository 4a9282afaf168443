"""Strict readers for the files of the KITTI 3D object benchmark.

Pure python / numpy (no mmdet3d), so the converter, the analysis tools and the tests can use
them alike. Every reader raises a :class:`KittiFormatError` (a ``ValueError``) naming the file,
the line and what is wrong when a file is malformed, and a :class:`KittiMissingFileError`
(a ``FileNotFoundError``) naming the file when it does not exist. Nothing is silently skipped
or repaired.

File formats (KITTI object development kit, ``readme.txt``):

- ``calib/NNNNNN.txt``: one ``KEY: v1 v2 ...`` line per matrix: ``P0``..``P3`` (3x4 camera
  projections in the rectified frame), ``R0_rect`` (3x3 rectifying rotation),
  ``Tr_velo_to_cam`` (3x4, Velodyne -> unrectified camera 0), ``Tr_imu_to_velo`` (3x4).
- ``label_2/NNNNNN.txt``: one object per line, 15 fields (16 with a detection score):
  ``type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]``; ``(x, y, z)``
  is the bottom centre of the 3D box in rectified camera coordinates (metres).
- ``velodyne/NNNNNN.bin``: float32 ``(x, y, z, reflectance)`` records, Velodyne frame.
- ``planes/NNNNNN.txt``: ``# Matrix`` / ``WIDTH 4`` / ``HEIGHT 1`` / ``a b c d``, the ground
  plane ``a x + b y + c z + d = 0`` in rectified camera coordinates.
"""

from __future__ import annotations

import errno
import math
import struct
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple, Union

import numpy as np

PathLike = Union[str, Path]

__all__ = [
    'CALIB_KEYS',
    'CALIB_SHAPES',
    'KittiFormatError',
    'KittiMissingFileError',
    'check_image_size',
    'pad_to_4x4',
    'parse_label_lines',
    'read_label_collection',
    'read_calib_file',
    'read_image_size',
    'read_imageset_file',
    'read_label_file',
    'read_plane_file',
    'read_velodyne',
]

#: Shape of every matrix of a KITTI object calibration file.
CALIB_SHAPES: Dict[str, Tuple[int, int]] = {
    'P0': (3, 4),
    'P1': (3, 4),
    'P2': (3, 4),
    'P3': (3, 4),
    'R0_rect': (3, 3),
    'Tr_velo_to_cam': (3, 4),
    'Tr_imu_to_velo': (3, 4),
}
#: Keys a calibration file must contain (all of them, by default).
CALIB_KEYS: Tuple[str, ...] = tuple(CALIB_SHAPES)

_PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


class KittiFormatError(ValueError):
    """A KITTI file is malformed.

    Args:
        path: The offending file.
        problem: What is wrong, in words.
        line: 1-based line number in the file (``None`` when the problem is not on one line,
            e.g. a missing key or a truncated binary file).
    """

    def __init__(self, path: PathLike, problem: str, line: int | None = None) -> None:
        super().__init__(str(path), problem, line)
        self.path = str(path)
        self.problem = problem
        self.line = line

    def __str__(self) -> str:
        where = self.path if self.line is None else f'{self.path}, line {self.line}'
        return f'{where}: {self.problem}'


class KittiMissingFileError(FileNotFoundError):
    """A KITTI file that is needed does not exist.

    Args:
        path: The missing file.
        what: What the file was needed for (e.g. ``'calibration file'``).
    """

    def __init__(self, path: PathLike, what: str = 'file') -> None:
        super().__init__(errno.ENOENT, f'{what} not found', str(path))
        self.what = what

    def __reduce__(self) -> Tuple[Any, ...]:
        # OSError pickles as (errno, strerror, filename); rebuild from our own arguments so
        # the error survives multiprocessing workers.
        return (type(self), (self.filename, self.what))


def _check_file(path: PathLike, what: str) -> Path:
    """Return ``path`` as a Path, raising :class:`KittiMissingFileError` if it is no file."""
    path = Path(path)
    if not path.is_file():
        raise KittiMissingFileError(path, what)
    return path


def _read_lines(path: PathLike, what: str) -> List[str]:
    """Read a text file into lines (without line ends), with clear errors."""
    path = _check_file(path, what)
    try:
        text = path.read_text(encoding='ascii')
    except UnicodeDecodeError as exc:
        line = path.read_bytes()[: exc.start].count(b'\n') + 1
        raise KittiFormatError(path, f'non-ASCII byte in {what}', line) from None
    return text.splitlines()


def _parse_floats(path: Path, line: int, tokens: Sequence[str], what: str) -> List[float]:
    """Parse ``tokens`` as finite floats; any other token raises :class:`KittiFormatError`."""
    values = []
    for i, token in enumerate(tokens):
        try:
            value = float(token)
        except ValueError:
            raise KittiFormatError(
                path, f'{what}: value {i + 1} {token!r} is not a number', line
            ) from None
        if not math.isfinite(value):
            raise KittiFormatError(path, f'{what}: value {i + 1} is {token!r} (not finite)', line)
        values.append(value)
    return values


def read_calib_file(path: PathLike, required: Sequence[str] = CALIB_KEYS) -> Dict[str, np.ndarray]:
    """Read a KITTI object calibration file.

    Args:
        path: ``calib/NNNNNN.txt``.
        required: Keys that must be present (default: all of :data:`CALIB_KEYS`).

    Returns:
        dict: ``P0``..``P3`` as ``(3, 4)``, ``R0_rect`` as ``(3, 3)``, ``Tr_velo_to_cam`` and
        ``Tr_imu_to_velo`` as ``(3, 4)`` float64 arrays. Keys outside :data:`CALIB_SHAPES` are
        kept as flat float64 arrays.

    Raises:
        KittiMissingFileError: The file does not exist.
        KittiFormatError: A line is not ``KEY: numbers``, a key repeats, a value is not a
            finite number, a matrix has the wrong number of values, or a required key is
            missing.
    """
    path = Path(path)
    calib: Dict[str, np.ndarray] = {}
    for lineno, raw in enumerate(_read_lines(path, 'calibration file'), start=1):
        text = raw.strip()
        if not text:
            continue
        key, sep, rest = text.partition(':')
        key = key.strip()
        if not sep or not key or ' ' in key:
            raise KittiFormatError(path, f'expected "KEY: v1 v2 ...", got {text[:40]!r}', lineno)
        if key in calib:
            raise KittiFormatError(path, f'key {key!r} appears twice', lineno)
        values = _parse_floats(path, lineno, rest.split(), key)
        if key in CALIB_SHAPES:
            shape = CALIB_SHAPES[key]
            expected = shape[0] * shape[1]
            if len(values) != expected:
                raise KittiFormatError(
                    path, f'{key} needs {expected} values, got {len(values)}', lineno
                )
            calib[key] = np.asarray(values, dtype=np.float64).reshape(shape)
        else:
            calib[key] = np.asarray(values, dtype=np.float64)
    missing = [k for k in required if k not in calib]
    if missing:
        raise KittiFormatError(path, f'missing key(s) {", ".join(missing)}')
    return calib


def pad_to_4x4(mat: np.ndarray) -> np.ndarray:
    """A calibration matrix as the 4x4 homogeneous matrix mmdet3d stores.

    Args:
        mat: ``(3, 4)`` (projection or rigid transform) or ``(3, 3)`` (``R0_rect``).

    Returns:
        ``(4, 4)`` float64: ``mat`` in the top-left block, the rest of the identity (last row
        ``(0, 0, 0, 1)``).
    """
    mat = np.asarray(mat, dtype=np.float64)
    if mat.shape not in ((3, 3), (3, 4)):
        raise ValueError(f'pad_to_4x4: expected a (3, 3) or (3, 4) matrix, got {mat.shape}')
    out = np.eye(4, dtype=np.float64)
    out[: mat.shape[0], : mat.shape[1]] = mat
    return out


def read_label_file(path: PathLike) -> List[Dict[str, Any]]:
    """Read a KITTI object label (or detection result) file.

    Args:
        path: ``label_2/NNNNNN.txt``.

    Returns:
        list[dict]: one dict per object, in file order, with ``type`` (str), ``truncated``
        (float), ``occluded`` (int), ``alpha`` (float), ``bbox`` ``(4,)`` (x1, y1, x2, y2,
        pixels), ``dimensions`` ``(3,)`` (h, w, l, metres, KITTI order), ``location`` ``(3,)``
        (x, y, z: bottom centre, rectified camera frame), ``rotation_y`` (float, radians),
        ``line`` (1-based line number) and, for 16-field lines, ``score`` (float).
        An empty file gives ``[]``.

    Raises:
        KittiMissingFileError: The file does not exist.
        KittiFormatError: A line has neither 15 nor 16 fields, a value is not a finite number,
            ``occluded`` is not an integer in -1..3, a 2D box has x2 < x1 or y2 < y1, or an
            object other than ``DontCare`` has a non-positive dimension.
    """
    return parse_label_lines(_read_lines(path, 'label file'), path)


def parse_label_lines(lines: Sequence[str], path: PathLike) -> List[Dict[str, Any]]:
    """Parse the lines of a KITTI label file (see :func:`read_label_file` for the result).

    Args:
        lines: the file's lines, without line ends.
        path: where they come from, for the errors (a file, or ``archive.tar.gz:member``).

    Raises:
        KittiFormatError: as :func:`read_label_file`.
    """
    path = Path(path)
    objects: List[Dict[str, Any]] = []
    for lineno, raw in enumerate(lines, start=1):
        fields = raw.split()
        if not fields:
            continue
        if len(fields) not in (15, 16):
            raise KittiFormatError(
                path, f'expected 15 or 16 fields (16 with a score), got {len(fields)}', lineno
            )
        obj_type = fields[0]
        try:
            float(obj_type)
        except ValueError:
            pass
        else:
            raise KittiFormatError(path, f'field 1 (type) is a number: {obj_type!r}', lineno)
        values = _parse_floats(path, lineno, fields[1:], f'{obj_type} fields 2-{len(fields)}')
        occluded = values[1]
        if occluded != int(occluded) or not -1 <= occluded <= 3:
            raise KittiFormatError(
                path, f'occluded must be an integer in -1..3, got {fields[2]!r}', lineno
            )
        bbox = np.asarray(values[3:7], dtype=np.float64)
        if bbox[2] < bbox[0] or bbox[3] < bbox[1]:
            raise KittiFormatError(
                path, f'2D box has x2 < x1 or y2 < y1: {" ".join(fields[4:8])}', lineno
            )
        dims = np.asarray(values[7:10], dtype=np.float64)
        if obj_type != 'DontCare' and np.any(dims <= 0):
            raise KittiFormatError(
                path,
                f'{obj_type} has a non-positive dimension (h w l = {" ".join(fields[8:11])})',
                lineno,
            )
        obj: Dict[str, Any] = dict(
            type=obj_type,
            truncated=values[0],
            occluded=int(occluded),
            alpha=values[2],
            bbox=bbox,
            dimensions=dims,
            location=np.asarray(values[10:13], dtype=np.float64),
            rotation_y=values[13],
            line=lineno,
        )
        if len(fields) == 16:
            obj['score'] = values[14]
        objects.append(obj)
    return objects


def read_velodyne(path: PathLike, num_features: int = 4) -> np.ndarray:
    """Read a KITTI Velodyne scan.

    Args:
        path: ``velodyne/NNNNNN.bin``.
        num_features: float32 values per point (4 for KITTI: x, y, z, reflectance).

    Returns:
        np.ndarray: ``(N, num_features)`` float32, Velodyne frame (x forward, y left, z up).

    Raises:
        KittiMissingFileError: The file does not exist.
        KittiFormatError: The size is not a whole number of points, or a value is not finite.
    """
    path = _check_file(path, 'velodyne scan')
    record = 4 * num_features
    size = path.stat().st_size
    if size % record:
        raise KittiFormatError(
            path,
            f'size {size} bytes is not a multiple of {record} ({num_features} float32 per '
            'point): truncated or not a velodyne scan',
        )
    points = np.fromfile(path, dtype=np.float32).reshape(-1, num_features)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise KittiFormatError(
            path, f'{int(bad.sum())} point(s) with non-finite values (first: point {first})'
        )
    return points


def read_plane_file(path: PathLike) -> np.ndarray:
    """Read a KITTI ground-plane file.

    Args:
        path: ``planes/NNNNNN.txt`` (``# Matrix`` / ``WIDTH 4`` / ``HEIGHT 1`` / ``a b c d``).

    Returns:
        np.ndarray: ``(4,)`` float64 ``(a, b, c, d)`` as stored (``a x + b y + c z + d = 0``,
        rectified camera frame; KITTI files have the normal pointing up, ``b < 0``).

    Raises:
        KittiMissingFileError: The file does not exist.
        KittiFormatError: Header values other than ``WIDTH 4`` / ``HEIGHT 1``, no or several
            data lines, a data line without exactly 4 finite numbers, or a zero normal.
    """
    path = Path(path)
    plane = None
    for lineno, raw in enumerate(_read_lines(path, 'plane file'), start=1):
        text = raw.strip()
        if not text or text.startswith('#'):
            continue
        head = text.split()
        if head[0] in ('WIDTH', 'HEIGHT'):
            want = '4' if head[0] == 'WIDTH' else '1'
            if len(head) != 2 or head[1] != want:
                raise KittiFormatError(path, f'expected "{head[0]} {want}", got {text!r}', lineno)
            continue
        if plane is not None:
            raise KittiFormatError(path, 'more than one data line', lineno)
        if len(head) != 4:
            raise KittiFormatError(path, f'expected 4 values a b c d, got {len(head)}', lineno)
        plane = np.asarray(_parse_floats(path, lineno, head, 'plane'), dtype=np.float64)
        if not np.any(plane[:3]):
            raise KittiFormatError(path, 'plane normal (a, b, c) is zero', lineno)
    if plane is None:
        raise KittiFormatError(path, 'no data line "a b c d"')
    return plane


def read_image_size(path: PathLike) -> Tuple[int, int]:
    """Read an image's size from its header (the pixels are not decoded).

    PNG headers are parsed directly; other formats go through Pillow's lazy ``Image.open``.

    Args:
        path: ``image_2/NNNNNN.png``.

    Returns:
        tuple: ``(height, width)`` in pixels.

    Raises:
        KittiMissingFileError: The file does not exist.
        KittiFormatError: The header is truncated or not an image.
    """
    path = _check_file(path, 'image')
    with open(path, 'rb') as f:
        head = f.read(24)
    if head[:8] == _PNG_SIGNATURE:
        if len(head) < 24 or head[12:16] != b'IHDR':
            raise KittiFormatError(path, 'truncated PNG: no IHDR chunk after the signature')
        width, height = struct.unpack('>II', head[16:24])
    else:
        try:
            from PIL import Image, UnidentifiedImageError
        except ImportError:  # pragma: no cover - Pillow ships with mmcv
            raise KittiFormatError(path, 'not a PNG file and Pillow is not installed') from None
        try:
            with Image.open(path) as img:
                width, height = img.size
        except (UnidentifiedImageError, OSError) as exc:
            raise KittiFormatError(path, f'not a readable image ({exc})') from None
    if width <= 0 or height <= 0:
        raise KittiFormatError(path, f'image header gives size {width}x{height}')
    return int(height), int(width)


def check_image_size(
    image: PathLike,
    height: int,
    width: int,
    projection: np.ndarray | None = None,
    objects: Sequence[Dict[str, Any]] = (),
    label: PathLike | None = None,
    calib: PathLike | None = None,
    tolerance: float = 1.0,
) -> None:
    """Check that an image's size fits its camera and its labels.

    A KITTI image is refused when its size cannot be that of the image the calibration and the
    labels were made for (e.g. a resized copy):

    - the principal point ``(cx, cy) = (P[0, 2], P[1, 2])`` of its projection must lie in the
      image, ``0 <= cx <= width`` and ``0 <= cy <= height``;
    - every labelled 2D box must lie in it: KITTI clips the boxes to the image, so
      ``x2 <= width - 1`` and ``y2 <= height - 1`` (within ``tolerance`` pixels, for the
      rounding of the label files).

    Args:
        image: the image file (for the message).
        height, width: its size in pixels.
        projection: its ``(3, 4)`` (or ``(3, 3)``) camera projection, or None.
        objects: its labelled objects (:func:`read_label_file`: ``bbox``, ``line``).
        label: the label file (for the message).
        calib: the calibration file (for the message).
        tolerance: pixels a box may reach beyond ``width - 1`` / ``height - 1``.

    Raises:
        KittiFormatError: naming the image, its size and what it contradicts.
    """
    if projection is not None:
        P = np.asarray(projection, dtype=np.float64)
        cx, cy = float(P[0, 2]), float(P[1, 2])
        if not (0.0 <= cx <= width and 0.0 <= cy <= height):
            source = f' of {calib}' if calib is not None else ''
            raise KittiFormatError(
                image,
                f'the image is {width}x{height}, but the principal point{source} is '
                f'({cx:.1f}, {cy:.1f}), outside it: expected the image the calibration was '
                'made for (not a resized or cropped copy)',
            )
    for obj in objects:
        x2, y2 = (float(v) for v in obj['bbox'][2:4])
        if x2 > width - 1 + tolerance or y2 > height - 1 + tolerance:
            where = f'{label}, line {obj.get("line", "?")}' if label is not None else 'a label'
            raise KittiFormatError(
                image,
                f'the image is {width}x{height}, but {where} has a 2D box reaching '
                f'({x2:.1f}, {y2:.1f}): expected the image the labels were made for (KITTI '
                'boxes lie inside the image)',
            )


def read_imageset_file(path: PathLike) -> List[str]:
    """Read an ``ImageSets/<split>.txt`` file: one frame id (digits) per line.

    Args:
        path: ``ImageSets/train.txt`` etc.

    Returns:
        list[str]: frame ids as written (e.g. ``'000123'``), in file order; blank lines are
        allowed (an empty split gives ``[]``).

    Raises:
        KittiMissingFileError: The file does not exist.
        KittiFormatError: A line is not a single run of digits, or an id repeats.
    """
    path = Path(path)
    ids: List[str] = []
    seen: Dict[str, int] = {}
    for lineno, raw in enumerate(_read_lines(path, 'image set file'), start=1):
        text = raw.strip()
        if not text:
            continue
        if not text.isdigit():
            raise KittiFormatError(path, f'expected a frame id (digits), got {text!r}', lineno)
        if text in seen:
            raise KittiFormatError(
                path, f'frame id {text} repeats (first on line {seen[text]})', lineno
            )
        seen[text] = lineno
        ids.append(text)
    return ids


def read_label_collection(path: PathLike) -> Dict[str, List[Dict[str, Any]]]:
    """Read every KITTI label file of a folder or of a ``.tar.gz`` / ``.tgz`` archive.

    Args:
        path: a folder holding ``NNNNNN.txt`` files (directly, in ``label_2/`` or in
            ``training/label_2/``; the first of these that has any), a folder holding one
            archive of them, or the archive itself.

    Returns:
        dict frame id (file stem, e.g. ``'000123'``) -> objects (:func:`read_label_file`),
        sorted by frame id.

    Raises:
        KittiMissingFileError: ``path`` does not exist, or holds no label files.
        KittiFormatError: a malformed label file (named ``archive:member`` inside an archive).
    """
    import tarfile

    path = Path(path)
    if not path.exists():
        raise KittiMissingFileError(path, 'label folder or archive')
    archive = None
    if path.is_dir():
        for cand in (path / 'training' / 'label_2', path / 'label_2', path):
            files = sorted(cand.glob('*.txt')) if cand.is_dir() else []
            if files:
                return {f.stem: read_label_file(f) for f in files}
        archives = sorted(path.glob('*.tar.gz')) + sorted(path.glob('*.tgz'))
        if not archives:
            raise KittiMissingFileError(path, 'KITTI label files (NNNNNN.txt or a .tar.gz)')
        archive = archives[0]
    else:
        archive = path
    labels: Dict[str, List[Dict[str, Any]]] = {}
    try:
        tar = tarfile.open(archive)
    except tarfile.TarError as exc:
        raise KittiFormatError(archive, f'not a readable tar archive ({exc})') from None
    with tar:
        for member in tar:
            if not (member.isfile() and member.name.endswith('.txt')):
                continue
            where = f'{archive}:{member.name}'
            data = tar.extractfile(member).read()
            try:
                text = data.decode('ascii')
            except UnicodeDecodeError as exc:
                line = data[: exc.start].count(b'\n') + 1
                raise KittiFormatError(where, 'non-ASCII byte in label file', line) from None
            labels[Path(member.name).stem] = parse_label_lines(text.splitlines(), where)
    if not labels:
        raise KittiMissingFileError(archive, 'KITTI label files inside the archive')
    return dict(sorted(labels.items()))
