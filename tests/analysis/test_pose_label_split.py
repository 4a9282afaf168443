"""Choosing the LiDAR fit setting on some frames and scoring it on the others (hand-worked)."""

from __future__ import annotations

import numpy as np
import pytest

from mogde_plugin.analysis.ground_planes import choose_setting, goal_cost

# 3 settings x 4 frames: angle (deg) and height difference (cm)
ANGLES = np.array(
    [
        [0.2, 0.3, 0.9, 0.4],  # good angles, one bad height below
        [0.5, 0.5, 0.5, 0.5],
        [0.1, 0.1, 1.5, 0.1],  # best mean on frames 0, 1, 3; fails frame 2
    ]
)
DHEIGHTS = np.array(
    [
        [1.0, -8.0, 2.0, 1.0],
        [2.0, 2.0, -2.0, 4.0],
        [0.5, 0.5, 9.0, 0.5],
    ]
)


def test_goal_cost_hand_worked() -> None:
    cost = goal_cost(ANGLES, DHEIGHTS)
    # max(angle / 1, |dh| / 5): setting 0 frame 1: max(0.3, 1.6) = 1.6
    assert cost[0, 1] == pytest.approx(1.6)
    assert cost[1].tolist() == pytest.approx([0.5, 0.5, 0.5, 0.8])
    assert cost[2, 2] == pytest.approx(1.8)


def test_choice_depends_on_the_criterion_and_the_frames() -> None:
    # mean angle on all frames: 0.45, 0.5, 0.45 -> setting 0 (the lower index of the tie)
    assert choose_setting(ANGLES, DHEIGHTS, [0, 1, 2, 3], 'mean') == 0
    # the goal criterion looks at the worst frame of both errors: 1.6, 0.8, 1.8 -> setting 1
    assert choose_setting(ANGLES, DHEIGHTS, [0, 1, 2, 3], 'goal') == 1
    # tuned on frames 0 and 3 only, the goal criterion prefers setting 2 (0.1 / 0.5 cm)
    assert choose_setting(ANGLES, DHEIGHTS, [0, 3], 'goal') == 2
    with pytest.raises(ValueError, match='criterion must be one of'):
        choose_setting(ANGLES, DHEIGHTS, [0], 'best')
    with pytest.raises(ValueError, match='no frames'):
        choose_setting(ANGLES, DHEIGHTS, [], 'goal')


def test_near_ground_height_of_a_built_scan() -> None:
    """A flat road 1.70 m below the camera, built in the rectified frame of an embedded
    calibration and taken back to Velodyne coordinates; the reference plane is the same road
    raised 4 cm. The near-ground plane differs from it by the 4 cm, in every region."""
    from data_helpers import EMBEDDED

    from mogde_plugin.analysis.ground_planes import LidarPlaneFrame, near_ground_heights
    from mogde_plugin.datasets.ground_pose_labels import lidar_to_rect
    from mogde_plugin.datasets.kitti_io import read_calib_file

    calib = read_calib_file(EMBEDDED / 'training' / 'calib' / '000008.txt')
    rng = np.random.default_rng(0)
    x, z = rng.uniform(-15, 15, 20000), rng.uniform(2, 45, 20000)
    rect = np.stack([x, np.full_like(x, 1.70), z], axis=1)  # y down: the road at y = 1.70
    # rect = R0 (Tr @ [velo, 1]) -> velo = Tr^-1 (R0^-1 rect)
    tr = np.vstack([calib['Tr_velo_to_cam'], [0, 0, 0, 1]])
    cam = np.linalg.solve(calib['R0_rect'], rect.T).T
    velo = (np.linalg.inv(tr) @ np.c_[cam, np.ones(len(cam))].T).T[:, :3]
    np.testing.assert_allclose(lidar_to_rect(velo, calib), rect, atol=1e-9)
    reference = np.array([0.0, -1.0, 0.0, 1.66])  # KITTI sign: -y + 1.66 = 0, 4 cm higher
    frame = LidarPlaneFrame('000008', np.c_[velo, np.zeros(len(velo))], calib, reference)
    (row,) = near_ground_heights([frame])['rows']
    assert row['lidar']['angle_deg'] == pytest.approx(0.0, abs=1e-3)
    assert row['lidar']['dheight_cm'] == pytest.approx(4.0, abs=1e-3)
    for near in row['near']:
        assert near['points'] > 30 and near['dheight_cm'] == pytest.approx(4.0, abs=1e-3)
