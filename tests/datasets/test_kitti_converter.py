"""KITTI info conversion on real KITTI frames, checked against the label files, mmdet3d's
own converter (tools/ shipped in mmdet3d's ``.mim``), KittiDataset with the stock mono3d
pipeline, KittiMetric, and broken copies of the files.

Everything but the LiDAR cases runs on five of the embedded frames (no LiDAR: their ground
poses come from the labelled objects); the comparison with mmdet3d's converter and the LiDAR
ground planes need kitti_mini's scans and planes files.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Dict

import cv2
import mmdet3d
import mmengine
import numpy as np
import pytest
from data_helpers import EMBEDDED, KITTI_MINI, requires_kitti_mini
from mmdet3d.registry import DATASETS, METRICS
from mmdet3d.structures import Box3DMode
from mmdet3d.utils import register_all_modules
from mmengine.config import Config

from mogde_plugin.datasets.kitti_converter import create_kitti_infos, get_frame_info
from mogde_plugin.datasets.kitti_io import (
    KittiFormatError,
    KittiMissingFileError,
    read_calib_file,
)

MINI = KITTI_MINI
REPO = Path(__file__).resolve().parents[2]
MIM = Path(mmdet3d.__file__).parent / '.mim'
#: embedded frames (no LiDAR: every ground pose from the labelled objects)
TRAIN_IDS = ['000008', '000021', '000032']
VAL_IDS = ['000036', '000038']
#: objects of each frame's label file, counted by hand from its first column:
#: (not DontCare, Car, Pedestrian, Cyclist); 000021 also has a Van, 000032 four, 000038 one
LABEL_COUNTS = {
    '000008': (6, 6, 0, 0),
    '000021': (8, 6, 0, 1),
    '000032': (10, 6, 0, 0),
    '000036': (7, 7, 0, 0),
    '000038': (12, 11, 0, 0),
}
#: kitti_mini frames with LiDAR and a planes file (000008: 6 cars; 000217: 5 cars, 2 cyclists)
LIDAR_TRAIN_IDS, LIDAR_VAL_IDS = ['000008'], ['000217']
DIRS = {'image_2': 'png', 'calib': 'txt', 'label_2': 'txt', 'velodyne': 'bin', 'planes': 'txt'}


def _make_root(
    root: Path, train: list[str], val: list[str], copy: bool = False, source: Path | None = None
) -> Path:
    """A KITTI root of symlinks (or copies) to the files of ``source`` (default the embedded
    frames), with ImageSets."""
    source = EMBEDDED if source is None else source
    for sub, ext in DIRS.items():
        (root / 'training' / sub).mkdir(parents=True, exist_ok=True)
        for frame in train + val:
            src = source / 'training' / sub / f'{frame}.{ext}'
            if src.is_file():
                dst = root / 'training' / sub / src.name
                shutil.copy(src, dst) if copy else dst.symlink_to(src)
    (root / 'ImageSets').mkdir(exist_ok=True)
    (root / 'ImageSets' / 'train.txt').write_text('\n'.join(train) + '\n')
    (root / 'ImageSets' / 'val.txt').write_text('\n'.join(val) + '\n')
    return root


def _label_lines(frame: str, source: Path = EMBEDDED) -> list[list[str]]:
    text = (source / 'training' / 'label_2' / f'{frame}.txt').read_text()
    return [ln.split() for ln in text.splitlines() if ln.strip()]


@pytest.fixture(scope='module')
def converted(tmp_path_factory: pytest.TempPathFactory) -> Dict[str, Any]:
    register_all_modules()
    root = _make_root(tmp_path_factory.mktemp('kitti'), TRAIN_IDS, VAL_IDS)
    out = root / 'infos'
    written = create_kitti_infos(root, out, progress=False)
    return dict(root=root, written=written, **{s: mmengine.load(p) for s, p in written.items()})


@pytest.fixture(scope='module')
def converted_lidar(tmp_path_factory: pytest.TempPathFactory) -> Dict[str, Any]:
    """kitti_mini's 000008 (train) and 000217 (val) with their LiDAR scans, converted."""
    root = _make_root(
        tmp_path_factory.mktemp('kitti_lidar'), LIDAR_TRAIN_IDS, LIDAR_VAL_IDS, source=MINI
    )
    written = create_kitti_infos(root, root / 'infos', progress=False)
    return dict(root=root, written=written, **{s: mmengine.load(p) for s, p in written.items()})


