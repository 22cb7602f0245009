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

from viewplan_ros.core import motion
from viewplan_ros.core.motion_batch import predict_parts
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.planning.trajectory import TargetTrajectory
from viewplan_ros.planning.viewpoint import (
    OK,
    PlannerConfig,
    StopCounter,
    ViewpointPlanner,
    arc_points,
)

from planner_oracle import (
    box_support,
    check_step,
    plan_linear_scan,
    rings,
    worst,
    worst_positions_many,
)

SCENARIOS = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'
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


@pytest.mark.integration  # starts a process
def test_library_imports_no_rclpy() -> None:
    """viewpoint, landmarks and evaluate import without pulling in rclpy."""
    code = (
        'import sys; import viewplan_ros.planning.viewpoint, viewplan_ros.planning.landmarks, '
        'viewplan_ros.evaluation.monte_carlo; assert "rclpy" not in sys.modules'
    )
    subprocess.run([sys.executable, '-c', code], check=True)


def test_the_facade_reexports_the_names_that_moved() -> None:
    """What moved out of viewpoint into its parts is still imported from viewpoint, and is the
    same object (every caller sees one Plan class)."""
    from viewplan_ros.planning import manoeuvres, plans, viewpoint

    assert viewpoint.Plan is plans.Plan
    assert viewpoint.BACKUP_AFTER_STOPS == manoeuvres.BACKUP_AFTER_STOPS == 4
    assert viewpoint.BACKUP_TIGHTENING == manoeuvres.BACKUP_TIGHTENING == 0.99
    assert viewpoint.LandmarkChoice is plans.LandmarkChoice


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_box_support_bounds_the_sum(seed: int) -> None:
    """Property: along any direction n, no point of (prior k-sigma ellipse) + (convex hull of
    the box points) reaches beyond the support offset, which equals the ellipse's reach plus
    the best box point's, and the across-form reaches exactly as far along n."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((2, 2)) * rng.uniform(0.0, 0.1)
    prior = a @ a.T
    box = rng.standard_normal((8, 2)) * 0.05
    ang = rng.uniform(-math.pi, math.pi)
    n = np.array([math.cos(ang), math.sin(ang)])
    k = 4.0
    off = box_support(prior[None], box[None], n[None], k)[0]
    across = box_support(prior[None], box[None], n[None], k, across=True)[0]
    reach = float(n @ off)
    assert float(n @ across) == pytest.approx(reach, abs=1e-12)
    ell = k * math.sqrt(max(float(n @ prior @ n), 0.0))
    assert reach == pytest.approx(ell + float(np.max(box @ n)), abs=1e-12)
    lchol = np.linalg.cholesky(prior + 1e-15 * np.eye(2))
    z = rng.standard_normal((500, 2))
    z *= np.minimum(1.0, k / np.linalg.norm(z, axis=1))[:, None]
    w = rng.dirichlet(np.ones(8), 500)  # points of the box points' convex hull
    pts = z @ lchol.T + w @ box
    assert float(np.max(pts @ n)) <= reach + 1e-9


def test_input_box_corners_stay_inside_the_worst_positions() -> None:
    """From a precisely known pose, the ends of Eq. (1) for inputs at the corners of and
    inside the truncated input box lie within the planner's worst positions across the
    trajectory (to 2 mm) and inside its end ring, for steps of every length and steering."""
    sc = load_scenario(CORRIDOR)
    vp = ViewpointPlanner(sc, TargetTrajectory.straight((sc.start.x, sc.start.y), sc.goal))
    t = sc.noise.truncate_sigma
    x = np.array([1.0, 0.0, 0.0, 0.0])
    cov = np.diag([1e-8, 1e-8, 1e-8, 0.0])
    from shapely.geometry import Polygon

    for s in (0.1, 0.4, 1.0):
        for lam in (-0.4, 0.0, 0.25):
            parts = predict_parts(x, cov, np.array([s]), np.array([lam]), vp.d, vp.noise)
            mean = parts[0][0]
            tan = np.array([float(mean[2])])
            wl, wr, dth = worst(vp, *parts, tan)
            # the ring is the support points in 16 directions of 8 box points: the curved image
            # of the box's edges bulges beyond it by up to 22 mm on a 1 m step (measured)
            ring = Polygon(rings(vp, *parts)[0]).buffer(0.025)
            n = np.array([-math.sin(tan[0]), math.cos(tan[0])])
            std = np.sqrt(np.diag(vp.noise.input_covariance(s)))
            rng = np.random.default_rng(int(100 * s))
            draws = [(es, el) for es in (-t, t) for el in (-t, t)]
            draws += [tuple(e) for e in rng.uniform(-t, t, (40, 2))]
            for es, el in draws:
                u = np.array([s + es * std[0], lam + el * std[1], 0.0])
                end = motion.motion_model(x, u, vp.d)
                off = float(n @ (end[:2] - mean[:2]))
                assert float(n @ (wr[0] - mean[:2])) - 2e-3 <= off
                assert off <= float(n @ (wl[0] - mean[:2])) + 2e-3
                assert abs(end[2] - mean[2]) <= dth[0] + 1e-3
                assert ring.contains(Point(end[:2]))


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
    """Well localised on the centre line, the first step is (nearly) the full s_max: the
    paper's corridor leaves 0.45 m to either region, and Eq. (1) at the corner of the 3-sigma
    input box of a 1 m step ends 0.455 m across (0.314 m linearised), so 0.98 m is the
    farthest step that cannot touch a wall."""
    plan = corridor.plan(np.zeros(4), np.diag([1e-6, 1e-6, 1e-7, 0.0]))
    assert plan.status == 'step'
    assert 0.95 * corridor.s_max <= plan.s <= corridor.s_max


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


def test_the_goal_needs_its_worst_position_inside_the_tolerance(
    corridor: ViewpointPlanner,
) -> None:
    """At the goal with an uncertain estimate (3 sigma 0.6 m): a stop to observe, not the goal;
    the same estimate with a tight covariance is the goal. goal_sigma = 0 is the old rule."""
    g = corridor.goal
    x = np.array([g[0] - 0.05, g[1], 0.0, 0.0])
    wide = np.diag([0.2**2, 0.2**2, 1e-4, 0.0])
    corridor.reset()
    unsure = corridor.plan(x, wide)
    assert unsure.status == 'stop' and 'worst position' in unsure.reason
    assert corridor.goal_worst(x, wide) == pytest.approx(0.05 + 3 * 0.2)
    corridor.reset()
    assert corridor.plan(x, np.diag([1e-4, 1e-4, 1e-5, 0.0])).status == 'goal'
    import dataclasses

    old = ViewpointPlanner(
        corridor.scenario,
        corridor.trajectory,
        dataclasses.replace(corridor.config, goal_sigma=0.0),
        corridor.map,
    )
    assert old.plan(x, wide).status == 'goal'
    corridor.reset()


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
    code, info = check_step(corridor, x, cov, plan.s)
    if plan.reason.startswith('farthest safe step') or plan.reason.startswith('safe step'):
        assert code == OK
        recoveries = info.recoveries
        assert len(recoveries) == 2
        # the planner checks polylines of arc_samples points: the chord's sagitta on a 1 m arc
        # of the smallest radius (0.87 m) is 1.2 mm, so the finely sampled arc may enter a
        # region by that much (hypothesis found a recovery arc 0.2 mm from a wall, entering it)
        inner = regions.buffer(-0.002)
        for start, rec_lam, rec_s in recoveries:
            line = arc_points(start[None], rec_lam, rec_s, np.linspace(0, 1, 30), corridor.d)[0]
            assert not inner.intersects(LineString(line))
    at_goal = plan.u >= corridor.table.length - 1e-9
    if plan.s < corridor.s_max - 1e-6 and not at_goal:
        code, _ = check_step(corridor, x, cov, plan.s + corridor.config.s_step)
        assert code != OK


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(estimates)
def test_fast_search_equals_linear_scan(corridor: ViewpointPlanner, e: tuple[float, ...]) -> None:
    """Property: the vectorised search returns exactly the linear scan's step."""
    x, cov = _state(e)
    fast = corridor.plan(x, cov)
    slow = plan_linear_scan(corridor, x, cov)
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
            fast, slow = corridor.plan(x, cov), plan_linear_scan(corridor, x, cov)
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


