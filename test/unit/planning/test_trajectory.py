"""Tests of the off-line target trajectory (section 3.1): geometry, shipped scenarios, errors."""

from __future__ import annotations

import copy
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point

from viewplan_ros.cli import plan as plan_cli
from viewplan_ros.core.errors import PlanningError, ScenarioError
from viewplan_ros.core.regions import PlanningMap, safety_margin
from viewplan_ros.core.scenario import Pose2D, load_scenario, parse_scenario
from viewplan_ros.planning import trajectory as tr
from viewplan_ros.planning.trajectory import Arc, Line, TargetTrajectory, plan_target_trajectory

SCENARIOS = sorted((Path(__file__).resolve().parents[3] / 'config' / 'scenarios').glob('*.yaml'))
NAMES = [p.stem for p in SCENARIOS]

# How close to equidistant the trajectory must stay inside narrow space [m] ("a few cm").
EQUIDISTANT_TOLERANCE = 0.03


@pytest.fixture(scope='module')
def planned() -> dict[str, tuple[PlanningMap, TargetTrajectory]]:
    """Every shipped scenario, planned once."""
    out = {}
    for path in SCENARIOS:
        sc = load_scenario(path)
        pm = PlanningMap.from_scenario(sc)
        out[path.stem] = (pm, plan_target_trajectory(sc, pm))
    return out


# --- the trajectory object ---------------------------------------------------------------------


def test_straight_queries() -> None:
    """A straight trajectory answers point, tangent, curvature and project exactly."""
    t = TargetTrajectory.straight((1.0, 1.0), (4.0, 5.0))
    assert t.length == pytest.approx(5.0)
    assert np.allclose(t.point(2.5), [2.5, 3.0])
    assert np.allclose(t.point(-1.0), [1.0, 1.0]) and np.allclose(t.point(9.0), [4.0, 5.0])
    assert t.tangent(1.0) == pytest.approx(math.atan2(4.0, 3.0))
    assert t.curvature(1.0) == 0.0
    s, lat = t.project((1.0 + 0.6 * 2 - 0.8, 1.0 + 0.8 * 2 + 0.6))  # 2 m along, 1 m left
    assert s == pytest.approx(2.0) and lat == pytest.approx(1.0)
    assert not t.is_narrow(0.0, t.length)


def _arc_chain() -> TargetTrajectory:
    a = Arc((1.0, 0.0), 0.0, 2.0, 1, 0.5 * math.pi * 2.0)
    end = a.end()
    b = Arc(end, a.end_heading(), 1.5, -1, 1.2)
    c = Line(b.end(), b.end_heading(), 1.0)
    return TargetTrajectory((Line((0.0, 0.0), 0.0, 1.0), a, b, c), ((2.0, 3.0),))


def test_arc_geometry() -> None:
    """Arc points lie on the circle; tangent and curvature match finite differences."""
    t = _arc_chain()
    for s in np.linspace(0.05, t.length - 0.05, 60):
        h = 1e-5
        p0, p1 = t.point(s - h), t.point(s + h)
        heading = math.atan2(*(p1 - p0)[::-1])
        assert math.cos(heading - t.tangent(s)) == pytest.approx(1.0, abs=1e-8)
        dk = (t.tangent(s + h) - t.tangent(s - h)) / (2 * h)
        assert dk == pytest.approx(t.curvature(s), abs=1e-4)
    assert t.is_narrow(2.5, 2.6) and t.is_narrow(0.0, 2.0) and not t.is_narrow(3.1, 4.0)
    s = np.linspace(-1.0, t.length + 1.0, 301)
    np.testing.assert_allclose(t.points(s), [t.point(v) for v in s], atol=1e-12)
    np.testing.assert_allclose(t.tangents(s), [t.tangent(v) for v in s], atol=1e-12)


_CHAIN = _arc_chain()
_DENSE = _CHAIN.points(np.linspace(0.0, _CHAIN.length, 8001))


@settings(max_examples=60, deadline=None)
@given(st.floats(-3.0, 5.0), st.floats(-3.0, 5.0))
def test_project_matches_dense_search(x: float, y: float) -> None:
    """project() finds the same nearest distance as a dense search, with the right side sign."""
    t = _CHAIN
    nearest = float(np.hypot(*(_DENSE - [x, y]).T).min())
    s, lat = t.project((x, y))
    assert np.hypot(*(t.point(s) - [x, y])) == pytest.approx(nearest, abs=2e-3)
    if 1e-3 < s < t.length - 1e-3:
        assert abs(lat) == pytest.approx(nearest, abs=2e-3)
        n = np.array([-math.sin(t.tangent(s)), math.cos(t.tangent(s))])
        if abs(lat) > 1e-3:
            assert np.sign((np.array([x, y]) - t.point(s)) @ n) == np.sign(lat)