def _by_frame(converted: Dict[str, Any]) -> Dict[str, dict]:
    return {f'{i["sample_idx"]:06d}': i for i in converted['trainval']['data_list']}


def test_splits_and_metainfo(converted: Dict[str, Any]) -> None:
    assert set(converted['written']) == {'train', 'val', 'trainval'}
    ids = lambda s: [f'{i["sample_idx"]:06d}' for i in converted[s]['data_list']]  # noqa: E731
    assert ids('train') == TRAIN_IDS and ids('val') == VAL_IDS
    assert ids('trainval') == TRAIN_IDS + VAL_IDS  # no trainval.txt: train + val, as mmdet3d
    meta = converted['train']['metainfo']
    assert meta['dataset'] == 'kitti' and meta['info_version'] == '1.1'
    assert meta['categories']['Car'] == 2 and meta['categories']['DontCare'] == -1


def test_instances_equal_label_files(converted: Dict[str, Any]) -> None:
    for frame, info in _by_frame(converted).items():
        lines = _label_lines(frame)
        assert len(info['instances']) == len(lines)
        for inst, f in zip(info['instances'], lines):
            h, w, length = map(float, f[8:11])
            x, y, z, ry = map(float, f[11:15])
            assert inst['bbox_3d'] == [x, y, z, length, h, w, ry]  # camera frame, l h w
            assert inst['bbox'] == [float(v) for v in f[4:8]]
            assert inst['truncated'] == float(f[1]) and inst['occluded'] == int(f[2])
            assert inst['alpha'] == float(f[3])
            if f[0] == 'DontCare':
                assert inst['bbox_label'] == -1
            else:
                assert inst['bbox_label'] == inst['bbox_label_3d'] >= 0
            assert inst['num_lidar_pts'] == -1  # no LiDAR scan
            # projected gravity centre, by hand: P2 @ (x, y - h/2, z, 1)
            p2 = np.array(info['images']['CAM2']['cam2img'])
            uvw = p2[:3] @ np.array([x, y - h / 2, z, 1.0])
            if f[0] != 'DontCare':
                np.testing.assert_allclose(inst['center_2d'], uvw[:2] / uvw[2], rtol=1e-6)
                assert inst['depth'] == pytest.approx(uvw[2], rel=1e-6)


def test_cam_instances_and_image_size(converted: Dict[str, Any]) -> None:
    for frame, info in _by_frame(converted).items():
        cam = info['images']['CAM2']
        img = cv2.imread(str(EMBEDDED / 'training' / 'image_2' / f'{frame}.png'))
        assert (cam['height'], cam['width']) == img.shape[:2]
        assert cam['img_path'] == f'{frame}.png'
        cars = [c for c in info['cam_instances']['CAM2'] if c['bbox_label'] == 2]
        assert len(cars) == LABEL_COUNTS[frame][1]
        assert len(info['cam_instances']['CAM2']) == LABEL_COUNTS[frame][0]
        care = [f for f in _label_lines(frame) if f[0] != 'DontCare']
        assert len(info['cam_instances']['CAM2']) == len(care)  # all in front of the camera


def test_lidar2cam_maps_label_centres_back(converted: Dict[str, Any]) -> None:
    """KittiDataset's LiDAR-frame boxes, taken back with lidar2cam, give the labels again."""
    for frame, info in _by_frame(converted).items():
        calib = read_calib_file(EMBEDDED / 'training' / 'calib' / f'{frame}.txt')
        rect = np.eye(4)
        rect[:3, :3] = calib['R0_rect']
        velo = np.eye(4)
        velo[:3] = calib['Tr_velo_to_cam']
        np.testing.assert_allclose(info['images']['CAM2']['lidar2cam'], rect @ velo, atol=1e-6)
    ds = DATASETS.build(
        dict(
            type='KittiDataset',
            data_root=str(converted['root']),
            ann_file=str(converted['written']['trainval']),
            data_prefix=dict(img='training/image_2'),
            modality=dict(use_lidar=False, use_camera=True),
            load_type='fov_image_based',
            box_type_3d='LiDAR',
            test_mode=True,
        )
    )
    for i in range(len(ds)):
        info = ds.get_data_info(i)
        frame = Path(info['img_path']).stem
        lidar = info['eval_ann_info']['gt_bboxes_3d']
        lidar2cam = np.array(info['lidar2cam'])
        labels = [f for f in _label_lines(frame) if f[0] != 'DontCare']  # file order is kept
        # bottom centres in the LiDAR frame -> camera frame, by hand
        bottoms = lidar.bottom_center.numpy().astype(np.float64)
        cam_pts = bottoms @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]
        np.testing.assert_allclose(cam_pts, [list(map(float, f[11:14])) for f in labels], atol=1e-4)
        back = lidar.convert_to(Box3DMode.CAM, lidar2cam).tensor.numpy()
        lhw = [[float(f[10]), float(f[8]), float(f[9])] for f in labels]
        np.testing.assert_allclose(back[:, 3:6], lhw, atol=1e-5)
        np.testing.assert_allclose(back[:, 6], [float(f[14]) for f in labels], atol=1e-4)


