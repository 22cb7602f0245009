"""Landmark planning (section 3.3): visibility with the 3-sigma image area, occlusion, pan."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from viewplan_ros.core import stereo
from viewplan_ros.core.scenario import load_scenario, paper_settings, parse_scenario
from viewplan_ros.planning import landmarks
from viewplan_ros.planning.landmarks import LandmarkPlanner, centre_pan, image_columns_and_sigma

CORRIDOR = Path(__file__).resolve().parents[3] / 'config' / 'scenarios' / 'corridor_8m.yaml'


def _scenario(obstacles: list, landmarks: list, pan_limit_deg: float = 90.0):  # noqa: ANN202
    return parse_scenario(
        {
            'name': 't',
            **paper_settings(camera={'pan_limit_deg': pan_limit_deg}),
            'start': {'x': 0, 'y': 0, 'theta_deg': 0},
            'goal': {'x': 8, 'y': 0},
            'obstacles': obstacles,
            'landmarks': [
                {'id': i + 1, 'x': x, 'y': y, 'z_min': 0.2, 'z_max': 1.8}
                for i, (x, y) in enumerate(landmarks)
            ],
        }
    )


def test_vectorised_projection_equals_stereo() -> None:
    """Eq. (11)-(14) for many landmarks equal stereo.project and stereo.projection_covariance."""
    rng = np.random.default_rng(3)
    rig = stereo.StereoRig(400.0, 0.15)
    x = np.array([0.5, -0.3, 0.2, 0.1])
    a = rng.standard_normal((4, 4))
    cov = 1e-3 * a @ a.T
    lm = rng.uniform(1.0, 6.0, (10, 2))
    pans = rng.uniform(-0.5, 0.5, 10)
    cy, xl, xr, sl, sr = image_columns_and_sigma(x, cov, lm, pans, rig)
    for i in range(10):
        xi = x.copy()
        xi[3] = pans[i]
        img = stereo.project(xi, lm[i], rig)
        ci = stereo.projection_covariance(xi, cov, lm[i], rig)
        assert xl[i] == pytest.approx(img[0], abs=1e-9)
        assert xr[i] == pytest.approx(img[1], abs=1e-9)
        assert sl[i] == pytest.approx(math.sqrt(ci[0, 0]), rel=1e-9)
        assert sr[i] == pytest.approx(math.sqrt(ci[1, 1]), rel=1e-9)
        assert cy[i] == pytest.approx(stereo.landmark_in_camera(xi, lm[i])[1], abs=1e-12)


def test_nearest_visible_pair_and_centred_pan() -> None:
    """Two landmarks ahead: the pair is chosen and the pan sits between their bearings."""
    sc = _scenario([], [(3.0, 0.5), (3.0, -0.5), (9.0, 0.0)])
    lp = LandmarkPlanner(sc)
    x = np.zeros(4)
    choice = lp.select(x, np.diag([1e-4, 1e-4, 1e-5, 0.0]))
    assert set(choice.ids) == {1, 2}
    assert choice.pan == pytest.approx(0.0, abs=1e-9)
    assert choice.reason == 'nearest visible pair'


def test_single_when_no_pair_fits_one_image() -> None:
    """Landmarks on opposite sides (beyond one field of view): the nearest single one."""
    sc = _scenario([], [(0.2, 1.5), (0.2, -2.5)])
    lp = LandmarkPlanner(sc)
    choice = lp.select(np.zeros(4), np.diag([1e-4, 1e-4, 1e-5, 0.0]))
    assert choice.ids == (1,)
    bearing = math.atan2(1.5, 0.2)
    assert choice.pan == pytest.approx(bearing, abs=1e-9)


def test_pan_limit_and_uncertainty_make_it_invisible() -> None:
    """Behind the pan limit: nothing; with a 3-sigma image area wider than the image: not
    visible, and only the partly-visible fallback looks at it."""
    sc = _scenario([], [(-3.0, 0.0)], pan_limit_deg=90)
    assert LandmarkPlanner(sc).select(np.zeros(4), np.eye(4) * 1e-6).ids == ()
    sc2 = _scenario([], [(3.0, 0.0)])
    lp = LandmarkPlanner(sc2)
    assert lp.select(np.zeros(4), np.diag([1e-4, 1e-4, 1e-5, 0.0])).ids == (1,)
    huge = np.diag([1e-4, 1e-4, 0.5**2, 0.0])  # heading 3-sigma of 86 deg
    assert not lp.visible(np.zeros(4), huge, lp.xy, np.zeros(1)).any()
    part = lp.select(np.zeros(4), huge)  # the fallback: its predicted columns are in the image
    assert part.ids == (1,) and part.reason == 'nearest partly visible landmark'


def test_occlusion_by_an_obstacle_but_not_by_its_own_face() -> None:
    """A landmark behind a wall is hidden; one on the wall's near face is seen."""
    wall = [[2.0, -1.0], [2.2, -1.0], [2.2, 1.0], [2.0, 1.0]]
    sc = _scenario([wall], [(2.0, 0.3), (4.0, 0.0)])
    lp = LandmarkPlanner(sc)
    hidden = lp.occluded(np.zeros(4), lp.xy)
    assert hidden.tolist() == [False, True]
    choice = lp.select(np.zeros(4), np.diag([1e-4, 1e-4, 1e-5, 0.0]))
    assert choice.ids == (1,)