@pytest.fixture(scope='module')
def doorway() -> ViewpointPlanner:
    """The planner on doorway_turn: a target trajectory with a turn."""
    from viewplan_ros.evaluation.monte_carlo import Simulator

    return Simulator(load_scenario(SCENARIOS / 'doorway_turn.yaml')).planner


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_recovery_arcs_are_the_shortest_single_arcs(doorway: ViewpointPlanner, seed: int) -> None:
    """3.2.2 step 3: each recovery arc (``SingleArcs.reach`` with ``shortest``) is the shortest
    single arc within the steering limit from its start to a scanned table point, computed point
    by point with :func:`viewplan_ros.core.motion.steering_for_chord`, and it ends on that
    point."""
    from viewplan_ros.planning.reach import RS

    vp = doorway
    tb = vp.table
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.0, tb.length, 6)
    pts = np.array([vp.trajectory.point(v) for v in u])
    tan = np.array([vp.trajectory.tangent(v) for v in u])
    lateral = rng.uniform(-0.6, 0.6, 6)
    starts = np.column_stack(
        [
            pts[:, 0] - np.sin(tan) * lateral,
            pts[:, 1] + np.cos(tan) * lateral,
            tan + rng.uniform(-1.0, 1.0, 6),
        ]
    )
    i0 = tb.nearest(starts[:, :2])
    target = vp.s_max
    rec = vp.arcs.reach(starts, np.full(6, target), i0=i0, stride=RS, past_goal=math.inf,
                    shortest=True)  # fmt: skip
    w = vp.arcs.window // RS + 2
    for r, start in enumerate(starts):
        best = math.inf
        for j in range(int(i0[r]), min(tb.n, int(i0[r]) + RS * w), RS):
            rel = tb.pts[j] - start[:2]
            chord = math.hypot(*rel)
            bearing = (math.atan2(rel[1], rel[0]) - start[2] + math.pi) % (2 * math.pi) - math.pi
            s_j, lam_j = motion.steering_for_chord(chord, bearing, vp.d)
            if chord > 1e-9 and abs(lam_j) <= vp.lam_max and abs(bearing - lam_j) < 0.45 * math.pi:
                best = min(best, s_j)
        assert rec.ok[r] == (best <= target)
        if rec.ok[r]:
            assert rec.s[r] == pytest.approx(best, rel=1e-12, abs=1e-12)
            assert abs(rec.steering[r]) <= vp.lam_max
            end = arc_points(start[None], rec.steering[r : r + 1], rec.s[r : r + 1],
                             np.array([1.0]), vp.d)[0, 0]  # fmt: skip
            assert np.linalg.norm(end - rec.point[r]) < 1e-9
            assert tb.u[tb.nearest(rec.point[r][None])[0]] == pytest.approx(rec.u[r])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_table_nearest_equals_the_tree_query(doorway: ViewpointPlanner, seed: int) -> None:
    """The table's nearest point by all distances (few query points) is the tree's; where two
    table points are equally near, the tree's choice (a table with a point every metre, queried
    half way between two: exactly equidistant)."""
    from scipy.spatial import cKDTree

    from viewplan_ros.planning.reach import Table

    rng = np.random.default_rng(seed)
    tb = doorway.table
    tree = cKDTree(tb.pts)
    for m in (1, 2, 4, 12):
        q = rng.uniform(-1.0, 1.0, (m, 2)) + tb.pts[rng.integers(0, tb.n, m)]
        assert np.array_equal(tb.nearest(q), tree.query(q)[1])
    coarse = Table(TargetTrajectory.straight((0.0, 0.0), (8.0, 0.0)), 1.0, 2.0)
    q = np.array([[rng.integers(0, 8) + 0.5, 0.0]])
    d2 = ((coarse.pts - q) ** 2).sum(axis=1)
    assert np.sort(d2)[0] == np.sort(d2)[1]  # a tie
    assert coarse.nearest(q)[0] == cKDTree(coarse.pts).query(q)[1][0]


