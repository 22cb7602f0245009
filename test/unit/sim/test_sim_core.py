"""The simulated base's core (sim_nodes.base_core): Eq. (1)/(4) execution, viewpoints, refusal,
collision. No DDS."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from typing import Any

import numpy as np
import pytest
import shapely
from scipy import stats

from sim_nodes.base_core import (
    BaseCore,
    Collision,
    CycleStart,
    GoalReached,
    Mode,
    Refusal,
    Viewpoint,
    arc_states,
)
from viewplan_ros.core import motion
from viewplan_ros.core.scenario import Scenario, paper_settings, parse_scenario

NAMES = ['travel', 'steering', 'pan']

OPEN: dict[str, Any] = {
    'name': 'open_test',
    **paper_settings(noise={'sigma_pan_deg': 2}),
    'start': {'x': 0.0, 'y': 0.0, 'theta_deg': 0},
    'goal': {'x': 3.0, 'y': 0.0},
    'obstacles': [],
    'landmarks': [],
}

# a wall along y = 0.6 .. 0.9 (region from y = 0.35) and one along y = -0.9 .. -0.6
CORRIDOR = copy.deepcopy(OPEN) | {
    'name': 'corridor_test',
    'obstacles': [
        [[-1.0, 0.6], [9.0, 0.6], [9.0, 0.9], [-1.0, 0.9]],
        [[-1.0, -0.9], [9.0, -0.9], [9.0, -0.6], [-1.0, -0.6]],
    ],
}


def scenario(data: dict[str, Any], **noise: Any) -> Scenario:
    """A scenario from a dict, with noise keys overridden."""
    d = copy.deepcopy(data)
    d['noise'].update(noise)
    return parse_scenario(d, f'<{d["name"]}>')


def run_cycles(core: BaseCore, commands: list[list[float]], stamp0: float = 1.0) -> list[Any]:
    """Submit each command while waiting and let it run to the next viewpoint."""
    events: list[Any] = list(core.start())
    for k, u in enumerate(commands):
        out = core.submit(NAMES, u, stamp0 + k)
        assert out.status == 'started', out
        events.extend(out.events)
        events.extend(core.advance(core.cycle_time))
    return events


def test_skip_to_viewpoint_lands_where_advance_does() -> None:
    """skip_to_viewpoint (base_sim's skip_ahead) reaches the viewpoint at the same time and true
    and dead-reckoned pose as advancing in ticks, starts the pending command there, and the
    sampled true path lies on the same arc; a collision on the way stops it there too."""
    cores = [BaseCore(scenario(CORRIDOR), np.random.default_rng(5)) for _ in range(2)]
    for core in cores:
        core.start()
        core.submit(NAMES, [0.8, 0.2, 0.1], 1.0)
        core.advance(0.4)
        assert core.submit(NAMES, [0.5, -0.1, 0.0], 2.0).status == 'pending'
    ticked, skipped = cores
    end = skipped.cycle_end
    assert end == pytest.approx(ticked.time + 2.6)
    path = skipped.true_states_at([ticked.time + 0.2 * i for i in range(1, 13)])
    events_ticked = []
    for _ in range(13):
        events_ticked.extend(ticked.advance(0.2))
        if ticked.time < end - 1e-9:
            assert np.allclose(ticked.true_state, path[_], atol=1e-12)
    events_skipped = skipped.skip_to_viewpoint()
    kinds = [type(e) for e in events_skipped]
    assert kinds == [Viewpoint, CycleStart] == [type(e) for e in events_ticked]
    assert skipped.time == end and events_skipped[0].time == events_ticked[0].time == end
    assert np.allclose(events_skipped[0].true_state, events_ticked[0].true_state, atol=1e-12)
    assert np.allclose(events_skipped[0].odom_cov, events_ticked[0].odom_cov, atol=1e-12)
    assert np.allclose(events_skipped[1].executed, events_ticked[1].executed)
    assert skipped.cycle_end == pytest.approx(end + skipped.cycle_time)
    waiting = BaseCore(scenario(OPEN), np.random.default_rng(5))
    assert waiting.cycle_end is None and waiting.skip_to_viewpoint() == []
    wall = BaseCore(
        scenario(CORRIDOR, sigma_s=0.0, sigma_steering_deg=0.0), np.random.default_rng(1)
    )
    wall.start()
    wall.submit(NAMES, [1.0, 0.5, 0.0], 1.0)  # turns into the left wall within the cycle
    hit = wall.skip_to_viewpoint()
    assert [type(e) for e in hit][:1] == [Collision] and wall.mode is Mode.STOPPED


@pytest.mark.integration  # starts a process
def test_library_imports_no_rclpy() -> None:
    """The simulator's library modules import no rclpy."""
    code = (
        'import sys, sim_nodes.base_core, sim_nodes.render; '
        "assert 'rclpy' not in sys.modules, 'rclpy imported'"
    )
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)