def test_corridor_landmarks_from_the_start() -> None:
    """On the shipped corridor something is visible from the start, and it is a pair."""
    sc = load_scenario(CORRIDOR)
    lp = LandmarkPlanner(sc)
    choice = lp.select(np.zeros(4), np.diag([1e-4, 1e-4, 1e-5, 0.0]))
    assert len(choice.ids) == 2
    assert abs(choice.pan) <= sc.camera.pan_limit


def test_centre_pan_clips_to_the_limit() -> None:
    """centre_pan: the mean of the bearings, clipped to the pan limit."""
    x = np.zeros(4)
    assert centre_pan(x, np.array([[1.0, 1.0], [1.0, -1.0]]), 1.0) == pytest.approx(0.0)
    assert centre_pan(x, np.array([[0.0, 1.0]]), 0.5) == pytest.approx(0.5)
    assert centre_pan(x, np.zeros((0, 2)), 0.5) is None


@pytest.mark.parametrize('name', ['lab_13m', 'gap_field', 'doorway_turn'])
def test_planner_never_aims_at_a_corner_the_detector_would_not_report(name, repo) -> None:
    """Every landmark chosen (section 3.3) passes the detector's own corner rule, with the head
    turned to centre it, on poses sampled along the target trajectory."""
    from viewplan_ros.core.scenario import load_scenario
    from viewplan_ros.perception.detector import DetectorConfig, SegmentDetector
    from viewplan_ros.planning.landmarks import LandmarkPlanner
    from viewplan_ros.planning.trajectory import plan_target_trajectory

    scenario = load_scenario(repo / 'config' / 'scenarios' / f'{name}.yaml')
    planner = LandmarkPlanner(scenario)
    detector = SegmentDetector.from_scenario(scenario, DetectorConfig())
    by_id = {lm.id: lm for lm in detector.landmarks}
    traj = plan_target_trajectory(scenario)
    rng = np.random.default_rng(5)
    cov = np.diag([0.05**2, 0.05**2, np.radians(2.0) ** 2, 0.0])
    corners_seen = 0
    for s in np.linspace(0.0, traj.length, 60):
        p = traj.point(float(s)) + rng.normal(0.0, 0.05, 2)
        x = np.array([p[0], p[1], traj.tangent(float(s)), 0.0])
        choice = planner.select(x, cov)
        for lid, xy in zip(choice.ids, choice.positions, strict=True):
            view = np.arctan2(xy[1] - x[1], xy[0] - x[0])
            state = np.array([x[0], x[1], view, 0.0])
            corners_seen += lid in detector._corner_faces
            assert not detector.corner_unreliable(state, by_id[lid]), (name, s, lid)
    assert corners_seen > 0 or name == 'doorway_turn'  # the rule had corners to judge


def test_a_landmark_hidden_from_part_of_the_ellipse_is_not_chosen() -> None:
    """A landmark seen along the face it lies on is in sight from the mean but hidden from half
    of the position ellipse; with a nearer-sum alternative visible from all of it, the planner
    picks the alternative (lab_13m at the corridor exit stood still for ever otherwise)."""
    block = [[5.0, 0.5], [8.0, 0.5], [8.0, 2.3], [5.0, 2.3]]  # east face at x = 8
    sc = _scenario([block], [(8.0, 1.8), (8.0, 3.0), (9.5, -2.0), (11.0, -2.0)])
    lp = LandmarkPlanner(sc)
    x = np.array([8.003, 0.0, 0.0, 0.0])  # 3 mm east of the face's plane
    sure = lp.select(x, np.diag([1e-8, 1e-8, 1e-8, 0.0]))
    assert sure.ids == (1, 2)  # from the mean both face landmarks are in sight
    cov = np.diag([0.083**2, 0.062**2, 0.074**2, 0.0])
    choice = lp.select(x, cov)
    assert choice.ids and not set(choice.ids) & {1, 2}
    ends = lp._ellipse_points(x, cov)
    assert len(ends) == 4
    assert not lp.occluded_from(np.array(ends), choice.positions).any()


def test_occluded_from_many_origins_equals_one_at_a_time() -> None:
    """The batched occlusion test equals the single-origin one for each origin."""
    wall = [[2.0, -1.0], [2.2, -1.0], [2.2, 1.0], [2.0, 1.0]]
    sc = _scenario([wall], [(2.0, 0.3), (4.0, 0.0), (2.2, 0.9), (1.0, 2.0)])
    lp = LandmarkPlanner(sc)
    rng = np.random.default_rng(3)
    origins = rng.uniform(-1.0, 4.0, (12, 2))
    many = lp.occluded_from(origins, lp.xy)
    for o, row in zip(origins, many, strict=True):
        assert row.tolist() == lp.occluded(o, lp.xy).tolist()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 100_000))
