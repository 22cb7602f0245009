"""On-line viewpoint and motion planning (section 3.2): safety, the search, the goal."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point
from shapely.ops import unary_union

from viewplan_ros import motion
from viewplan_ros.scenario import load_scenario
from viewplan_ros.trajectory import TargetTrajectory
from viewplan_ros.viewpoint import (
    OK,
    PlannerConfig,
    ViewpointPlanner,
    arc_points,
    predict_many,
    worst_positions_many,
)

SCENARIOS = Path(__file__).resolve().parents[1] / 'config' / 'scenarios'
CORRIDOR = SCENARIOS / 'corridor_8m.yaml'


@pytest.fixture(scope='module')
def corridor() -> ViewpointPlanner:
    """The planner on the paper's 8 m corridor (a straight target trajectory)."""
    sc = load_scenario(CORRIDOR)
    traj = TargetTrajectory.straight((sc.start.x, sc.start.y), sc.goal)
    return ViewpointPlanner(sc, traj)


def _regions(planner: ViewpointPlanner):  # noqa: ANN202
    """Obstacle regions built independently of the planner (scenario buffer, default segments)."""
    return unary_union(planner.scenario.obstacle_regions())


def test_library_imports_no_rclpy() -> None:
    """viewpoint, landmarks and evaluate import without pulling in rclpy."""
    code = (
        'import sys; import viewplan_ros.viewpoint, viewplan_ros.landmarks, '
        'viewplan_ros.evaluate; assert "rclpy" not in sys.modules'
    )
    subprocess.run([sys.executable, '-c', code], check=True)


def test_predict_many_equals_predict() -> None:
    """The vectorised Eq. (1)+(3) equals motion.predict for each input."""
    rng = np.random.default_rng(1)
    noise = motion.MotionNoise(0.1, math.radians(3), math.radians(1), 1.0)
    x = np.array([0.3, -0.2, 0.4, 0.1])
    a = rng.standard_normal((4, 4))
    cov = 1e-3 * a @ a.T
    s = rng.uniform(0.0, 1.0, 20)
    lam = rng.uniform(-0.5, 0.5, 20)
    s[0], lam[1] = 0.0, 0.0
    mean, cv = predict_many(x, cov, s, lam, 0.5, noise)
    for i in range(20):
        m1, c1 = motion.predict(x, cov, np.array([s[i], lam[i], 0.0]), 0.5, noise)
        np.testing.assert_allclose(mean[i], m1, atol=1e-12)
        np.testing.assert_allclose(cv[i], c1, atol=1e-12)