# --- beyond the paper: end ellipse, landing, re-join manoeuvre -------------------------------


def test_dubins_paths_end_on_the_target_and_are_no_longer_than_a_detour() -> None:
    """Every shortest Dubins path integrates onto its target pose, and is never shorter than the
    straight distance."""
    from viewplan_ros.core import dubins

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
    from viewplan_ros.planning.bounds import ellipse_rings
    from viewplan_ros.planning.trajectory import plan_target_trajectory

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
    from viewplan_ros.planning.trajectory import plan_target_trajectory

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
    from viewplan_ros.planning.trajectory import plan_target_trajectory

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
    from viewplan_ros.planning.landmarks import LandmarkPlanner

    sc = load_scenario(CORRIDOR)
    lp = LandmarkPlanner(sc)
    x, cov = np.zeros(4), np.diag([1e-4, 1e-4, 1e-5, 0.0])
    first = lp.select(x, cov)
    other = lp.select(x, cov, frozenset(first.ids))
    assert other.ids and not set(other.ids) & set(first.ids)
    every = frozenset(int(i) for i in lp.ids)
    assert lp.select(x, cov, every).ids == ()


def test_stop_counter_counts_stops_without_progress() -> None:
    """Stops in a row count up while the estimate does not tighten; a stop planned from a
    covariance at most 0.9 of the previous stop's starts the count again; a step ends it."""
    c = StopCounter()
    same = np.diag([1e-4, 1e-4, 1e-5, 0.0])
    assert [c.update('stop', same) for _ in range(4)] == [1, 2, 3, 4]
    assert c.update('stop', 0.8 * same) == 1  # the last stop's observation helped
    assert c.update('stop', 0.79 * same) == 2  # 0.99 of the previous: no progress
    assert c.update('step', same) == 0
    assert c.update('stop', same) == 1
    assert c.update('goal', same) == 0


