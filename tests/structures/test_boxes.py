"""Camera boxes and 2D boxes moved with the camera, and the ground-pose dict.

References: rotations written out from docs/conventions.md (``A = R_x(pitch) R_z(roll)``),
gravity centres and corners computed here from the box layout, a real frame's labels and
calibration read straight from the KITTI files, and closed forms for the flipped / rotated
ground pose.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from data_helpers import KITTI_MINI, KITTI_ROOT
from mmdet3d.structures import CameraInstance3DBoxes

from mogde_plugin.datasets.kitti_io import read_calib_file, read_label_file
from mogde_plugin.structures.boxes import (
    box_corners_2d,
    enclosing_boxes,
    move_instances_with_camera,
    rotate_camera_boxes,
    undo_camera_rotation,
    warp_pixels,
)
from mogde_plugin.structures.ground_pose import (
    flip_ground_pose,
    make_ground_pose,
    rotate_ground_pose_dict,
)

KITTI = KITTI_ROOT / 'training'
#: a frame with several objects in kitti_mini and in the embedded frames
FRAME = '000217' if KITTI_MINI else '000107'
K = np.array([[700.0, 0.0, 600.0], [0.0, 700.0, 180.0], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotation_reference(gp: dict, dp: float, dr: float) -> np.ndarray:
    """R = A(p + dp, r + dr) A(p, r)^T with A = R_x(pitch) R_z(roll) (conventions)."""
    A0 = rot_x(math.radians(gp['pitch'])) @ rot_z(math.radians(gp['roll']))
    A1 = rot_x(math.radians(gp['pitch'] + dp)) @ rot_z(math.radians(gp['roll'] + dr))
    return A1 @ A0.T


def gravity(box: np.ndarray) -> np.ndarray:
    return np.array([box[0], box[1] - box[4] / 2, box[2]])


def frame_reference(frame: str) -> dict:
    """P2 (4x4) and the 3D boxes (x, y, z, l, h, w, ry) of a frame, from the KITTI files."""
    P2 = np.eye(4)
    P2[:3] = read_calib_file(KITTI / 'calib' / f'{frame}.txt')['P2']
    boxes = []
    for obj in read_label_file(KITTI / 'label_2' / f'{frame}.txt'):
        if obj['type'] == 'DontCare':
            continue
        h, w, l = obj['dimensions']
        boxes.append([*obj['location'], l, h, w, obj['rotation_y']])
    return dict(P2=P2, boxes=np.array(boxes))


# ------------------------------------------------------------------------- camera boxes
def test_rotate_camera_boxes_inverse():
    ref = frame_reference(FRAME)
    t = np.linalg.solve(ref['P2'][:3, :3], ref['P2'][:3, 3])
    R = rotation_reference(dict(pitch=0.5, roll=-1.0), 2.5, -3.0)
    there = rotate_camera_boxes(ref['boxes'], R, t)
    back = rotate_camera_boxes(there, R.T, t)
    g0 = np.stack([gravity(b) for b in ref['boxes']])
    np.testing.assert_allclose(np.stack([gravity(b) for b in back]), g0, atol=1e-9)
    dyaw = np.angle(np.exp(1j * (back[:, 6] - ref['boxes'][:, 6])))
    assert np.abs(dyaw).max() < math.radians(0.2)  # second-order in the tilt


def test_rotate_camera_boxes_about_the_camera_centre():
    """A yaw rotation about the camera centre -t: g' = R (g + t) - t, ry' = ry + angle."""
    a = math.radians(10.0)
    c, s = math.cos(a), math.sin(a)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # about the camera y axis by a
    t = np.array([0.06, 0.0, 0.0])
    box = np.array([[2.0, 1.6, 20.0, 4.0, 1.5, 1.7, 0.3, 7.0]])
    out = rotate_camera_boxes(box, R, t)
    g = R @ (gravity(box[0]) + t) - t
    np.testing.assert_allclose(gravity(out[0]), g, atol=1e-12)
    np.testing.assert_allclose(out[0, 3:6], box[0, 3:6])
    assert out[0, 6] == pytest.approx(0.3 + a, abs=1e-12)
    assert out[0, 7] == 7.0  # extra columns kept
    with pytest.raises(ValueError, match=r'\(N, >=7\)'):
        rotate_camera_boxes(np.zeros((2, 6)), R)


def test_box_corners_warp_and_enclosing_boxes():
    boxes = np.array([[10.0, 20.0, 30.0, 60.0]])
    corners = box_corners_2d(boxes)
    np.testing.assert_array_equal(corners[0], [[10, 20], [30, 20], [30, 60], [10, 60]])
    H = np.array([[2.0, 0.0, 5.0], [0.0, 1.0, -30.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(warp_pixels(H, corners)[0, 2], [65.0, 30.0])
    np.testing.assert_allclose(
        warp_pixels(np.diag([1.0, 1.0, 2.0]), np.array([[4.0, 6.0]])), [[2.0, 3.0]]
    )
    warped = warp_pixels(H, corners)
    np.testing.assert_allclose(enclosing_boxes(warped), [[25.0, -10.0, 65.0, 30.0]])
    np.testing.assert_allclose(enclosing_boxes(warped, 50, 20), [[25.0, 0.0, 49.0, 19.0]])


def test_move_instances_with_camera_drops_together():
    """A box straight ahead stays, one that ends up behind the camera is dropped with all of
    its per-instance entries; centres and depths are the projection of the new centres."""
    R = rotation_reference(dict(pitch=0.0, roll=0.0), -3.0, 0.0)
    # gravity centres (0, 0.85, 20) and (30, 0.85, 0.03): z' = 0.85 sin(-3 deg) + 0.03 cos(..) < 0
    boxes = np.array([[0.0, 1.6, 20.0, 4.0, 1.5, 1.7, 0.0], [30.0, 1.6, 0.03, 4.0, 1.5, 1.7, 0.0]])
    results = dict(
        img_path='x/000001.png',
        gt_bboxes_3d=CameraInstance3DBoxes(torch.tensor(boxes, dtype=torch.float32)),
        gt_labels_3d=np.array([2, 0]),
        centers_2d=np.zeros((2, 2), dtype=np.float32),
        depths=np.zeros(2, dtype=np.float32),
        gt_bboxes=np.array([[560.0, 150.0, 640.0, 200.0], [1000.0, 150.0, 1100.0, 200.0]]),
        gt_bboxes_labels=np.array([2, 0]),
    )
    move_instances_with_camera(results, K, np.zeros(3), R, 1242, 375)
    assert len(results['gt_bboxes_3d']) == 1
    for key in ('gt_labels_3d', 'centers_2d', 'depths', 'gt_bboxes', 'gt_bboxes_labels'):
        assert len(results[key]) == 1, key
    g = R @ gravity(boxes[0])
    np.testing.assert_allclose(results['depths'][0], g[2], rtol=1e-6)
    np.testing.assert_allclose(results['centers_2d'][0], (K @ g)[:2] / g[2], atol=1e-3)
    assert results['gt_labels_3d'][0] == 2

    with pytest.raises(ValueError, match=r"per-instance arrays of image 'x/000001\.png'"):
        move_instances_with_camera(
            dict(img_path='x/000001.png', gt_bboxes=np.zeros((2, 4)), depths=np.zeros(1)),
            K,
            np.zeros(3),
            R,
            1242,
            375,
        )
    with pytest.raises(ValueError, match='bbox_mode'):
        move_instances_with_camera({}, K, np.zeros(3), R, 1242, 375, bbox_mode='corners')


def test_undo_of_2d_predictions_for_a_pure_roll():
    """A roll by a about the optical axis (f_x = f_y) turns the image by a about the principal
    point; a 2D box centred there with half sizes (w, h) maps back to the enclosing box of the
    box turned by -a: half sizes (w cos a + h sin a, w sin a + h cos a), same centre."""
    a = math.radians(4.0)
    K = np.array([[700.0, 0.0, 600.0], [0.0, 700.0, 180.0], [0.0, 0.0, 1.0]])
    w, h = 50.0, 20.0
    sample = dict(
        cam_rotation=rot_z(a),
        cam2img=K,
        pred_instances=dict(bboxes=torch.tensor([[600.0 - w, 180.0 - h, 600.0 + w, 180.0 + h]])),
    )
    assert undo_camera_rotation(sample)
    half = (w * math.cos(a) + h * math.sin(a), w * math.sin(a) + h * math.cos(a))
    expected = [600.0 - half[0], 180.0 - half[1], 600.0 + half[0], 180.0 + half[1]]
    np.testing.assert_allclose(sample['pred_instances']['bboxes'][0].numpy(), expected, atol=1e-3)


def test_undo_errors_name_the_caller_and_the_image():
    R = rotation_reference(dict(pitch=0.0, roll=0.0), 2.0, -1.0)
    with pytest.raises(KeyError, match=r"MyMetric: image '000003\.png' .*no cam_rotation"):
        undo_camera_rotation(dict(img_path='000003.png', cam_pose_delta=(2.0, -1.0)), 'MyMetric')
    with pytest.raises(ValueError, match=r'undo_camera_rotation: .*sample_idx 3.*not a rotation'):
        undo_camera_rotation(dict(sample_idx=3, cam_rotation=2 * R, cam2img=K))


# -------------------------------------------------------------------------- ground pose
def test_make_ground_pose_plane():
    gp = make_ground_pose(0.0, 0.0, 1.65, 'nominal')
    np.testing.assert_allclose(gp['plane'], [0.0, -1.0, 0.0, 1.65], atol=1e-12)
    assert gp['source'] == 'nominal'
    gp = make_ground_pose(2.0, -1.0, 1.7, 'lidar')
    n = (rot_x(math.radians(2.0)) @ rot_z(math.radians(-1.0)))[:, 1]  # the ground's up = -y
    np.testing.assert_allclose(np.abs(np.asarray(gp['plane'][:3]) @ n), 1.0, atol=1e-12)
    assert gp['plane'][3] == pytest.approx(1.7)


def test_flip_ground_pose_mirrors_roll_and_plane():
    gp = make_ground_pose(1.5, 2.0, 1.6, 'lidar')
    flipped = flip_ground_pose(gp)
    assert flipped['pitch'] == pytest.approx(1.5, abs=1e-9)
    assert flipped['roll'] == pytest.approx(-2.0, abs=1e-9)
    assert flipped['height'] == pytest.approx(1.6)
    expected = np.asarray(gp['plane']) * np.array([-1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(flipped['plane'], expected, atol=1e-12)


def test_rotate_ground_pose_dict_adds_the_deltas():
    gp = make_ground_pose(0.8, -0.4, 1.65, 'lidar')
    R = rotation_reference(gp, 2.0, 1.0)
    rotated = rotate_ground_pose_dict(gp, R)
    assert rotated['pitch'] == pytest.approx(2.8, abs=1e-9)
    assert rotated['roll'] == pytest.approx(0.6, abs=1e-9)
    assert rotated['height'] == pytest.approx(1.65, abs=1e-12)  # rotation about the origin
    # about the camera centre -t (a fixed point of X -> R (X + t) - t): its height above the
    # ground, plane . (-t, 1), is the same before and after
    t = np.array([0.06, -0.01, 0.003])
    off = rotate_ground_pose_dict(gp, R, t)
    centre = np.append(-t, 1.0)
    assert np.asarray(off['plane']) @ centre == pytest.approx(np.asarray(gp['plane']) @ centre)
    assert off['pitch'] == pytest.approx(2.8, abs=1e-9)
