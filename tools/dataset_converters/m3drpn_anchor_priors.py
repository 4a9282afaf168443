"""Anchor priors of the M3D-RPN-style head from KITTI training labels or infos.

Computes the 36 anchor shapes (12 heights x 3 ratios, in units of the image height), each
anchor's 3D priors (mean z, w, h, l, alpha of the objects matched to it) and the statistics of
the regression targets, over the objects of ``--classes`` whose 2D height is at least
``--min-height`` image heights and whose visibility is at least ``--min-visibility``, and
writes them as a JSON config fragment for ``_base_``
(``mogde_plugin.models.cores.m3drpn.anchor_coder`` describes the fields). M3D-RPN's objects,
from KITTI label files (a folder or a ``.tar.gz`` of them)::

    python tools/dataset_converters/m3drpn_anchor_priors.py --labels <label folder or archive> \
        --min-visibility 0.65 --out projects/M3DRPN/configs/m3drpn_anchor-priors.json

Label files carry no image size and no calibration: every frame takes ``--image-size`` and
the P2 of ``--calib`` (a folder of KITTI calib files, one per frame), or without it the P2 of
KITTI frame 000000. ``--split`` limits the frames to those of an ``ImageSets`` file. From
training infos (each frame's own image size and P2)::

    python tools/dataset_converters/m3drpn_anchor_priors.py \
        --infos data/kitti/kitti_infos_train.pkl --out <fragment.json>

Without ``--labels`` or ``--infos`` it reads ``kitti_infos_train.pkl`` in the KITTI root of
``mogde_plugin.utils.data_paths`` (kitti_mini, else the embedded frames). Without ``--out`` it
prints the table and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path

import numpy as np

from mogde_plugin.datasets.kitti_io import (
    read_calib_file,
    read_imageset_file,
    read_label_collection,
)
from mogde_plugin.models.cores.m3drpn.anchor_coder import (
    anchor_statistics,
    frame_objects,
    label_frame_objects,
)
from mogde_plugin.utils.data_paths import kitti_root

DEFAULT_CLASSES = ('Pedestrian', 'Cyclist', 'Car')
FRAGMENT_KEY = 'm3drpn_anchor_priors'
#: KITTI's usual image size (width, height); the label-file route's default for every frame
DEFAULT_IMAGE_SIZE = (1242, 375)
#: P2 of KITTI training frame 000000, the label-file route's default for every frame
DEFAULT_P2 = np.array(
    [
        [721.5377, 0.0, 609.5593, 44.85728],
        [0.0, 721.5377, 172.854, 0.2163791],
        [0.0, 0.0, 1.0, 0.002745884],
    ]
)


def dump_fragment(stats: dict) -> str:
    """``{"m3drpn_anchor_priors": stats}`` as JSON, one field (and one anchor) per line."""

    def fmt(v):
        if isinstance(v, float):
            return float(f'{v:.6g}')
        return [fmt(x) for x in v] if isinstance(v, list) else v

    lines = []
    for key, value in stats.items():
        value = fmt(value)
        if isinstance(value, list) and value and isinstance(value[0], list):
            rows = ',\n    '.join(json.dumps(r) for r in value)
            lines.append(f'  {json.dumps(key)}: [\n    {rows}\n  ]')
        else:
            lines.append(f'  {json.dumps(key)}: {json.dumps(value)}')
    return '{' + json.dumps(FRAGMENT_KEY) + ': {\n' + ',\n'.join(lines) + '\n}}\n'


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        '--labels', type=Path, default=None, help='KITTI label files: a folder or a .tar.gz'
    )
    source.add_argument(
        '--infos',
        type=Path,
        default=None,
        help='training infos (mmdet3d v2 KITTI format; default: kitti_infos_train.pkl in '
        f'{kitti_root()})',
    )
    parser.add_argument('--calib', type=Path, default=None, help='with --labels: calib folder')
    parser.add_argument(
        '--image-size',
        type=int,
        nargs=2,
        metavar=('W', 'H'),
        default=list(DEFAULT_IMAGE_SIZE),
        help="with --labels: every frame's image size (default: %(default)s)",
    )
    parser.add_argument('--split', type=Path, default=None, help='with --labels: ImageSets file')
    parser.add_argument('--classes', nargs='+', default=list(DEFAULT_CLASSES))
    parser.add_argument('--min-height', type=float, default=0.0625, help="M3D-RPN's min_gt_h")
    parser.add_argument(
        '--min-visibility',
        type=float,
        default=0.0,
        help="smallest visibility of a KITTI occlusion state (M3D-RPN's min_gt_vis: 0.65; "
        'default %(default)s: every object)',
    )
    parser.add_argument('--img-height', type=int, default=512, help='network input height')
    parser.add_argument('--stride', type=int, default=16, help='feature stride of the head')
    parser.add_argument('--out', type=Path, default=None, help='JSON fragment to write')
    parser.add_argument(
        '--source',
        default=None,
        help="recorded as the fragment's source (default: the input's name and frame count)",
    )
    args = parser.parse_args(argv)
    if args.labels is None and (args.calib or args.split):
        parser.error('--calib and --split go with --labels')
    return args


def frames_from_labels(args: argparse.Namespace) -> tuple[list[dict], str]:
    """The frames of ``--labels`` (and the source text)."""
    labels = read_label_collection(args.labels)
    if args.split is not None:
        ids = read_imageset_file(args.split)
        missing = [i for i in ids if i not in labels]
        if missing:
            raise SystemExit(f'{args.split}: frames {missing[:5]} have no label file')
        labels = {i: labels[i] for i in ids}
    width, height = args.image_size
    frames = []
    for frame_id, objects in labels.items():
        if args.calib is not None:
            P2 = read_calib_file(args.calib / f'{frame_id}.txt', required=('P2',))['P2']
        else:
            P2 = DEFAULT_P2
        frames.append(label_frame_objects(objects, args.classes, P2, (height, width)))
    calib = 'their calib files' if args.calib is not None else 'the P2 of frame 000000'
    split = f', split {args.split.name}' if args.split is not None else ''
    source = (
        f'{args.labels.name}: {len(frames)} KITTI label files{split}, image {width}x{height} '
        f'and {calib} for every frame'
    )
    return frames, source


def frames_from_infos(path: Path, classes: list[str]) -> tuple[list[dict], str]:
    """The frames of an info file (and the source text)."""
    if not path.is_file():
        raise SystemExit(
            f'{path}: no such info file; write it with '
            'tools/dataset_converters/create_kitti_infos.py (or pass --infos / --labels)'
        )
    with open(path, 'rb') as f:
        infos = pickle.load(f)
    if not isinstance(infos, dict) or 'data_list' not in infos or 'metainfo' not in infos:
        raise SystemExit(f'{path}: not an mmdet3d v2 info file (no metainfo / data_list)')
    categories = infos['metainfo'].get('categories', {})
    unknown = [c for c in classes if c not in categories]
    if unknown:
        raise SystemExit(f'{path}: classes {unknown} not in its categories {categories}')
    ids = [categories[c] for c in classes]
    frames = [frame_objects(info, ids) for info in infos['data_list']]
    return frames, f'{path.name} ({len(frames)} frames)'


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.labels is not None:
        frames, source = frames_from_labels(args)
    else:
        frames, source = frames_from_infos(
            args.infos or kitti_root() / 'kitti_infos_train.pkl', args.classes
        )
    stats = anchor_statistics(
        frames,
        min_height=args.min_height,
        min_visibility=args.min_visibility,
        img_height=args.img_height,
        stride=args.stride,
    )
    stats['classes'] = list(args.classes)
    stats['min_height'] = args.min_height
    stats['min_visibility'] = args.min_visibility
    stats['source'] = args.source or source

    print(
        f'{stats["num_objects"]} objects in {len(frames)} frames, '
        f'{stats["num_foreground_anchors"]} foreground anchors'
    )
    print(' a   w/H    h/H   objs     z      w      h      l   alpha')
    for a, ((w, h), prior, n) in enumerate(zip(stats['sizes'], stats['priors'], stats['counts'])):
        print(f'{a:2d} {w:.3f} {h:.3f} {n:6d} ' + ' '.join(f'{v:6.2f}' for v in prior))
    print('target means', ' '.join(f'{v:.3f}' for v in stats['target_means']))
    print('target stds ', ' '.join(f'{v:.3f}' for v in stats['target_stds']))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(dump_fragment(stats))
        print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
