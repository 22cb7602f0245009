"""The one line-of-sight rule (viewplan_ros.core.visibility) and the detector's wedge."""

from __future__ import annotations

import numpy as np

from viewplan_ros.core.visibility import (
    SIGHT_MIN_RANGE,
    SIGHT_STOP_SHORT,
    WEDGE_STOP_FRACTION,
    Occluders,
)

WALL = [(2.0, -1.0), (2.2, -1.0), (2.2, 1.0), (2.0, 1.0)]


def test_the_face_a_landmark_lies_on_does_not_hide_it_an_obstacle_behind_does() -> None:
    occ = Occluders([WALL])
    targets = np.array([[2.0, 0.3], [4.0, 0.0], [2.2, 0.5]])  # near face, behind, far face
    assert occ.sight_blocked(np.zeros(2), targets).tolist() == [False, True, True]
    # the far face is in sight from behind the wall
    assert not occ.sight_blocked(np.array([3.0, 0.5]), targets[2:])[0]


def test_an_obstacle_within_the_stop_short_of_the_landmark_does_not_hide_it() -> None:
    """A thin post straddling the sight line just before the landmark: hidden beyond the
    margin, not within it."""
    lm = np.array([[4.0, 0.0]])
    for gap, hidden in ((0.5 * SIGHT_STOP_SHORT, False), (2.0 * SIGHT_STOP_SHORT, True)):
        x0, x1 = 4.0 - gap - 0.1 * SIGHT_STOP_SHORT, 4.0 - gap
        post = [(x0, -0.01), (x1, -0.01), (x1, 0.01), (x0, 0.01)]
        assert Occluders([post]).sight_blocked(np.zeros(2), lm)[0] == hidden, gap


def test_a_landmark_within_the_minimum_range_is_never_hidden() -> None:
    occ = Occluders([WALL])
    near = np.array([[2.1, 0.0]])  # inside the wall
    assert not occ.sight_blocked(np.array([2.1 - 0.5 * SIGHT_MIN_RANGE, 0.0]), near)[0]
    assert occ.sight_blocked(np.array([2.1 - 2.0 * SIGHT_MIN_RANGE, 0.0]), near)[0]


def test_many_origins_equal_one_at_a_time() -> None:
    box = [(0.5, 1.5), (1.0, 1.5), (1.0, 2.0), (0.5, 2.0)]
    occ = Occluders([WALL, box])
    rng = np.random.default_rng(4)
    origins = rng.uniform(-1.0, 4.0, (15, 2))
    targets = np.array([[2.0, 0.3], [4.0, 0.0], [2.2, 0.9], [1.0, 2.0], [0.5, 1.7]])
    many = occ.sight_blocked_from(origins, targets)
    assert many.shape == (15, 5) and many.any() and not many.all()
    for o, row in zip(origins, many, strict=True):
        assert row.tolist() == occ.sight_blocked(o, targets).tolist()
    assert occ.sight_blocked_from(origins[:0], targets).shape == (0, 5)
    assert not Occluders([]).sight_blocked(np.zeros(2), targets).any()


def test_the_wedge_leaves_out_the_landmarks_own_obstacle() -> None:
    """A landmark on the wall's near face with a box beside its sight line: the wedge as wide
    as the box's offset meets it; the wall the landmark lies on never counts."""
    box = [(1.0, 0.35), (1.2, 0.35), (1.2, 0.55), (1.0, 0.55)]
    occ = Occluders([WALL, box])
    lm = np.array([[2.0, 0.3]])
    own = occ.own_faces(lm)
    assert own.tolist() == [[True, False]]
    assert not occ.sight_blocked(np.zeros(2), lm)[0]
    assert not occ.wedge_blocked(np.zeros(2), lm, np.array([0.05]), own)[0]
    assert occ.wedge_blocked(np.zeros(2), lm, np.array([0.5]), own)[0]
    # the wedge stops short of the landmark: a box between its tip and the landmark is the
    # central sight line's to judge, not the wedge's
    tip = WEDGE_STOP_FRACTION * lm[0]
    behind = [(tip[0] + 0.01, 0.2), (1.98, 0.2), (1.98, 0.4), (tip[0] + 0.01, 0.4)]
    occ2 = Occluders([WALL, behind])
    assert not occ2.wedge_blocked(np.zeros(2), lm, np.array([0.05]), occ2.own_faces(lm))[0]