def test_safety_margin_closed_form() -> None:
    """The margin is 3 sigma of the lateral error after s_max: s (1 + s / 2d) sigma_lambda."""
    sc = load_scenario(SCENARIOS[NAMES.index('corridor_8m')])
    noise, d = sc.motion_noise, sc.robot.wheelbase
    expect = 3.0 * noise.s_max * (1.0 + noise.s_max / (2.0 * d)) * noise.sigma_lambda
    assert safety_margin(noise, d) == pytest.approx(expect, rel=1e-9)
    doubled = dataclasses.replace(noise, sigma_lambda=2 * noise.sigma_lambda)
    assert safety_margin(doubled, d) == pytest.approx(2 * expect, rel=1e-9)


# --- shipped scenarios -------------------------------------------------------------------------


@pytest.mark.parametrize('name', NAMES)
def test_start_and_goal_on_trajectory(planned, name: str) -> None:
    """The trajectory begins at the start and ends at the goal."""
    pm, t = planned[name]
    sc = pm.scenario
    assert np.allclose(t.point(0.0), [sc.start.x, sc.start.y], atol=1e-9)
    assert np.allclose(t.point(t.length), sc.goal, atol=1e-9)
    heading_error = (t.tangent(0.0) - sc.start.theta + math.pi) % (2 * math.pi) - math.pi
    assert abs(heading_error) < 1e-6  # leaves the start along the robot's heading


@pytest.mark.parametrize('name', NAMES)
def test_tangent_continuity_and_curvature(planned, name: str) -> None:
    """Consecutive segments meet with equal position and heading; arcs respect the turn limit."""
    pm, t = planned[name]
    for a, b in zip(t.segments[:-1], t.segments[1:], strict=True):
        assert np.allclose(a.end(), b.start, atol=1e-9)
        assert a.end_heading() == pytest.approx(b.heading, abs=1e-9)
    for seg in t.segments:
        if isinstance(seg, Arc):
            assert seg.radius >= pm.turning_radius - 1e-9
            assert abs(t.curvature(0.0)) <= 1.0 / pm.turning_radius + 1e-9
    s, _ = t.sample(0.05)
    kappa = np.array([abs(t.curvature(v)) for v in s])
    assert kappa.max() <= 1.0 / pm.turning_radius + 1e-9


@pytest.mark.parametrize('name', NAMES)
def test_no_enlarged_region_outside_narrow_space(planned, name: str) -> None:
    """Outside narrow space the trajectory enters no enlarged region (1 cm grazing tolerance),
    and it never touches an obstacle region."""
    pm, t = planned[name]
    _, xy = t.sample(0.01)
    assert pm.clearance_many(xy).min() > 0.0
    allowed = pm.narrow_space.buffer(tr.NARROW_TOLERANCE)
    forbidden = pm.enlarged_regions.difference(allowed).buffer(-tr.INTRUSION_TOLERANCE)
    inside = shapely.intersects_xy(forbidden, xy[:, 0], xy[:, 1])
    assert not inside.any(), f'enters an enlarged region at {xy[inside][:3]}'


@pytest.mark.parametrize('name', NAMES)
def test_equidistant_in_narrow_space(planned, name: str) -> None:
    """Inside narrow space the two nearest obstacle regions are equally far, within a few cm."""
    pm, t = planned[name]
    s, xy = t.sample(0.01)
    narrow = pm.in_narrow(xy)
    if not narrow.any():
        assert t.narrow_spans == ()
        return
    d = pm.sides(xy[narrow])
    err = 0.5 * np.abs(d[:, 1] - d[:, 0])
    assert err.max() <= EQUIDISTANT_TOLERANCE, f'{err.max():.3f} m from equidistant'
    for a, b in t.narrow_spans:
        assert t.is_narrow(a, b)


def test_shipped_shapes(planned) -> None:
    """The shipped set covers the brief: a straight 8 m corridor, a ~13 m lab with narrow
    space between open parts, and maps with and without narrow space."""
    pm, t = planned['corridor_8m']
    assert t.length == pytest.approx(8.0, abs=1e-6) and len(t.segments) == 1
    pm, t = planned['lab_13m']
    assert 12.0 <= t.length <= 14.0
    assert any(isinstance(g, Arc) for g in t.segments) and len(t.narrow_spans) >= 1
    a, b = t.narrow_spans[0]
    assert a > 1.0 and b < t.length - 1.0  # open before and after
    assert len(planned) >= 4
    assert planned['open_hall'][1].narrow_spans == ()