def test_pairs_in_two_chunks_choose_as_all_at_once(seed: int) -> None:
    """The pairs are tested for visibility in two chunks (the nearest PAIRS_FIRST, then the rest);
    the choice is the one of testing all pairs at once, including choices beyond the first chunk
    (landmarks scattered all round, most of the near ones out of view)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 25))
    pts = rng.uniform(-6.0, 6.0, (n, 2))
    lms = [(float(x), float(y)) for x, y in pts]
    lp = LandmarkPlanner(_scenario([], lms, pan_limit_deg=float(rng.uniform(10.0, 90.0))))
    x = np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi), 0.0])
    v = 10.0 ** rng.uniform(-6.0, -2.0)
    cov = np.diag([v, v, 0.3 * v, 0.0])
    chunked = lp.select(x, cov)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(landmarks, 'PAIRS_FIRST', 10_000)
        whole = lp.select(x, cov)
    assert chunked.ids == whole.ids
    assert chunked.reason == whole.reason
    assert chunked.pan == whole.pan


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 100_000), symmetric=st.booleans())
def test_nearest_landmarks_equal_the_tree_query(seed: int, symmetric: bool) -> None:
    """LandmarkPlanner._nearest (all distances, for small maps) returns the tree's answer:
    the same distances bit for bit and the same order, ties included (a map symmetric about
    the x axis queried on it has equal distances; the tree orders those)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30))
    pts = rng.uniform(-8.0, 8.0, (n, 2)).round(2)
    if symmetric:
        pts = np.concatenate([pts, pts * [1.0, -1.0]])
    lp = LandmarkPlanner(_scenario([], [(float(x), float(y)) for x, y in pts]))
    q = np.array([rng.uniform(-8.0, 8.0), 0.0 if symmetric else rng.uniform(-8.0, 8.0)])
    k = min(lp.max_candidates, len(lp.xy))
    dist, idx = lp._nearest(q, k)
    tree_dist, tree_idx = lp._kd.query(q, k=k)
    assert np.array_equal(dist, np.atleast_1d(tree_dist))
    assert np.array_equal(idx, np.atleast_1d(tree_idx))


def test_beyond_the_nearest_when_none_of_them_is_visible() -> None:
    """gap_field, between two crates (rendered perception, seed 0, run 6): every one of the 12
    nearest landmarks is behind, beside, a corner or tried in vain, and the landmarks in view are
    farther. The choice must come from the whole map, visible with its whole 3-sigma area, not
    fall back to a partly visible crate corner (the run stood there until declared stuck)."""
    sc = load_scenario(CORRIDOR.parent / 'gap_field.yaml')
    lp = LandmarkPlanner(sc)
    assert lp.max_candidates == 12
    x = np.array([6.870329, 2.586672, -0.006820, 1.084411])
    cov = np.array(
        [
            [0.009172, -0.000691, -0.000953, 0.0],
            [-0.000691, 0.007072, 0.006814, 0.0],
            [-0.000953, 0.006814, 0.006648, 0.0],
            [0.0, 0.0, 0.0, 0.0],
        ]
    )
    tried = frozenset({21, 22, 24})
    nearest = set(lp.ids[lp._nearest(x[:2], 12)[1]].tolist())
    among = lp._select_among(x, cov, 12, tried)
    assert among.reason not in landmarks.WHOLLY_VISIBLE  # the 12 nearest have none
    choice = lp.select(x, cov, tried)
    assert choice.reason.startswith(landmarks.WHOLLY_VISIBLE)
    assert choice.ids and not set(choice.ids) & (nearest | tried)
    assert choice.pan is not None
    assert lp.visible(x, cov, choice.positions, np.full(len(choice.ids), choice.pan)).all()
    assert not lp.occluded(x, choice.positions).any()


@pytest.mark.parametrize('name', ['lab_13m', 'gap_field', 'doorway_turn'])
def test_planner_and_detector_share_one_line_of_sight_rule(name, repo) -> None:
    """The landmark planner hides exactly the landmarks the detector takes for hidden
    (viewplan_ros.core.visibility), from poses sampled along the target trajectory."""
    from viewplan_ros.core.scenario import load_scenario
    from viewplan_ros.perception.detector import DetectorConfig, SegmentDetector
    from viewplan_ros.planning.trajectory import plan_target_trajectory

    scenario = load_scenario(repo / 'config' / 'scenarios' / f'{name}.yaml')
    planner = LandmarkPlanner(scenario)
    detector = SegmentDetector.from_scenario(scenario, DetectorConfig())
    traj = plan_target_trajectory(scenario)
    rng = np.random.default_rng(6)
    hidden = 0
    for s in np.linspace(0.0, traj.length, 40):
        p = traj.point(float(s)) + rng.normal(0.0, 0.1, 2)
        x = np.array([p[0], p[1], traj.tangent(float(s)), 0.0])
        by_planner = planner.occluded(x, planner.xy)
        by_detector = [detector.occluded(x, lm) for lm in detector.landmarks]
        assert by_planner.tolist() == by_detector, (name, s)
        hidden += int(by_planner.sum())
    assert hidden > 0  # the maps have landmarks behind obstacles to judge