def test_worst_positions_many_equals_scalar() -> None:
    """The vectorised worst positions equal motion.worst_positions (section 3.2.1)."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        a = rng.standard_normal((2, 2))
        cov = a @ a.T * 0.01
        m = rng.standard_normal(2)
        h = rng.uniform(-3, 3)
        left, right = worst_positions_many(m[None], cov[None], np.array([h]))
        l1, r1 = motion.worst_positions(m, cov, h)
        np.testing.assert_allclose(left[0], l1, atol=1e-12)
        np.testing.assert_allclose(right[0], r1, atol=1e-12)


def test_step_arc_ends_on_the_trajectory(corridor: ViewpointPlanner) -> None:
    """Eq. (1) driven with the planned (s, lambda) ends on the trajectory at the viewpoint."""
    x = np.array([1.0, 0.12, -0.05, 0.0])
    for s in (0.3, 0.6, 1.0):
        r = corridor.reach(x, s)
        assert r is not None
        s_e, lam, u = r
        assert s_e == pytest.approx(s, abs=1e-4)  # linear interpolation of s(u), < 0.1 mm
        assert abs(lam) <= corridor.lam_max + 1e-12
        end = motion.motion_model(x, np.array([s_e, lam, 0.0]), corridor.d)
        np.testing.assert_allclose(end[:2], corridor.trajectory.point(u), atol=1e-4)


def test_open_start_takes_s_max(corridor: ViewpointPlanner) -> None:
    """Well localised on the centre line, the first step is the full s_max."""
    plan = corridor.plan(np.zeros(4), np.diag([1e-6, 1e-6, 1e-7, 0.0]))
    assert plan.status == 'step'
    assert plan.s == pytest.approx(corridor.s_max, abs=1e-6)


def test_uncertainty_shortens_the_step(corridor: ViewpointPlanner) -> None:
    """The larger the uncertainty, the shorter the planned step (Fig. 1)."""
    steps = []
    for var in (1e-6, 1e-3, 3e-3, 6e-3):
        plan = corridor.plan(np.zeros(4), np.diag([var, var, var, 0.0]))
        steps.append(plan.s)
    assert steps == sorted(steps, reverse=True)
    assert steps[0] > steps[-1]


def test_no_safe_step_is_a_stop_with_a_reason(corridor: ViewpointPlanner) -> None:
    """With the 3-sigma ellipse already touching the walls, the plan is a stop, never a step."""
    plan = corridor.plan(np.array([2.0, 0.0, 0.0, 0.0]), np.diag([0.02, 0.02, 0.01, 0.0]))
    assert plan.status == 'stop'
    assert plan.s == 0.0
    assert 'no safe step' in plan.reason


def test_goal_within_tolerance(corridor: ViewpointPlanner) -> None:
    """Within goal_settle: 'goal'; within goal_tolerance: a safe step onto the goal if there is
    one, else 'goal'; farther: a step."""
    g = corridor.goal
    cfg = corridor.config
    small = np.diag([1e-6, 1e-6, 1e-7, 0.0])
    near = corridor.plan(np.array([g[0] - 0.5 * cfg.goal_settle, g[1], 0.0, 0.0]), small)
    assert near.status == 'goal' and near.s == 0.0
    x = np.array([g[0] - 0.5 * (cfg.goal_settle + cfg.goal_tolerance), g[1], 0.0, 0.0])
    onto = corridor.plan(x, small)
    assert onto.status == 'step'
    np.testing.assert_allclose(onto.viewpoint[:2], g, atol=1e-3)
    # beside the goal, heading away: the goal point is not reachable by one arc
    beside = corridor.plan(np.array([g[0], g[1] + 0.3, 1.2, 0.0]), small)
    assert beside.status == 'goal'


def test_last_step_ends_on_the_goal(corridor: ViewpointPlanner) -> None:
    """The last viewpoint is the goal itself."""
    plan = corridor.plan(np.array([7.3, 0.0, 0.0, 0.0]), np.diag([1e-6, 1e-6, 1e-7, 0.0]))
    assert plan.status == 'step'
    np.testing.assert_allclose(plan.viewpoint[:2], corridor.goal, atol=1e-3)


estimates = st.tuples(
    st.floats(0.0, 7.5),  # along the corridor [m]
    st.floats(-0.2, 0.2),  # lateral [m]
    st.floats(-0.25, 0.25),  # heading [rad]
    st.floats(1e-4, 0.11),  # sigma x [m]
    st.floats(1e-4, 0.11),  # sigma y [m]
    st.floats(1e-4, 0.1),  # sigma theta [rad]
    st.floats(-0.9, 0.9),  # correlation y-theta
)


def _state(e: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    ax, ay, th, sx, sy, sth, rho = e
    cov = np.diag([sx**2, sy**2, sth**2, 0.0])
    cov[1, 2] = cov[2, 1] = rho * sy * sth
    return np.array([ax, ay, th, 0.0]), cov


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(estimates)
def test_returned_step_is_safe(corridor: ViewpointPlanner, e: tuple[float, ...]) -> None:
    """Property: a returned step's worst positions, swept arc and recovery arcs are clear of the
    obstacle regions (checked independently with shapely), and the step 1 cm longer is rejected
    unless the step is s_max or ends on the goal."""
    x, cov = _state(e)
    plan = corridor.plan(x, cov)
    if plan.status != 'step':
        assert plan.s == 0.0
        return
    regions = _regions(corridor)
    for p in plan.worst_positions:
        assert not regions.intersects(Point(p))
    arc = arc_points(
        x[:3][None],
        np.array([plan.steering]),
        np.array([plan.s]),
        np.linspace(0, 1, 30),
        corridor.d,
    )[0]
    assert not regions.intersects(LineString(arc))
    recoveries = corridor.recovery_arcs(plan.viewpoint, plan.predicted_cov, plan.u)
    assert len(recoveries) == 2
    for line in recoveries:
        assert not regions.intersects(LineString(line))
    at_goal = plan.u >= corridor.table.length - 1e-9
    if plan.s < corridor.s_max - 1e-6 and not at_goal:
        code, _ = corridor.check_step(x, cov, plan.s + corridor.config.s_step)
        assert code != OK


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(estimates)
def test_fast_search_equals_linear_scan(corridor: ViewpointPlanner, e: tuple[float, ...]) -> None:
    """Property: the vectorised search returns exactly the linear scan's step."""
    x, cov = _state(e)
    fast = corridor.plan(x, cov)
    slow = corridor.plan_linear_scan(x, cov)
    assert fast.status == slow.status
    assert fast.s == pytest.approx(slow.s, abs=1e-9)
    assert fast.steering == pytest.approx(slow.steering, abs=1e-9)
    np.testing.assert_allclose(fast.predicted_cov, slow.predicted_cov, atol=1e-12)