def _stock_mono3d(converted: Dict[str, Any], split: str, train: bool) -> Any:
    cfg = Config.fromfile(str(MIM / 'configs/_base_/datasets/kitti-mono3d.py'))
    dcfg = (cfg.train_dataloader if train else cfg.val_dataloader).dataset
    dcfg.data_root = str(converted['root'])
    dcfg.ann_file = str(converted['written'][split])
    return DATASETS.build(dcfg)


def test_stock_mono3d_pipeline_loads(converted: Dict[str, Any]) -> None:
    ds = _stock_mono3d(converted, 'trainval', train=True)
    assert len(ds) == 5
    for i in range(len(ds)):
        sample = ds[i]['data_samples']
        frame = Path(sample.img_path).stem
        labels = sample.gt_instances_3d.labels_3d.tolist()
        _, n_car, n_ped, n_cyc = LABEL_COUNTS[frame]
        assert labels.count(2) == n_car  # classes Pedestrian, Cyclist, Car
        assert labels.count(0) == n_ped and labels.count(1) == n_cyc
        assert len(labels) == n_car + n_ped + n_cyc  # Van and Misc are not among the classes
        assert len(sample.gt_instances.bboxes) == len(labels)
        assert len(sample.gt_instances_3d.depths) == len(labels)
    val = _stock_mono3d(converted, 'val', train=False)
    assert Path(val[0]['data_samples'].img_path).stem == VAL_IDS[0]


def test_kitti_metric_reads_infos(converted: Dict[str, Any]) -> None:
    metric = METRICS.build(dict(type='KittiMetric', ann_file=str(converted['written']['val'])))
    infos = metric.convert_annos_to_kitti_annos(mmengine.load(converted['written']['val']))
    for frame, info in zip(VAL_IDS, infos):
        annos, lines = info['kitti_annos'], _label_lines(frame)
        assert list(annos['name']) == [f[0] for f in lines]
        np.testing.assert_array_equal(
            annos['location'], [list(map(float, f[11:14])) for f in lines]
        )
        lhw = [[float(f[10]), float(f[8]), float(f[9])] for f in lines]
        np.testing.assert_array_equal(annos['dimensions'], lhw)
        np.testing.assert_array_equal(annos['rotation_y'], [float(f[14]) for f in lines])