def _sees_pair(pm: PlanningMap, p: np.ndarray, heading: float) -> bool:
    sc = pm.scenario
    cam = sc.camera
    half_fov = math.atan2(0.5 * cam.image_width, cam.focal_length_px)
    solids = shapely.union_all([g.buffer(-1e-3) for g in sc.obstacle_polygons()])
    bearings = []
    for lm in sc.landmarks:
        q = np.array([lm.x, lm.y])
        dist = float(np.hypot(*(q - p)))
        if not 0.3 < dist < 5.0:
            continue
        if solids.intersects(LineString([p, q])):
            continue  # occluded
        b = math.atan2(q[1] - p[1], q[0] - p[0]) - heading
        b = (b + math.pi) % (2 * math.pi) - math.pi
        if abs(b) <= cam.pan_limit + half_fov:
            bearings.append(b)
    bearings.sort()
    # two landmarks fit in one image (0.9 of the field of view, leaving room for the baseline)
    return any(
        b2 - b1 <= 0.9 * 2 * half_fov for b1, b2 in zip(bearings, bearings[1:], strict=False)
    )


@pytest.mark.parametrize('name', NAMES)
def test_landmarks(planned, name: str) -> None:
    """Landmarks lie on obstacle boundaries, span 0.1..2 m, and a pair is visible from most of
    the trajectory (f, image width and pan limit of the scenario's camera, 5 m range)."""
    pm, t = planned[name]
    sc = pm.scenario
    boundaries = shapely.union_all([g.boundary for g in sc.obstacle_polygons()])
    for lm in sc.landmarks:
        assert boundaries.distance(Point(lm.x, lm.y)) < 1e-6, f'landmark {lm.id} floats'
        assert 0.1 <= lm.z_min < lm.z_max <= 2.0
    s = np.arange(0.0, t.length, 0.25)
    seen = [_sees_pair(pm, t.point(v), t.tangent(v)) for v in s]
    assert np.mean(seen) >= 0.9, f'a pair is visible from only {np.mean(seen):.0%}'


def test_planning_is_deterministic(planned) -> None:
    """Planning the same scenario twice gives the same segments."""
    pm, t = planned['lab_13m']
    again = plan_target_trajectory(pm.scenario)
    assert again.segments == t.segments


# --- errors and the command line ---------------------------------------------------------------


def _data(name: str) -> dict:
    return yaml.safe_load(SCENARIOS[NAMES.index(name)].read_text())


def test_start_inside_obstacle_region() -> None:
    """A start inside an obstacle region is a ScenarioError naming the key."""
    sc = load_scenario(SCENARIOS[NAMES.index('corridor_8m')])
    bad = dataclasses.replace(sc, start=Pose2D(3.0, 0.5, 0.0))
    with pytest.raises(ScenarioError, match='start'):
        plan_target_trajectory(bad)
    bad = dataclasses.replace(sc, goal=(3.0, -0.45))
    with pytest.raises(ScenarioError, match='goal'):
        plan_target_trajectory(bad)


def test_start_inside_enlarged_region_escapes() -> None:
    """A start inside an enlarged region (not narrow) leaves it and then stays out of it."""
    sc = load_scenario(SCENARIOS[NAMES.index('corridor_8m')])
    moved = dataclasses.replace(sc, start=Pose2D(0.5, 0.3, 0.0))
    pm = PlanningMap.from_scenario(moved)
    assert pm.enlarged_regions.contains(Point(0.5, 0.3))
    t = plan_target_trajectory(moved, pm)
    assert np.allclose(t.point(0.0), [0.5, 0.3]) and np.allclose(t.point(t.length), sc.goal)
    _, xy = t.sample(0.02)
    far = np.hypot(*(xy - [0.5, 0.3]).T) > pm.safety_margin + sc.robot.half_width
    inner = pm.enlarged_regions.buffer(-tr.INTRUSION_TOLERANCE)
    assert not shapely.intersects_xy(inner, xy[far, 0], xy[far, 1]).any()


def test_start_in_narrow_space_follows_medial_axis() -> None:
    """Starting inside lab_13m's corridor, the trajectory runs along its centre line."""
    sc = load_scenario(SCENARIOS[NAMES.index('lab_13m')])
    moved = dataclasses.replace(sc, start=Pose2D(6.0, 0.0, 0.0))
    pm = PlanningMap.from_scenario(moved)
    t = plan_target_trajectory(moved, pm)
    assert t.narrow_spans and t.narrow_spans[0][0] == 0.0
    _, xy = t.sample(0.02)
    d = pm.sides(xy[pm.in_narrow(xy)])
    assert (0.5 * np.abs(d[:, 0] - d[:, 1])).max() <= EQUIDISTANT_TOLERANCE