def test_fast_search_equals_linear_scan_near_the_walls(corridor: ViewpointPlanner) -> None:
    """On a grid of offsets and uncertainties where the answer is in the middle of the range."""
    agree = 0
    cases = 0
    for ay in (-0.1, 0.0, 0.08):
        for sig in (0.03, 0.06, 0.09):
            x = np.array([3.0, ay, -ay, 0.0])
            cov = np.diag([sig**2, sig**2, (sig / 2) ** 2, 0.0])
            fast, slow = corridor.plan(x, cov), corridor.plan_linear_scan(x, cov)
            cases += 1
            agree += fast.status == slow.status and abs(fast.s - slow.s) < 1e-9
    assert agree == cases


def test_config_grid_reaches_s_min() -> None:
    """The candidate grid runs from s_max down to s_min in steps of s_step."""
    sc = load_scenario(CORRIDOR)
    traj = TargetTrajectory.straight((0.0, 0.0), sc.goal)
    vp = ViewpointPlanner(sc, traj, PlannerConfig(s_min=0.1, s_step=0.05))
    assert vp.candidates[0] == pytest.approx(sc.robot.s_max)
    assert vp.candidates[-1] == pytest.approx(0.1)
    assert np.allclose(np.diff(vp.candidates), -0.05)


# --- beyond the paper: end ellipse, landing, re-join manoeuvre -------------------------------


def test_dubins_paths_end_on_the_target_and_are_no_longer_than_a_detour() -> None:
    """Every shortest Dubins path integrates onto its target pose, and is never shorter than the
    straight distance."""
    from viewplan_ros import dubins

    rng = np.random.default_rng(4)
    for _ in range(300):
        a = np.r_[rng.uniform(-3, 3, 2), rng.uniform(-4, 4)]
        b = np.r_[rng.uniform(-3, 3, 2), rng.uniform(-4, 4)]
        r = rng.uniform(0.5, 2.0)
        pieces = dubins.shortest_path(a, b, r)
        assert pieces is not None
        end = dubins.integrate(a, pieces, r)
        np.testing.assert_allclose(end[:2], b[:2], atol=1e-6)
        assert abs((end[2] - b[2] + math.pi) % (2 * math.pi) - math.pi) < 1e-6
        assert sum(length for _, length in pieces) >= math.hypot(*(b[:2] - a[:2])) - 1e-9
        poses = dubins.sample(a, pieces, r, 0.05)
        np.testing.assert_allclose(poses[-1], end, atol=1e-9)


def test_the_end_ellipse_of_every_step_clears_the_obstacle_regions() -> None:
    """Beyond the paper, the whole k-sigma ellipse at the viewpoint is checked, not only its two
    worst positions across the trajectory (a step that overshoots along its travel into a gap's
    post collided in gap_field, seed 0, run 39)."""
    from viewplan_ros.trajectory import plan_target_trajectory
    from viewplan_ros.viewpoint import ellipse_rings

    sc = load_scenario(SCENARIOS / 'gap_field.yaml')
    vp = ViewpointPlanner(sc, plan_target_trajectory(sc))
    regions = vp.map.obstacle_regions  # the regions the simulator's collision check uses
    x = np.array([4.243, 2.480, 0.387, 0.0])
    cov = np.diag([0.002, 0.002, 0.0025, 0.0]) ** 2
    rng = np.random.default_rng(5)
    for _ in range(15):
        xe = x + np.r_[rng.normal(0.0, 0.02, 2), rng.normal(0.0, 0.05), 0.0]
        plan = vp.plan(xe, cov)
        if plan.status != 'step':
            continue
        ring = ellipse_rings(
            plan.viewpoint[None, :2], plan.predicted_cov[None, :2, :2], vp.config.k_sigma
        )[0]
        assert not regions.intersects(LineString(ring)), plan.reason


