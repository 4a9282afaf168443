"""Anchor priors from real KITTI infos against a brute force over the label files; frames read
from label files (by hand, and against the infos); the coder; the anchor-priors command, from
infos and from label files (against a brute force)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT
from mmengine.config import Config

from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.datasets.kitti_io import (
    parse_label_lines,
    read_calib_file,
    read_image_size,
    read_imageset_file,
    read_label_file,
)
from mogde_plugin.models.cores.m3drpn.anchor_coder import (
    MoGDEM3DRPNAnchorCoder,
    anchor_statistics,
    frame_objects,
    label_frame_objects,
)
from mogde_plugin.models.cores.m3drpn.anchors import anchor_sizes
from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
CLASSES = ('Pedestrian', 'Cyclist', 'Car')  # label ids 0, 1, 2 of the infos


@pytest.fixture(scope='module')
def infos(tmp_path_factory) -> dict:
    """Training infos of the KITTI root (kitti_mini, else the embedded frames)."""
    root = tmp_path_factory.mktemp('kitti')
    for sub in ('training', 'ImageSets'):
        (root / sub).symlink_to(KITTI_ROOT / sub)
    out = tmp_path_factory.mktemp('infos')
    paths = create_kitti_infos(root, out, splits=['train'], progress=False)
    import pickle

    with open(paths['train'], 'rb') as f:
        return dict(pickle.load(f), path=paths['train'])


def test_priors_equal_brute_force_over_label_files(infos: dict) -> None:
    frames = [frame_objects(i, [0, 1, 2]) for i in infos['data_list']]
    stats = anchor_statistics(frames)
    sizes = anchor_sizes().numpy()
    buckets = [[] for _ in sizes]
    ids = read_imageset_file(KITTI_ROOT / 'ImageSets' / 'train.txt')
    for fid in ids:  # brute force from the label files and image sizes
        height, width = read_image_size(KITTI_ROOT / 'training' / 'image_2' / f'{fid}.png')
        for o in read_label_file(KITTI_ROOT / 'training' / 'label_2' / f'{fid}.txt'):
            if o['type'] not in CLASSES:
                continue
            x1, y1, x2, y2 = o['bbox']
            w, h = (x2 - x1) / height, (y2 - y1) / height
            if h < 0.0625:
                continue
            ious = []
            for aw, ah in sizes:
                inter = min(w, aw) * min(h, ah)
                ious.append(inter / (w * h + aw * ah - inter))
            if max(ious) > 0.2:
                hh, ww, ll = o['dimensions']
                buckets[int(np.argmax(ious))].append([o['location'][2], ww, hh, ll, o['alpha']])
    counts = np.array([len(b) for b in buckets])
    assert stats['counts'] == counts.tolist() and counts.sum() > 30
    priors = np.array(stats['priors'])
    for a, bucket in enumerate(buckets):
        if bucket:
            ref = np.mean(bucket, axis=0)
            # depth: the infos' homogeneous depth (z + P2's 3 mm offset); alpha: the labels'
            # rounded angle against ours from ry and the position
            assert np.allclose(priors[a, 1:4], ref[1:4], atol=1e-6)
            assert abs(priors[a, 0] - ref[0]) < 0.01 and abs(priors[a, 4] - ref[4]) < 0.05
    used = counts > 0
    for a in np.flatnonzero(~used):  # an unused anchor borrows a used anchor's priors
        assert any(np.allclose(priors[a], priors[b]) for b in np.flatnonzero(used))
    assert len(stats['target_means']) == len(stats['target_stds']) == 11
    assert all(s > 0 for s in stats['target_stds'])


def _fragment() -> dict:
    sizes = anchor_sizes()
    return dict(
        sizes=sizes.tolist(),
        priors=[[20.0, 1.6, 1.5, 3.9, 0.0]] * len(sizes),
        target_means=[0.1] * 11,
        target_stds=[0.5] * 11,
    )


def test_coder_normalised_round_trip_and_validation() -> None:
    coder = MoGDEM3DRPNAnchorCoder(_fragment(), stride=16)
    anchors, priors = coder.grid(3, 4, 192.0)
    assert anchors.shape == (3 * 4 * 36, 4) and priors.shape == (3 * 4 * 36, 5)
    torch.manual_seed(0)
    deltas = torch.randn(len(anchors), 11)
    decoded = coder.decode(anchors, priors, deltas)
    assert torch.allclose(coder.encode(anchors, priors, *decoded), deltas, atol=1e-4)
    bad = _fragment()
    del bad['target_stds']
    with pytest.raises(KeyError, match='target_stds'):
        MoGDEM3DRPNAnchorCoder(bad)
    bad = dict(_fragment(), priors=[[1.0] * 5] * 3)
    with pytest.raises(ValueError, match='priors has shape'):
        MoGDEM3DRPNAnchorCoder(bad)


def test_command_writes_a_config_fragment(infos: dict, tmp_path: Path) -> None:
    out = tmp_path / 'priors.json'
    subprocess.run(
        [
            sys.executable,
            str(REPO / 'tools/dataset_converters/m3drpn_anchor_priors.py'),
            '--infos',
            str(infos['path']),
            '--out',
            str(out),
        ],
        check=True,
        capture_output=True,
        cwd=tmp_path,
    )
    cfg_file = tmp_path / 'cfg.py'
    cfg_file.write_text(
        "_base_ = ['./priors.json']\nn = len(_base_.m3drpn_anchor_priors['sizes'])\n"
    )
    cfg = Config.fromfile(str(cfg_file))
    assert cfg.n == 36
    written = json.loads(out.read_text())['m3drpn_anchor_priors']
    frames = [frame_objects(i, [0, 1, 2]) for i in infos['data_list']]
    assert np.allclose(written['priors'], anchor_statistics(frames)['priors'])
    MoGDEM3DRPNAnchorCoder(written)  # usable as is


def test_label_frame_objects_by_hand() -> None:
    line = 'Car 0.00 1 -1.57 600.0 150.0 700.0 250.0 1.5 1.6 4.0 1.0 1.7 20.0 0.0'
    objects = parse_label_lines(
        [line, 'DontCare -1 -1 -10 0 0 1 1 -1 -1 -1 -1000 -1000 -1000 -10'], 'x'
    )
    P = np.array([[700.0, 0, 600, 0], [0, 700.0, 180, 0], [0, 0, 1, 0]])
    f = label_frame_objects(objects, CLASSES, P, (375, 1242))
    # gravity centre (1, 1.7 - 1.5 / 2, 20): u = 700 / 20 + 600, v = 700 * 0.95 / 20 + 180
    assert np.allclose(f['centers_2d'], [[635.0, 213.25]]) and np.allclose(f['depths'], [20.0])
    assert np.allclose(f['dims'], [[4.0, 1.5, 1.6]])  # (l, h, w)
    assert np.allclose(f['alphas'], [-np.arctan2(1.0, 20.0)])
    assert f['labels'].tolist() == [2] and f['occluded'].tolist() == [1]
    assert np.allclose(f['boxes_2d'], [[600, 150, 700, 250]]) and f['img_shape'].tolist() == [
        375,
        1242,
    ]


def test_label_frames_equal_info_frames(infos: dict) -> None:
    """A frame read from its label and calib files equals the same frame read from its info."""
    for info in infos['data_list']:
        fid = f'{info["sample_idx"]:06d}'
        objects = read_label_file(KITTI_ROOT / 'training' / 'label_2' / f'{fid}.txt')
        P2 = read_calib_file(KITTI_ROOT / 'training' / 'calib' / f'{fid}.txt')['P2']
        cam = info['images']['CAM2']
        ours = label_frame_objects(objects, CLASSES, P2, (cam['height'], cam['width']))
        ref = frame_objects(info, [0, 1, 2])
        for key in ('img_shape', 'boxes_2d', 'dims', 'labels', 'occluded'):
            assert np.allclose(ours[key], ref[key]), (fid, key)
        for key in ('centers_2d', 'depths', 'alphas'):
            assert np.allclose(ours[key], ref[key], atol=1e-4), (fid, key)


def test_command_from_label_files_equals_brute_force(tmp_path: Path) -> None:
    """The command on label files (every frame 1242x375, its own P2, the training split,
    M3D-RPN's min_gt_vis) against per-anchor buckets of the label objects by hand."""
    out = tmp_path / 'priors.json'
    split = KITTI_ROOT / 'ImageSets' / 'train.txt'
    args = ['--labels', str(KITTI_ROOT / 'training' / 'label_2'), '--split', str(split)]
    args += ['--calib', str(KITTI_ROOT / 'training' / 'calib'), '--min-visibility', '0.65']
    script = REPO / 'tools/dataset_converters/m3drpn_anchor_priors.py'
    subprocess.run(
        [sys.executable, str(script), *args, '--out', str(out)], check=True, capture_output=True
    )
    written = json.loads(out.read_text())['m3drpn_anchor_priors']
    sizes = anchor_sizes().numpy()
    buckets = [[] for _ in sizes]
    ids = read_imageset_file(split)
    for fid in ids:
        for o in read_label_file(KITTI_ROOT / 'training' / 'label_2' / f'{fid}.txt'):
            x1, y1, x2, y2 = o['bbox']
            w, h = (x2 - x1) / 375, (y2 - y1) / 375
            # the classes; visibility 1 / 0.66 (occlusion 0, 1) >= 0.65; 32 of 512 px high
            if o['type'] not in CLASSES or o['occluded'] > 1 or h < 0.0625:
                continue
            ious = [
                min(w, aw) * min(h, ah) / (w * h + aw * ah - min(w, aw) * min(h, ah))
                for aw, ah in sizes
            ]
            if max(ious) > 0.2:
                hh, ww, ll = o['dimensions']
                buckets[int(np.argmax(ious))].append([ww, hh, ll])
    assert written['counts'] == [len(b) for b in buckets] and sum(written['counts']) > 20
    assert written['num_frames'] == len(ids) and written['min_visibility'] == 0.65
    for a, bucket in enumerate(buckets):
        if bucket:
            assert np.allclose(written['priors'][a][1:4], np.mean(bucket, axis=0), atol=1e-5)
    MoGDEM3DRPNAnchorCoder(written)  # usable as is