def test_past_the_goal_within_the_tolerance_is_the_goal(corridor: ViewpointPlanner) -> None:
    """An estimate past the goal's projection but within the goal tolerance is at the goal
    (no forward arc could end on it), answered without the search."""
    x = np.array([corridor.table.length + 0.12, 0.05, 0.0, 0.0])
    plan = corridor.plan(x, np.diag([1e-4, 1e-4, 1e-5, 0.0]))
    assert plan.status == 'goal' and plan.s == 0.0
    assert 'past the goal' in plan.reason


def test_untruncated_noise_uses_the_plain_eq3_ellipse() -> None:
    """With ``truncate_sigma: null`` there is no input box: the worst positions are those of
    the k-sigma ellipse of the whole Eq. (3) covariance, and both searches agree."""
    import dataclasses

    sc = load_scenario(CORRIDOR)
    sc = dataclasses.replace(sc, noise=dataclasses.replace(sc.noise, truncate_sigma=None))
    vp = ViewpointPlanner(sc, TargetTrajectory.straight((sc.start.x, sc.start.y), sc.goal))
    x = np.array([1.0, 0.05, 0.02, 0.0])
    cov = np.diag([4e-4, 4e-4, 1e-4, 0.0])
    parts = predict_parts(x, cov, np.array([0.6]), np.array([0.05]), vp.d, vp.noise, None)
    assert parts[3].shape == (1, 0, 3)
    tan = np.array([0.0])
    wl, wr, _ = worst(vp, *parts, tan)
    el, er = worst_positions_many(parts[0][:, :2], parts[1][:, :2, :2], tan, vp.config.k_sigma)
    np.testing.assert_allclose(wl, el)
    np.testing.assert_allclose(wr, er)
    fast, slow = vp.plan(x, cov), plan_linear_scan(vp, x, cov)
    assert fast.status == slow.status and fast.s == pytest.approx(slow.s, abs=1e-9)


# Estimates where every forward plan failed (seed 0, online, before the back-up manoeuvre):
# lab_13m run 312 facing a wall closer than its turning circle, gap_field run 6 past the goal
# beside it. Both stood there until the run was declared stuck.
TRAPS = {
    'lab_13m_312': (
        'lab_13m',
        [4.747530613689979, 0.281286546382384, 0.34832079958936285, -0.2610650346640222],
        [[9.716436923432626e-08, 4.122668364093832e-08, 5.050483133899468e-09],
         [4.122668364093832e-08, 8.649024511533054e-08, -2.4804494464975683e-08],
         [5.050483133899468e-09, -2.4804494464975683e-08, 7.312450368000865e-08]],
    ),
    'gap_field_6': (
        'gap_field',
        [9.204399012996497, 3.396794999268918, 0.020426635231439717, -1.5707963267948966],
        [[8.752449274360607e-07, -5.613348387205349e-07, -8.396289713881236e-08],
         [-5.613348387205349e-07, 2.159552808433622e-06, -2.454671611414356e-07],
         [-8.396289713881236e-08, -2.454671611414356e-07, 1.9247272511670956e-07]],
    ),
}  # fmt: skip


@pytest.fixture(scope='module', params=sorted(TRAPS))
def trap(request: pytest.FixtureRequest) -> tuple[ViewpointPlanner, np.ndarray, np.ndarray]:
    """A planner on a shipped scenario and a trapped estimate on it."""
    from viewplan_ros.planning.trajectory import plan_target_trajectory

    name, x, c3 = TRAPS[request.param]
    sc = load_scenario(SCENARIOS / f'{name}.yaml')
    cov = np.zeros((4, 4))
    cov[:3, :3] = c3
    return ViewpointPlanner(sc, plan_target_trajectory(sc)), np.array(x), cov