def test_executed_input_statistics_match_eq4() -> None:
    """Over 2000 commands the executed input's mean and covariance are Eq. (4)'s, truncated."""
    sc = scenario(OPEN)
    core = BaseCore(sc, np.random.default_rng(7))
    n = 2000
    commands = [[0.6, 0.1, 0.1 if k % 2 == 0 else -0.1] for k in range(n)]
    starts = [e for e in run_cycles(core, commands) if isinstance(e, CycleStart)]
    assert len(starts) == n
    err = np.array([e.executed - e.commanded for e in starts])
    cov_eq4 = sc.motion_noise.input_covariance(0.6)  # Eq. (4)
    trunc = sc.noise.truncate_sigma
    shrink = float(stats.truncnorm(-trunc, trunc).var())  # variance of a 3-sigma truncated N(0,1)
    expected = cov_eq4 * shrink
    std = np.sqrt(np.diag(expected))
    assert np.all(np.abs(err) <= trunc * np.sqrt(np.diag(cov_eq4)) + 1e-12)
    # mean: within 4 standard errors of 0
    assert np.all(np.abs(err.mean(axis=0)) < 4.0 * std / math.sqrt(n)), err.mean(axis=0)
    sample = np.cov(err.T)
    # variances: the standard error of a variance estimate is sqrt(2 / n) relative
    rel = np.diag(sample) / np.diag(expected) - 1.0
    assert np.all(np.abs(rel) < 4.0 * math.sqrt(2.0 / n)), rel
    # independence (Eq. 4 is diagonal): |correlation| within 4 / sqrt(n)
    corr = sample / np.outer(np.sqrt(np.diag(sample)), np.sqrt(np.diag(sample)))
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 4.0 / math.sqrt(n)), corr


def test_variance_grows_with_travel() -> None:
    """sigma_s^2 is proportional to s (Eq. 4): halving s halves the travel variance."""
    sc = scenario(OPEN, sigma_pan_deg=0)
    var = []
    for s in (0.4, 0.8):
        core = BaseCore(sc, np.random.default_rng(3))
        starts = [e for e in run_cycles(core, [[s, 0.0, 0.0]] * 1500) if isinstance(e, CycleStart)]
        var.append(np.var([e.executed[0] - s for e in starts]))
    assert var[1] / var[0] == pytest.approx(2.0, rel=0.2)


def test_untruncated_noise_exceeds_three_sigma() -> None:
    """truncate_sigma: null draws the plain Gaussian, whose tails pass 3 sigma."""
    sc = scenario(OPEN, truncate_sigma=None)
    core = BaseCore(sc, np.random.default_rng(5))
    starts = [e for e in run_cycles(core, [[1.0, 0.0, 0.0]] * 3000) if isinstance(e, CycleStart)]
    z = np.array([(e.executed[1] - e.commanded[1]) / sc.noise.sigma_steering for e in starts])
    assert np.abs(z).max() > 3.0