def test_passage_narrower_than_robot() -> None:
    """Closing the gap of gap_field below the robot's width names that passage."""
    data = _data('gap_field')
    data['obstacles'][3] = [[4.6, 2.6], [5.0, 2.6], [5.0, 5.0], [4.6, 5.0]]  # gap 0.4 m < 0.5 m
    sc = parse_scenario(data, 'gap_field_closed.yaml')
    with pytest.raises(ScenarioError, match=r'obstacles\[2\] and obstacles\[3\].*narrower'):
        plan_target_trajectory(sc)


def test_no_path() -> None:
    """Closing the fence of gap_field leaves no trajectory, and the error says so."""
    data = _data('gap_field')
    data['obstacles'][3] = [[4.6, 2.2], [5.0, 2.2], [5.0, 5.0], [4.6, 5.0]]  # fence closed
    sc = parse_scenario(data, 'gap_field_fenced.yaml')
    with pytest.raises(ScenarioError, match='no trajectory.*separate'):
        plan_target_trajectory(sc)


def test_cli_ok(tmp_path: Path, capsys) -> None:
    """viewplan-plan prints length, segments and narrow share and writes the plot."""
    png = tmp_path / 'lab.png'
    assert (
        plan_cli.main(['--scenario', str(SCENARIOS[NAMES.index('lab_13m')]), '--plot', str(png)])
        == 0
    )
    out = capsys.readouterr().out
    assert 'length:' in out and 'segments:' in out and 'narrow:' in out
    assert png.stat().st_size > 10_000


def test_cli_bad_scenario(tmp_path: Path, capsys) -> None:
    """A bad scenario gives one line on stderr and exit status 2."""
    data = _data('corridor_8m')
    data['robot']['wheel_base'] = 0.5
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(data))
    assert plan_cli.main(['--scenario', str(bad)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and 'robot.wheel_base' in err
    assert plan_cli.main(['--scenario', str(tmp_path / 'missing.yaml')]) == 2


@pytest.mark.integration  # starts a process
def test_library_imports_no_rclpy() -> None:
    """trajectory, regions and plan_cli import no rclpy."""
    code = (
        'import sys, viewplan_ros.planning.trajectory, viewplan_ros.core.regions, '
        'viewplan_ros.cli.plan; '
        'sys.exit(1 if "rclpy" in sys.modules else 0)'
    )
    assert subprocess.run([sys.executable, '-c', code], check=False).returncode == 0


# --- property test: random rectangle maps ------------------------------------------------------

_rect = st.tuples(
    st.floats(1.0, 9.0), st.floats(-0.5, 6.5), st.floats(0.1, 3.0), st.floats(0.1, 3.0)
)


@settings(max_examples=20, deadline=None)
@given(st.lists(_rect, min_size=0, max_size=7), st.floats(0.0, 6.0), st.floats(0.0, 6.0))
def test_random_maps(rects, y0: float, y1: float) -> None:
    """On random rectangle maps the planner returns a valid trajectory or a clear error."""
    data = copy.deepcopy(_data('open_hall'))
    data['obstacles'] = [
        [[x, y], [x + w, y], [x + w, y + h], [x, y + h]] for x, y, w, h in rects
    ] + [[[-1.0, -1.0], [11.0, -1.0], [11.0, -0.7], [-1.0, -0.7]]]
    data['start'] = {'x': 0.3, 'y': y0, 'theta_deg': 0}
    data['goal'] = {'x': 9.7, 'y': y1}
    data['landmarks'] = []
    try:
        sc = parse_scenario(data, 'random.yaml')
        pm = PlanningMap.from_scenario(sc)
        t = plan_target_trajectory(sc, pm)
    except (PlanningError, ScenarioError) as exc:
        assert str(exc)
        return
    assert np.allclose(t.point(0.0), [0.3, y0]) and np.allclose(t.point(t.length), [9.7, y1])
    for a, b in zip(t.segments[:-1], t.segments[1:], strict=True):
        assert np.allclose(a.end(), b.start, atol=1e-9)
        assert a.end_heading() == pytest.approx(b.heading, abs=1e-9)
    for seg in t.segments:
        if isinstance(seg, Arc):
            assert seg.radius >= pm.turning_radius - 1e-9
    _, xy = t.sample(0.02)
    assert not pm.collides_xy_many(xy).any()
