"""The demo on any image: detector + GDE on one image, then the picture of :func:`render_demo`.

`run_demo` makes the picture; `main` is the command line of ``demo/mono_det_demo.py`` over it
(`parse_args`, :data:`DEMO_HELP`). A bad input (a missing or malformed image, calibration,
config or checkpoint, an image whose size is not the calibration's, a checkpoint of another
model, a config without the keys the demo reads) stops `main` with one ``error:`` line naming
it and exit status 2 (:mod:`mogde_plugin.utils.command_line`); the picture is written under a
temporary name and moved onto ``--out`` at the end, so a failed run leaves no file there.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Optional

import numpy as np

from mogde_plugin.utils.command_line import run_command

from .drawing import render_demo
from .inputs import build_detector, check_image_camera, load_camera, load_image, prepare_sample

__all__ = ['DEMO_HELP', 'NO_WEIGHTS_NOTE', 'main', 'nominal_pose', 'parse_args', 'run_demo']

#: The demo's command-line help.
DEMO_HELP = """\
MoGDE demo on any image: 3D boxes, bird's-eye view with distances, ground depth, horizon.

    python demo/mono_det_demo.py IMAGE CONFIG [CHECKPOINT] --calib CALIB --out OUT.png

CALIB is a KITTI calib .txt (its P2) or the intrinsics "fx,fy,cx,cy" (or the 9 numbers of K, or
the 12 of a 3x4 P). Runs on CPU. Without CHECKPOINT no detector runs: the picture shows the
ground depth map and the horizon of the nominal pose, and says that detections need weights.
"""

NO_WEIGHTS_NOTE = (
    'No checkpoint given: no detections (detections need trained weights); the ground depth '
    'map and the horizon are those of the nominal pose.'
)


def nominal_pose(cfg: Any) -> dict:
    """The nominal pose of a config: zero pitch and roll, the GDE's fixed camera height.

    Args:
        cfg: mmengine Config (``model.gde.cam_height`` if set, else KITTI's 1.65 m).
    """
    gde = cfg.model.get('gde') or {}
    return dict(pitch=0.0, roll=0.0, height=float(gde.get('cam_height', 1.65)), source='nominal')


def run_demo(
    image: str | Path,
    config: str | Path,
    checkpoint: Optional[str | Path],
    calib: str,
    out: str | Path,
    score_thr: float = 0.3,
) -> dict:
    """Detect in one image and write the demo PNG.

    Args:
        image: the image file.
        config: the detector's config.
        checkpoint: its weights, or None (then no detector runs: nominal pose, no boxes).
        calib: KITTI calib ``.txt`` or intrinsics ``fx,fy,cx,cy`` (:func:`load_camera`).
        out: the PNG to write.
        score_thr: boxes below this score are not drawn.

    Returns:
        dict with ``pose`` (drawn), ``num_boxes`` and ``note``.

    Raises:
        FileNotFoundError / ValueError / KeyError: a missing or malformed image, calib, config
            or checkpoint, an image whose size contradicts the calib, a checkpoint of another
            model, a config without ``model`` (or, with a checkpoint, the test pipeline);
            each names the file and, for a config, the key.
    """
    import cv2

    from mogde_plugin.utils.atomic_output import atomic_output
    from mogde_plugin.utils.config_checks import load_config

    img = load_image(image)
    P = load_camera(calib)
    check_image_camera(image, img.shape, P)
    note, boxes, scores, labels = '', None, None, None
    if checkpoint is None:
        cfg = load_config(config, ('model',), purpose='the demo reads the GDE settings')
        pose, note = nominal_pose(cfg), NO_WEIGHTS_NOTE
        class_names: tuple = tuple(cfg.get('class_names', ()))
    else:
        import torch

        model = build_detector(config, checkpoint)
        class_names = tuple(model.dataset_meta.get('classes', ()) if model.dataset_meta else ())
        data = prepare_sample(model, image, P)
        with torch.no_grad():
            sample = model.predict(data['inputs'], data['data_samples'])[0]
        pred = sample.pred_instances_3d
        keep = pred.scores_3d > score_thr
        boxes, scores, labels = pred.bboxes_3d[keep], pred.scores_3d[keep], pred.labels_3d[keep]
        if 'pred_ground_pose' in sample:
            pose = dict(sample.pred_ground_pose, source='predicted')
        else:
            pose, note = nominal_pose(model.cfg), 'The detector has no GDE: nominal pose drawn.'
    picture = render_demo(img, P, pose, boxes, scores, labels, class_names, note)
    with atomic_output(out) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(picture[:, :, ::-1])):
            raise OSError(f'could not write {out}')
    return dict(pose=pose, num_boxes=0 if boxes is None else len(boxes), note=note)


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """Command line of the demo (``sys.argv[1:]`` when ``argv`` is None)."""
    p = argparse.ArgumentParser(
        description=DEMO_HELP, formatter_class=argparse.RawTextHelpFormatter
    )
    p.add_argument('image', help='image file (e.g. demo/data/kitti/training/image_2/000008.png)')
    p.add_argument('config', help='detector config')
    p.add_argument('checkpoint', nargs='?', default=None, help='weights (.pth); optional')
    p.add_argument('--calib', required=True, help='KITTI calib .txt, or "fx,fy,cx,cy"')
    p.add_argument('--out', required=True, help='PNG to write')
    p.add_argument('--score-thr', type=float, default=0.3, help='smallest score drawn')
    return p.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the demo of the command line ``argv`` and print what it drew; returns the exit
    status (2, with the error on one line of stderr, for a bad input: module docstring)."""
    return run_command(_main, argv)


def _main(argv: Optional[Sequence[str]]) -> int:
    """`main` without the error handling."""
    args = parse_args(argv)
    info = run_demo(args.image, args.config, args.checkpoint, args.calib, args.out, args.score_thr)
    pose = info['pose']
    print(
        f'wrote {args.out}: {info["num_boxes"]} boxes, pitch {pose["pitch"]:+.2f} deg, '
        f'roll {pose["roll"]:+.2f} deg, height {pose["height"]:.2f} m ({pose["source"]})'
    )
    if info['note']:
        print(info['note'])
    return 0