def test_intermediate_poses_lie_on_the_arc() -> None:
    """Sub-step poses are Eq. (1) for the travelled fraction; the odometry dead-reckons the
    command with Eq. (3) covariance."""
    sc = scenario(OPEN)
    core = BaseCore(sc, np.random.default_rng(11))
    core.start()
    x0 = core.true_state
    out = core.submit(NAMES, [0.9, 0.25, 0.3], 1.0)
    ue = out.events[0].executed
    uc = np.array([0.9, 0.25, 0.3])
    for frac in (0.1, 0.37, 0.5, 0.99):
        core.advance(frac * core.cycle_time - (core.time - out.events[0].time))
        part = np.array([frac * ue[0], ue[1], frac * ue[2]])
        np.testing.assert_allclose(core.true_state, motion.motion_model(x0, part, 0.5), atol=1e-9)
        odom, cov = core.odometry()
        pc = np.array([frac * uc[0], uc[1], frac * uc[2]])
        m, p = motion.predict(x0, np.zeros((4, 4)), pc, 0.5, sc.motion_noise)
        np.testing.assert_allclose(odom, m, atol=1e-9)
        np.testing.assert_allclose(cov, p, atol=1e-12)
    events = core.advance(core.cycle_time)
    vp = [e for e in events if isinstance(e, Viewpoint)]
    assert len(vp) == 1 and vp[0].index == 1
    assert vp[0].time == pytest.approx(out.events[0].time + sc.robot.cycle_time)
    np.testing.assert_allclose(vp[0].true_state, motion.motion_model(x0, ue, 0.5), atol=1e-9)


def test_arc_states_match_motion_model() -> None:
    """The vectorised arc is the library's Eq. (1), including near lambda = 0."""
    rng = np.random.default_rng(2)
    for _ in range(200):
        x0 = rng.uniform(-2, 2, 4)
        u = np.array([rng.uniform(0, 1), rng.choice([0.0, 1e-7, rng.uniform(-0.5, 0.5)]), 0.2])
        tau = rng.uniform(0, 1)
        part = np.array([tau * u[0], u[1], tau * u[2]])
        got = arc_states(x0, u, np.array([tau]), 0.5)[0]
        np.testing.assert_allclose(got, motion.motion_model(x0, part, 0.5), atol=1e-12)


def test_waits_at_viewpoint_without_command() -> None:
    """With no next command the base stops at the viewpoint and stays there."""
    core = BaseCore(scenario(OPEN), np.random.default_rng(0))
    events = run_cycles(core, [[0.8, 0.1, 0.0]])
    at = core.true_state
    later = core.advance(100.0)
    assert later == []
    assert core.mode is Mode.WAITING
    np.testing.assert_array_equal(core.true_state, at)
    assert core.speed == 0.0
    assert [e.index for e in events if isinstance(e, Viewpoint)] == [0, 1]


def test_pending_command_starts_at_the_viewpoint() -> None:
    """A command received while moving starts exactly when the base reaches the viewpoint."""
    core = BaseCore(scenario(OPEN), np.random.default_rng(0))
    core.start()
    first = core.submit(NAMES, [0.5, 0.0, 0.0], 1.0)
    core.advance(1.0)
    assert core.submit(NAMES, [0.7, 0.0, 0.0], 2.0).status == 'pending'
    assert core.submit(NAMES, [0.6, 0.0, 0.0], 2.0).status == 'pending'  # a re-plan replaces
    assert core.counters.replaced == 1
    events = core.advance(5.0)
    start = [e for e in events if isinstance(e, CycleStart)]
    assert len(start) == 1
    assert start[0].time == pytest.approx(first.events[0].time + 3.0)
    assert start[0].commanded[0] == pytest.approx(0.6)