def test_trapped_robot_backs_up(
    trap: tuple[ViewpointPlanner, np.ndarray, np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    """No forward plan is safe (without the back-up manoeuvre the plan is a stop), so the plan
    reverses within the limits, and from its predicted end a perfect estimate has a forward
    plan or the goal (a normal step past the robot's projection when it has not passed the
    goal)."""
    vp, x, cov = trap
    vp.reset()
    plan = vp.plan(x, cov)
    assert plan.status == 'step' and plan.reason.startswith('back-up manoeuvre'), plan.reason
    assert -vp.s_max - 1e-12 <= plan.s <= -vp.config.s_min
    assert abs(plan.steering) <= vp.lam_max + 1e-12
    end = motion.motion_model(x, plan.command, vp.d)
    np.testing.assert_allclose(plan.viewpoint[:3], end[:3], atol=1e-9)
    vp.reset()
    follow = vp.plan(end, np.zeros((4, 4)))
    assert follow.status in ('step', 'goal') and not follow.reason.startswith('back-up')
    if vp.project(x) < vp.table.length - 1e-9:  # not yet past the goal: a normal step onwards
        assert vp.manoeuvres.clears(end, np.zeros((4, 4)), vp.project(x))
    vp.reset()
    monkeypatch.setattr(vp.manoeuvres, 'back_up', lambda x, cov: None)
    assert vp.plan(x, cov).status == 'stop'


def test_back_up_is_safe_under_its_uncertainty(
    trap: tuple[ViewpointPlanner, np.ndarray, np.ndarray],
) -> None:
    """Monte Carlo: truths drawn from the estimate (within the planner's k = 4 sigma) driven by
    inputs drawn from Eq. (4) truncated at 3 sigma never touch an obstacle region on the
    reverse arc (independent shapely check, 30 points per arc)."""
    vp, x, cov = trap
    vp.reset()
    plan = vp.plan(x, cov)
    assert plan.s < 0.0
    regions = _regions(vp)
    rng = np.random.default_rng(7)
    chol = np.linalg.cholesky(cov[:3, :3])
    fr = np.linspace(0.0, 1.0, 30)
    for _ in range(300):
        while True:
            z = rng.standard_normal(3)
            if z @ z <= vp.config.k_sigma**2:
                break
        truth = x[:3] + chol @ z
        u = motion.sample_input(plan.command, vp.noise, rng, 3.0)
        arc = arc_points(truth[None], u[1:2], u[0:1], fr, vp.d)[0]
        assert not regions.intersects(LineString(arc))


def test_back_up_is_never_chosen_when_a_forward_plan_exists(corridor: ViewpointPlanner) -> None:
    """On the open corridor from poses along the trajectory the plan is never a reverse."""
    rng = np.random.default_rng(3)
    for _ in range(30):
        x = np.array([rng.uniform(0.0, 7.0), rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.3), 0.0])
        cov = np.diag([0.02, 0.02, 0.01, 0.0]) ** 2
        corridor.reset()
        assert corridor.plan(x, cov).s >= 0.0


def test_stops_that_barely_tighten_back_up_and_stops_that_see_nothing_stand() -> None:
    """gap_field, seed 0, run 39 stood in the gap, each stop's observation tightening the
    estimate by under 10 %: after BACKUP_AFTER_STOPS such stops the plan backs up. The same
    stops with an estimate that does not tighten at all (nothing observed) stay stops."""
    from viewplan_ros.planning.trajectory import plan_target_trajectory
    from viewplan_ros.planning.viewpoint import BACKUP_AFTER_STOPS

    sc = load_scenario(SCENARIOS / 'gap_field.yaml')
    vp = ViewpointPlanner(sc, plan_target_trajectory(sc))
    x = np.array([4.83278376528523, 2.4827581421002156, 0.09597475004415065, 0.2895816047713189])
    cov = np.zeros((4, 4))
    cov[:3, :3] = [
        [0.00012663785201787024, 2.460793287650905e-05, 1.2914620916551924e-05],
        [2.460793287650905e-05, 5.608433269323239e-06, 2.2265210331405424e-06],
        [1.2914620916551924e-05, 2.2265210331405424e-06, 1.657872088141651e-06],
    ]
    vp.reset()
    seen = [vp.plan(x, cov) for _ in range(2 * BACKUP_AFTER_STOPS)]
    assert [p.status for p in seen] == ['stop'] * len(seen)
    vp.reset()
    plans = [vp.plan(x, cov * 0.95**k) for k in range(BACKUP_AFTER_STOPS)]
    assert [p.status for p in plans[:-1]] == ['stop'] * (BACKUP_AFTER_STOPS - 1)
    assert plans[-1].status == 'step' and plans[-1].s < 0.0, plans[-1].reason
    assert 'stops without progress' in plans[-1].reason