def _normalise(x: Any) -> Any:
    """Nested structure with numpy scalars turned into Python numbers (for == comparison)."""
    if isinstance(x, dict):
        return {k: _normalise(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_normalise(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


@requires_kitti_mini(
    "the LiDAR scans and planes files of 000008 and 000217 (mmdet3d's converter reads both)"
)
def test_equals_mmdet3d_own_converter(tmp_path: Path) -> None:
    """mmdet3d's tools/create_data.py kitti steps (needs LiDAR for every frame) on 2 frames."""
    root = _make_root(tmp_path / 'kitti', LIDAR_TRAIN_IDS, LIDAR_VAL_IDS, source=MINI)
    (root / 'ImageSets' / 'test.txt').write_text('')
    sys.path.insert(0, str(MIM))
    try:
        from tools.dataset_converters.update_infos_to_v2 import update_pkl_infos

        from tools.dataset_converters import kitti_converter as mm_kitti
    finally:
        sys.path.remove(str(MIM))
        for name in [m for m in sys.modules if m == 'tools' or m.startswith('tools.')]:
            del sys.modules[name]  # leave no 'tools' package behind for other tests
    (root / 'v1').mkdir()
    (root / 'v2').mkdir()
    mm_kitti.create_kitti_info_file(str(root), 'kitti', with_plane=True, save_path=root / 'v1')
    update_pkl_infos(
        'kitti', out_dir=str(root / 'v2'), pkl_path=str(root / 'v1/kitti_infos_val.pkl')
    )
    ref = mmengine.load(root / 'v2' / 'kitti_infos_val.pkl')
    ours = create_kitti_infos(root, root / 'ours', splits=['val'], with_plane=True, progress=False)
    mine = mmengine.load(ours['val'])
    assert mine['metainfo']['categories'] == ref['metainfo']['categories']
    (got,), (want,) = mine['data_list'], ref['data_list']
    assert got.pop('ground_pose')['source'] == 'lidar'
    # the three per-object label fields this converter adds on purpose (GUPNet's object filter)
    added = ('truncated', 'occluded', 'annotated_bbox')
    for instance in got['cam_instances']['CAM2']:
        assert all(key in instance for key in added)
        for key in added:
            instance.pop(key)
    assert _normalise(got) == _normalise(want)


def _assert_pose_conventions(pose: Dict[str, Any]) -> None:
    """The stored plane is KITTI-sign and unit, and pitch / roll / height are its angles."""
    a, b, c, d = pose['plane']
    assert b < 0 and math.isclose(a * a + b * b + c * c, 1.0) and d == pytest.approx(pose['height'])
    # conventions: n = -(a, b, c) points down; pitch = atan2(n_z, n_y), roll = atan2(-n_x, ..)
    assert pose['pitch'] == pytest.approx(math.degrees(math.atan2(-c, -b)), abs=1e-9)
    assert pose['roll'] == pytest.approx(math.degrees(math.atan2(a, math.hypot(b, c))), abs=1e-9)


def test_ground_pose_objects_and_nominal(converted: Dict[str, Any], tmp_path: Path) -> None:
    """Without LiDAR every embedded frame (6 to 12 labelled objects) gets the objects plane;
    a frame cut to one car gets the nominal pose."""
    frames = _by_frame(converted)
    assert set(frames) == set(TRAIN_IDS + VAL_IDS)
    for frame, info in frames.items():
        assert info['ground_pose']['source'] == 'objects', frame
        _assert_pose_conventions(info['ground_pose'])
        # objects: the total-least-squares plane of the bottom centres (SVD as reference)
        lines = [f for f in _label_lines(frame) if f[0] != 'DontCare']
        bottoms = np.array([list(map(float, f[11:14])) for f in lines])
        normal = np.linalg.svd(bottoms - bottoms.mean(0))[2][2]
        normal *= -np.sign(normal[1])
        plane = info['ground_pose']['plane']
        np.testing.assert_allclose(plane[:3], normal, atol=1e-9)
        assert plane[3] == pytest.approx(-normal @ bottoms.mean(0), abs=1e-9)
    # one labelled car (too few objects for a plane): the nominal pose
    root = _make_root(tmp_path / 'kitti', ['000036'], [], copy=True)
    label = root / 'training' / 'label_2' / '000036.txt'
    label.write_text(label.read_text().splitlines()[0] + '\n')
    assert label.read_text().startswith('Car ')
    (info,) = mmengine.load(
        create_kitti_infos(root, root, splits=['train'], progress=False)['train']
    )['data_list']
    assert info['ground_pose'] == dict(
        pitch=0.0, roll=0.0, height=1.65, plane=[0.0, -1.0, 0.0, 1.65], source='nominal'
    )


@requires_kitti_mini('the LiDAR scans of 000008 and 000217 and the planes file of 000217')
def test_ground_pose_lidar_agrees_with_planes_file(converted_lidar: Dict[str, Any]) -> None:
    frames = _by_frame(converted_lidar)
    assert set(frames) == {'000008', '000217'}
    for info in frames.values():
        assert info['ground_pose']['source'] == 'lidar'
        _assert_pose_conventions(info['ground_pose'])
    # lidar: agrees with the third-party planes file of 000217 within the goal of the median
    # (0.5 deg, 5 cm); over all 11 frames see docs/reports/pose_labels.md
    ref = np.loadtxt(MINI / 'training' / 'planes' / '000217.txt', skiprows=3)
    ref = ref / np.linalg.norm(ref[:3])
    got = np.array(frames['000217']['ground_pose']['plane'])
    assert math.degrees(math.acos(abs(got[:3] @ ref[:3]))) < 0.5
    assert abs(got[3] - ref[3]) < 0.05


def _broken_root(tmp_path: Path) -> Path:
    """Copies of two embedded frames (no LiDAR): 000021 in train, 000038 in val."""
    return _make_root(tmp_path / 'kitti', ['000021'], ['000038'], copy=True, source=EMBEDDED)


def test_corrupted_calib_names_file_and_line(tmp_path: Path) -> None:
    root = _broken_root(tmp_path)
    calib = root / 'training' / 'calib' / '000038.txt'
    lines = calib.read_text().splitlines()
    lines[2] = lines[2].rsplit(' ', 1)[0]  # P2 with 11 values
    calib.write_text('\n'.join(lines) + '\n')
    with pytest.raises(KittiFormatError, match=r'000038\.txt, line 3: P2 needs 12 values, got 11'):
        create_kitti_infos(root, tmp_path / 'out', progress=False)


def test_corrupted_label_names_file_and_line(tmp_path: Path) -> None:
    root = _broken_root(tmp_path)
    label = root / 'training' / 'label_2' / '000038.txt'
    lines = label.read_text().splitlines()
    lines[1] = lines[1].replace(lines[1].split()[5], 'abc', 1)
    label.write_text('\n'.join(lines) + '\n')
    with pytest.raises(KittiFormatError) as exc:
        get_frame_info(root, '000038')
    assert str(label) in str(exc.value) and 'line 2' in str(exc.value)
    assert "'abc' is not a number" in str(exc.value)


def test_missing_image_and_cli_error(tmp_path: Path) -> None:
    root = _broken_root(tmp_path)
    image = root / 'training' / 'image_2' / '000021.png'
    image.unlink()
    with pytest.raises(KittiMissingFileError) as exc:
        create_kitti_infos(root, tmp_path / 'out', progress=False)
    assert str(image) in str(exc.value) and 'image not found' in str(exc.value)
    tool = REPO / 'tools' / 'dataset_converters' / 'create_kitti_infos.py'
    args = ['--root', str(root), '--out-dir', str(tmp_path / 'out')]
    done = subprocess.run(
        [sys.executable, str(tool), *args], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 2
    assert str(image) in done.stderr


def test_test_split_and_parallel_workers(tmp_path: Path, converted: Dict[str, Any]) -> None:
    root = _make_root(tmp_path / 'kitti', ['000021'], ['000008'])
    test_dir = root / 'testing'
    for sub in ('image_2', 'calib'):
        (test_dir / sub).mkdir(parents=True)
        src = root / 'training' / sub / f'000021.{DIRS[sub]}'
        (test_dir / sub / src.name).symlink_to(src.resolve())
    (root / 'ImageSets' / 'test.txt').write_text('000021\n')
    written = create_kitti_infos(root, root / 'out', workers=2)
    assert set(written) == {'train', 'val', 'trainval', 'test'}
    (test_info,) = mmengine.load(written['test'])['data_list']
    assert test_info['instances'] == [] and test_info['cam_instances'] == {'CAM2': []}
    assert test_info['ground_pose']['source'] == 'nominal'
    # the parallel run gives the same infos as the serial module fixture, up to the rounding of
    # the plane fit's float sums (these may differ in the last bit between processes)
    (par,) = mmengine.load(written['val'])['data_list']
    serial = _by_frame(converted)['000008']
    par_pose, serial_pose = par.pop('ground_pose'), dict(serial)
    serial_pose = serial_pose.pop('ground_pose')
    assert _normalise(par) == _normalise({k: v for k, v in serial.items() if k != 'ground_pose'})
    assert par_pose['source'] == serial_pose['source'] == 'objects'
    for key in ('pitch', 'roll', 'height'):
        assert par_pose[key] == pytest.approx(serial_pose[key], rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(par_pose['plane'], serial_pose['plane'], rtol=1e-9, atol=1e-12)
    ds = DATASETS.build(
        dict(
            type='KittiDataset',
            data_root=str(root),
            ann_file=str(written['test']),
            data_prefix=dict(img='testing/image_2'),
            modality=dict(use_lidar=False, use_camera=True),
            load_type='fov_image_based',
            box_type_3d='Camera',
            test_mode=True,
            load_eval_anns=False,  # mmdet3d's KittiDataset cannot parse a frame without objects
            pipeline=[dict(type='LoadImageFromFileMono3D')],
        )
    )
    assert ds[0]['img'].shape[:2] == (test_info['images']['CAM2']['height'], 1242)