def test_stale_command_is_ignored() -> None:
    """A command not newer than the executing one is ignored and the base carries on."""
    core = BaseCore(scenario(OPEN), np.random.default_rng(0))
    core.start()
    core.submit(NAMES, [0.5, 0.0, 0.0], 5.0)
    out = core.submit(NAMES, [0.5, 0.0, 0.0], 5.0)
    assert out.status == 'stale'
    assert core.mode is Mode.MOVING and core.counters.stale == 1


def test_command_before_start_triggers_the_first_viewpoint() -> None:
    """A command that arrives before the start-up trigger first captures viewpoint 0."""
    core = BaseCore(scenario(OPEN), np.random.default_rng(0))
    out = core.submit(NAMES, [0.5, 0.0, 0.0], 1.0)
    assert isinstance(out.events[0], Viewpoint) and out.events[0].index == 0
    assert isinstance(out.events[1], CycleStart)


@pytest.mark.parametrize(
    ('names', 'values', 'reason'),
    [
        (NAMES, [math.nan, 0.0, 0.0], 'non-finite'),
        (NAMES, [0.5, math.inf, 0.0], 'non-finite'),
        (NAMES, [-1.0 - 1e-6, 0.0, 0.0], 's_max'),
        (NAMES, [1.0 + 1e-6, 0.0, 0.0], 's_max'),
        (NAMES, [0.5, math.radians(30.01), 0.0], 'max_steering'),
        (NAMES, [0.5, -math.radians(31), 0.0], 'max_steering'),
        (NAMES, [0.5, 0.0, math.radians(91)], 'pan_limit'),
        (['travel', 'steering'], [0.5, 0.0], 'joint'),
        (['travel', 'steer', 'pan'], [0.5, 0.0, 0.0], 'joint'),
        (['travel', 'steering', 'pan', 'x'], [0.5, 0.0, 0.0, 0.0], 'joint'),
        (['travel', 'travel', 'pan'], [0.5, 0.0, 0.0], 'joint'),
        (NAMES, [0.5, 0.0], 'positions'),
    ],
)
def test_bad_command_is_refused_and_stops(
    names: list[str], values: list[float], reason: str
) -> None:
    """A bad command is refused (never clamped); the base halts at once and stays stopped."""
    core = BaseCore(scenario(OPEN), np.random.default_rng(0))
    core.start()
    core.submit(NAMES, [1.0, 0.2, 0.0], 1.0)
    core.advance(1.0)  # moving
    here = core.true_state
    out = core.submit(names, values, 2.0)
    assert out.status == 'refused' and reason in out.reason, out
    assert isinstance(out.events[0], Refusal)
    assert core.mode is Mode.STOPPED and core.counters.refused == 1
    assert core.advance(10.0) == []
    np.testing.assert_array_equal(core.true_state, here)
    assert core.submit(NAMES, [0.5, 0.0, 0.0], 3.0).status == 'refused'
    np.testing.assert_array_equal(core.advance(10.0), [])
    np.testing.assert_array_equal(core.true_state, here)


def test_commands_at_the_limits_are_accepted() -> None:
    """s = s_max, |lambda| = max_steering and pan = pan_limit exactly are valid."""
    sc = scenario(OPEN)
    core = BaseCore(sc, np.random.default_rng(0))
    core.start()
    lim = [sc.robot.s_max, -sc.robot.max_steering, sc.camera.pan_limit]
    assert core.submit(NAMES, lim, 1.0).status == 'started'


def test_reverse_command_backs_along_the_arc() -> None:
    """A negative travel (the planner's back-up manoeuvre) drives backwards along the arc of
    Eq. (1): the end is the motion model's, the body turns the other way, and the path length
    counts the distance driven."""
    sc = scenario(OPEN, sigma_s=0.0, sigma_steering_deg=0.0, sigma_pan_deg=0.0)
    core = BaseCore(sc, np.random.default_rng(0))
    start = core.true_state.copy()
    u = [-0.6, 0.5 * sc.robot.max_steering, 0.0]
    run_cycles(core, [u])
    want = motion.motion_model(start, np.array(u), sc.robot.wheelbase)
    np.testing.assert_allclose(core.true_state, want, atol=1e-12)
    assert core.true_state[0] < start[0] and core.true_state[2] < start[2]
    assert core.counters.path_length == pytest.approx(0.6)
    rev = [-sc.robot.s_max, sc.robot.max_steering, 0.0]
    assert BaseCore(sc, np.random.default_rng(0)).submit(NAMES, rev, 1.0).status == 'started'


