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