def test_a_step_landing_near_the_goal_needs_a_small_lateral_error(
    corridor: ViewpointPlanner,
) -> None:
    """A step whose viewpoint lies within goal_tolerance of the goal is taken only with a
    3-sigma lateral error within goal_landing; from farther, the robot lands short first."""
    small = np.diag([1e-6, 1e-6, 1e-7, 0.0])
    far = corridor.plan(np.array([6.8, 0.0, 0.0, 0.0]), small)
    assert far.status == 'step'
    assert far.u <= corridor.table.length - corridor.config.goal_tolerance + 1e-6
    near = corridor.plan(np.array([7.4, 0.0, 0.0, 0.0]), small)
    assert near.status == 'step'
    assert near.u == pytest.approx(corridor.table.length, abs=1e-6)
    lat = 3.0 * math.sqrt(near.predicted_cov[1, 1])
    assert lat <= corridor.config.goal_landing


def test_beside_the_goal_the_planner_comes_nearer_instead_of_stopping() -> None:
    """Passed beside the goal a little outside the tolerance, with a perfect estimate (open_hall,
    seed 0, run 32 stood there for ever): the plan is a safe step that ends nearer the goal."""
    from viewplan_ros.trajectory import plan_target_trajectory

    sc = load_scenario(SCENARIOS / 'open_hall.yaml')
    vp = ViewpointPlanner(sc, plan_target_trajectory(sc))
    x = np.array([19.753, 2.537, -0.408, 0.0])
    cov = np.diag([0.003, 0.003, 0.002, 0.0]) ** 2
    plan = vp.plan(x, cov)
    assert plan.status == 'step'
    assert vp.goal_distance(plan.viewpoint) < vp.goal_distance(x)


def test_rejoin_manoeuvre_when_no_single_arc_rejoins() -> None:
    """Heading 67 degrees off the trajectory at a corridor's mouth (lab_13m, seed 0, run 33),
    no single arc within the steering limit rejoins the trajectory and a perfect estimate
    would not change that: the plan is the first piece of a Dubins path, not a stop."""
    from viewplan_ros.trajectory import plan_target_trajectory

    sc = load_scenario(SCENARIOS / 'lab_13m.yaml')
    vp = ViewpointPlanner(sc, plan_target_trajectory(sc))
    x = np.array([4.132, -0.135, 1.172, 0.0])
    cov = np.diag([0.002, 0.001, 0.001, 0.0]) ** 2
    plan = vp.plan(x, cov)
    assert plan.status == 'step'
    assert plan.reason.startswith('re-join manoeuvre')
    assert plan.s >= vp.config.s_min
    assert abs(plan.steering) <= vp.lam_max + 1e-12


def test_a_stop_after_a_stop_looks_at_other_landmarks(corridor: ViewpointPlanner) -> None:
    """The second stop in a row avoids the landmarks of the first (that observation did not make
    a step safe), a step forgets them, and reset() starts a new run afresh."""
    x, cov = np.array([2.0, 0.0, 0.0, 0.0]), np.diag([0.02, 0.02, 0.01, 0.0])
    corridor.reset()
    first = corridor.plan(x, cov)
    second = corridor.plan(x, cov)
    assert first.status == second.status == 'stop'
    assert first.landmarks and second.landmarks
    assert not set(first.landmarks) & set(second.landmarks)
    assert 'others than the last stops' in second.reason
    # the pan follows the new choice, and the stop stays a stop (s = 0)
    assert second.s == 0.0
    assert second.viewpoint[3] == pytest.approx(x[3] + second.pan_increment)
    step = corridor.plan(np.zeros(4), np.diag([1e-4, 1e-4, 1e-5, 0.0]))
    assert step.status == 'step'
    again = corridor.plan(x, cov)
    assert again.landmarks == first.landmarks  # a fresh first stop
    corridor.reset()
    assert corridor.plan(x, cov).landmarks == first.landmarks
    corridor.reset()


def test_landmark_choice_avoids_the_given_ids() -> None:
    from viewplan_ros.landmarks import LandmarkPlanner

    sc = load_scenario(CORRIDOR)
    lp = LandmarkPlanner(sc)
    x, cov = np.zeros(4), np.diag([1e-4, 1e-4, 1e-5, 0.0])
    first = lp.select(x, cov)
    other = lp.select(x, cov, frozenset(first.ids))
    assert other.ids and not set(other.ids) & set(first.ids)
    every = frozenset(int(i) for i in lp.ids)
    assert lp.select(x, cov, every).ids == ()