def test_pan_limit_applies_to_the_resulting_angle() -> None:
    """Two pan increments of 60 deg exceed a 90 deg limit even though each is within it."""
    core = BaseCore(scenario(OPEN), np.random.default_rng(0))
    core.start()
    assert core.submit(NAMES, [0.5, 0.0, math.radians(60)], 1.0).status == 'started'
    out = core.submit(NAMES, [0.5, 0.0, math.radians(60)], 2.0)  # pending: from 60 deg
    assert out.status == 'refused' and 'resulting pan' in out.reason


def test_collision_is_detected_where_it_happens() -> None:
    """Steering into the wall: a collision at the region boundary, reported with time and place;
    the base stops there."""
    sc = scenario(CORRIDOR)
    core = BaseCore(sc, np.random.default_rng(0))
    core.start()
    out = core.submit(NAMES, [1.0, sc.robot.max_steering, 0.0], 1.0)
    t0 = out.events[0].time
    events = core.advance(10.0)
    hits = [e for e in events if isinstance(e, Collision)]
    assert len(hits) == 1 and not any(isinstance(e, Viewpoint) for e in events)
    hit = hits[0]
    assert t0 < hit.time < t0 + sc.robot.cycle_time
    region = sc.obstacle_regions()[hit.region]
    assert region.distance(shapely.Point(hit.x, hit.y)) == 0.0
    assert region.exterior.distance(shapely.Point(hit.x, hit.y)) < 1e-5  # at the entry point
    assert hit.y == pytest.approx(0.35, abs=1e-5)
    assert core.mode is Mode.STOPPED and core.counters.collisions == 1
    assert 'collision' in core.fault
    assert core.submit(NAMES, [0.5, 0.0, 0.0], 2.0).status == 'refused'
    np.testing.assert_allclose(core.true_state[:2], [hit.x, hit.y])


def test_straight_drive_in_the_corridor_is_clear() -> None:
    """Driving down the middle never touches a region; the clearance is the true one."""
    sc = scenario(CORRIDOR, sigma_s=0.0, sigma_steering_deg=0.0, sigma_pan_deg=0.0)
    core = BaseCore(sc, np.random.default_rng(0))
    events = run_cycles(core, [[1.0, 0.0, 0.0]] * 5)
    assert not any(isinstance(e, Collision) for e in events)
    assert core.counters.min_clearance == pytest.approx(0.35)
    assert core.counters.path_length == pytest.approx(5.0)


def test_goal_reached_is_reported_once() -> None:
    """The goal event fires at the first stop within the tolerance of the goal."""
    sc = scenario(OPEN, sigma_s=0.0, sigma_steering_deg=0.0, sigma_pan_deg=0.0)
    core = BaseCore(sc, np.random.default_rng(0), goal_tolerance=0.2)
    events = run_cycles(core, [[1.0, 0.0, 0.0]] * 4)
    goals = [e for e in events if isinstance(e, GoalReached)]
    assert len(goals) == 1 and goals[0].distance == pytest.approx(0.0, abs=1e-9)
    assert core.goal_reached_at == pytest.approx(goals[0].time)


def test_same_seed_same_run() -> None:
    """The executed inputs depend only on the seed and the commands."""
    sc = scenario(OPEN)
    runs = []
    for _ in range(2):
        core = BaseCore(sc, np.random.default_rng(42))
        run_cycles(core, [[0.7, 0.1, 0.0]] * 10)
        runs.append(core.true_state)
    np.testing.assert_array_equal(runs[0], runs[1])
