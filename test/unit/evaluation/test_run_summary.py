"""The bringup's summary, progress and plot from synthetic runs (no DDS)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from viewplan_ros.core import motion
from viewplan_ros.core.scenario import Scenario, parse_scenario
from viewplan_ros.evaluation.run_summary import (
    SUMMARY_FIELDS,
    CommandSample,
    PoseSample,
    RunLog,
    along_trajectory,
    min_clearance,
    path_length,
    perception_line,
    plot_run,
    run_entry,
    status_line,
    summarize,
    viewpoint_ellipses,
)


@pytest.fixture
def corridor(repo: Path) -> Scenario:
    """corridor_8m with its walls' faces at |y| = 0.6 m (this test's own geometry, whatever the
    shipped file says): the obstacle regions end at |y| = 0.6 - 0.25 = 0.35 m."""
    data = yaml.safe_load((repo / 'config' / 'scenarios' / 'corridor_8m.yaml').read_text())
    data['robot']['half_width'] = 0.25
    data['obstacles'] = [
        [[-1, 0.6], [9, 0.6], [9, 0.9], [-1, 0.9]],
        [[-1, -0.9], [9, -0.9], [9, -0.6], [-1, -0.6]],
    ]
    data['landmarks'] = [{'id': 1, 'x': 2.0, 'y': 0.6, 'z_min': 0.2, 'z_max': 1.8}]
    data['start'], data['goal'] = {'x': 0, 'y': 0, 'theta_deg': 0}, {'x': 8, 'y': 0}
    return parse_scenario(data, 'corridor_test')


def _straight_log(sc: Scenario, y: float = 0.0, steps: int = 8) -> RunLog:
    """A run along y = ``y`` from x = 0 to x = ``steps``, one viewpoint per metre, T = 3 s."""
    log = RunLog(sc)
    t_cap = 10.0  # first viewpoint at t = 10 s (base_sim's start time need not be 0)
    for k in range(steps + 1):
        t = t_cap + 3.0 * k
        log.triggers.append((t, float(k), y))
        cov = np.diag([0.01 * (k + 1), 0.02 * (k + 1), 1e-4])
        log.poses.append(PoseSample(t, np.array([float(k), y, 0.0]), cov))
        if k < steps:
            log.commands.append(CommandSample(t, np.array([1.0, 0.0, 0.0]), 1.0 / 3.0))
    for x in np.linspace(0.0, float(steps), 81):
        log.truth.append((t_cap + 3.0 * x, float(x), y, 0.0))
    log.trajectory = np.array([[0.0, 0.0], [8.0, 0.0]])
    return log


def test_run_entry_straight_run(corridor: Scenario) -> None:
    """Fields of a straight 8 m run that reached the goal: exact values."""
    log = _straight_log(corridor)
    log.reached_goal, log.goal_time = True, 10.0 + 24.0
    e = run_entry(log)
    assert e['reached_goal'] is True
    assert e['collisions'] == 0
    assert e['viewpoints'] == 9
    assert e['time_to_goal_s'] == pytest.approx(24.0)
    assert e['path_length_m'] == pytest.approx(8.0)
    assert e['min_clearance_m'] == pytest.approx(0.35)


def test_clearance_and_length_of_a_wiggle(corridor: Scenario) -> None:
    """A zig-zag: length by Pythagoras, clearance from its point closest to a wall region."""
    xy = np.array([[0.0, 0.0], [1.0, 0.1], [2.0, -0.2], [3.0, 0.0]])
    expected = math.hypot(1, 0.1) + math.hypot(1, 0.3) + math.hypot(1, 0.2)
    assert path_length(xy) == pytest.approx(expected)
    assert min_clearance(corridor, xy) == pytest.approx(0.35 - 0.2)
    inside = np.array([[0.0, 0.0], [1.0, 0.5]])  # enters the left wall's region
    assert min_clearance(corridor, inside) == 0.0


def test_collision_and_unreached_goal(corridor: Scenario) -> None:
    """A collision zeroes the clearance and is never a reached goal; no goal time without goal."""
    log = _straight_log(corridor, y=0.1, steps=4)
    e = run_entry(log)
    assert e['reached_goal'] is False and e['time_to_goal_s'] is None
    assert e['min_clearance_m'] == pytest.approx(0.25)
    assert e['path_length_m'] == pytest.approx(4.0)
    log.collisions, log.reached_goal, log.goal_time = 1, True, 20.0
    e = run_entry(log)
    assert e['collisions'] == 1 and e['min_clearance_m'] == 0.0
    assert e['reached_goal'] is False and e['time_to_goal_s'] is None


def test_summary_matches_design_fields_and_means(corridor: Scenario) -> None:
    """Summary keys are docs/interfaces.md's (viewplan-evaluate's); means and counts over runs."""
    from viewplan_ros.evaluation import monte_carlo as evaluate

    a = _straight_log(corridor)
    a.reached_goal, a.goal_time = True, 34.0
    b = _straight_log(corridor, y=0.1, steps=4)
    b.collisions = 1
    s = summarize('corridor_8m', [run_entry(a), run_entry(b)])
    assert tuple(s) == SUMMARY_FIELDS == evaluate.SUMMARY_FIELDS
    assert s['planner'] == 'online' and s['runs'] == 2
    assert s['reached_goal'] == 1 and s['collisions'] == 1
    assert s['viewpoints'] == pytest.approx((9 + 5) / 2)
    assert s['time_to_goal_s'] == pytest.approx(24.0)
    assert s['path_length_m'] == pytest.approx((8.0 + 4.0) / 2)
    assert s['min_clearance_m'] == 0.0
    assert [tuple(r) for r in s['per_run']] == [evaluate.RUN_FIELDS] * 2
    json.dumps(s, allow_nan=False)  # strict JSON
    empty = summarize('x', [])
    assert empty['runs'] == 0 and empty['min_clearance_m'] is None


def test_predicted_ellipse_is_the_pose_carried_through_the_command(corridor: Scenario) -> None:
    """Predicted at k+1 = Eq. (1)/(3) from pose k through U_k; a re-published pose (late
    detection) uses the first publication as the prediction."""
    log = _straight_log(corridor, steps=3)
    ells = viewpoint_ellipses(corridor, log.poses, log.commands)
    assert len(ells) == 4 and ells[0].predicted is None
    x4 = np.zeros(4)
    c4 = np.zeros((4, 4))
    x4[:3], c4[:3, :3] = log.poses[0].xyt, log.poses[0].cov
    mean, cov = motion.predict(x4, c4, log.commands[0].u, 0.5, corridor.motion_noise)
    np.testing.assert_allclose(ells[1].predicted, mean[:3])
    np.testing.assert_allclose(ells[1].predicted_cov, cov[:3, :3])
    late = PoseSample(log.poses[2].stamp, np.array([2.01, 0.0, 0.0]), np.eye(3) * 1e-3)
    ells = viewpoint_ellipses(corridor, [*log.poses, late], log.commands)
    assert ells[2].predicted is log.poses[2].xyt
    np.testing.assert_allclose(ells[2].estimate, late.xyt)


def test_status_line_and_progress(corridor: Scenario) -> None:
    """The status line shows viewpoints, distance along the trajectory and to goal, speed, 3σ."""
    log = _straight_log(corridor, steps=3)
    line = status_line(log, 1.5)
    sig = 3.0 * math.sqrt(0.08)  # 3σ of the last pose's larger variance
    assert 'viewpoints   4' in line
    assert 'along  3.00/8.00 m' in line
    assert 'to goal  5.00 m' in line
    assert 'speed 0.33 m/s' in line
    assert f'3σ {sig:5.3f} m' in line
    assert along_trajectory(np.array([[0, 0], [3, 0], [3, 4]]), (3.5, 2.0)) == (
        pytest.approx(5.0),
        pytest.approx(7.0),
    )
    assert '\n' not in status_line(RunLog(corridor), 0.0)


def test_plot_writes_png(corridor: Scenario, tmp_path: Path) -> None:
    """The plot is a PNG file, for a full run and for a run that never started."""
    log = _straight_log(corridor)
    out = tmp_path / 'run.png'
    plot_run(log, out)
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert out.stat().st_size > 20_000
    empty = tmp_path / 'empty.png'
    plot_run(RunLog(corridor), empty)
    assert empty.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.mark.integration  # starts a process
def test_run_summary_imports_no_rclpy() -> None:
    """run_summary is library code: importing it does not load rclpy."""
    code = 'import sys, viewplan_ros.evaluation.run_summary; print("rclpy" in sys.modules)'
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'False'


def test_base_sim_figures_win_over_late_samples(corridor: Scenario) -> None:
    """When base_sim reported its true travel and clearance, the summary uses them: the
    monitor's ground_truth samples may start after the robot has already moved."""
    log = RunLog(corridor)
    for i in range(5):  # samples from x = 3 m on: the first 3 m were missed
        log.truth.append((float(i), 3.0 + i, 0.0, 0.0))
    plain = run_entry(log)
    log.sim_path_length = 7.0
    log.sim_min_clearance = 0.05
    e = run_entry(log)
    assert plain['path_length_m'] == pytest.approx(4.0)
    assert e['path_length_m'] == 7.0
    assert e['min_clearance_m'] == pytest.approx(min(0.05, plain['min_clearance_m']))


# --- perception against the truth (PERCEPTION_FIELDS) ------------------------------------------


@pytest.fixture
def two_marks(corridor: Scenario, repo: Path) -> Scenario:
    """The test corridor with two landmarks 1 m apart on the left wall face (y = 0.6)."""
    data = yaml.safe_load((repo / 'config' / 'scenarios' / 'corridor_8m.yaml').read_text())
    data['obstacles'] = [list(map(list, o)) for o in corridor.obstacles]
    data['landmarks'] = [
        {'id': 1, 'x': 2.0, 'y': 0.6, 'z_min': 0.2, 'z_max': 1.8},
        {'id': 2, 'x': 3.0, 'y': 0.6, 'z_min': 0.2, 'z_max': 1.8},
    ]
    return parse_scenario(data, 'two_marks')


def _seen(camera: tuple[float, float, float], landmark: tuple[float, float]) -> np.ndarray:
    """Where ``landmark`` appears in the ROS stereo_camera frame of the camera pose (x, y, yaw)."""
    x, y, yaw = camera
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.array(landmark) - np.array([x, y])
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def test_wrong_association_uses_the_true_camera_pose_and_pan(two_marks: Scenario) -> None:
    """A point of landmark 2 associated with landmark 1 is wrong; the right ones are not, seen
    from the true pose with the pan (the capture's head yaw, else ground_truth + joint_states),
    never from the estimate. The bound is chi-square on the covariance plus a 5 cm floor."""
    from viewplan_ros.evaluation.run_summary import (
        WRONG_ASSOCIATION_CHI2,
        WRONG_ASSOCIATION_FLOOR,
        DetectionSample,
        association_distance2,
    )

    theta, pan = 0.1, 0.6  # the head looks left, towards the wall
    cam = (0.5, 0.05, theta + pan)
    tight = np.eye(2) * 1e-6
    log = RunLog(two_marks)
    log.truth = [(9.8, 0.5, 0.05, theta), (10.2, 0.5, 0.05, theta)]
    log.pans = [(9.9, pan), (10.1, pan)]
    log.triggers = [(10.0, 0.5, 0.05)]
    log.captures = [(10.0, 0.5, 0.05, theta + pan)]
    # the estimate is 0.4 m off: the check must not use it
    log.poses = [PoseSample(10.0, np.array([0.9, 0.05, theta]), np.eye(3) * 1e-4)]
    log.detections = {
        10.0: [
            DetectionSample(1, _seen(cam, (2.0, 0.6)), tight),  # right
            DetectionSample(1, _seen(cam, (3.0, 0.6)), tight),  # landmark 2's, called 1: wrong
            DetectionSample(2, _seen(cam, (3.0, 0.6)) + [0.1, 0.0], tight),  # 10 cm off: right
            DetectionSample(-1, np.array([1.0, 0.0]), tight),  # unassociated: not checked
        ]
    }
    assert run_entry(log)['wrong_associations'] == 1
    log.captures = []  # no camera_trigger pose: ground_truth plus the joint_states pan
    assert run_entry(log)['wrong_associations'] == 1
    log.pans = [(9.9, 0.0), (10.1, 0.0)]  # the head straight ahead: all three look wrong
    assert run_entry(log)['wrong_associations'] == 3
    log.pans = []  # no pan, no trigger pose: nothing can be checked
    assert run_entry(log)['wrong_associations'] is None

    # the bound: the floor alone at a tight covariance, the covariance at a loose one
    floor2 = WRONG_ASSOCIATION_FLOOR**2
    det = DetectionSample(1, _seen(cam, (2.0, 0.6)), tight)
    off = DetectionSample(1, det.xy + [0.0, 0.25], tight)
    assert association_distance2(cam, det, (2.0, 0.6)) == pytest.approx(0.0, abs=1e-9)
    assert association_distance2(cam, off, (2.0, 0.6)) == pytest.approx(
        0.0625 / (floor2 + 1e-6), rel=1e-6
    )
    assert association_distance2(cam, off, (2.0, 0.6)) > WRONG_ASSOCIATION_CHI2
    loose = DetectionSample(1, off.xy, np.diag([0.04, 0.04]))  # 20 cm sigma covers 25 cm
    assert association_distance2(cam, loose, (2.0, 0.6)) < WRONG_ASSOCIATION_CHI2
    # batches that associated nothing: zero wrong, not unknown; no batches: unknown
    log.detections = {10.0: [DetectionSample(-1, np.array([1.0, 0.0]), tight)]}
    assert run_entry(log)['wrong_associations'] == 0
    log.detections = {}
    assert run_entry(log)['wrong_associations'] is None


def test_max_nees_of_fused_poses_against_interpolated_truth(two_marks: Scenario) -> None:
    """max_nees: the last pose per viewpoint, only when it carries a non-empty observation,
    against the truth interpolated at the capture instant, the heading error wrapped."""
    from viewplan_ros.evaluation.run_summary import DetectionSample, pose_nees

    log = RunLog(two_marks)
    seen = [DetectionSample(1, np.array([1.5, 0.5]), np.eye(2) * 1e-4)]
    nothing = [DetectionSample(-1, np.array([1.5, 0.5]), np.eye(2) * 1e-4)]
    log.triggers = [(10.0, 0.1, 0.0), (13.0, 1.0, 0.0), (16.0, 2.0, 0.0)]
    log.detections = {10.0: seen, 13.0: nothing, 16.0: seen}
    # truth: x from 0 to 0.2 across the first capture (0.1 there); the heading crosses +-pi
    # across the second (pi there), and stays near pi after it
    log.truth = [
        (9.8, 0.0, 0.0, 0.0),
        (10.2, 0.2, 0.0, 0.0),
        (12.9, 1.0, 0.0, math.pi - 0.01),
        (13.1, 1.0, 0.0, -math.pi + 0.01),
        (15.9, 2.0, 0.0, math.pi),
        (16.1, 2.0, 0.0, math.pi),
    ]
    var = np.diag([0.01, 0.01, 1e-4])
    log.poses = [
        # viewpoint 0, fused with its own batch: error 0.1 m in x -> NEES 1
        PoseSample(10.0, np.array([0.2, 0.0, 0.0]), var),
        # viewpoint 1: first a prediction with a predicted stamp (huge error), then the fused
        # estimate (carrying viewpoint 0's batch) with the capture stamp: heading 0.02 rad
        # short of pi -> NEES 4
        PoseSample(13.2, np.array([1.0, 0.0, 0.5]), var),
        PoseSample(13.0, np.array([1.0, 0.0, math.pi - 0.02]), var),
        # viewpoint 2 carries viewpoint 1's batch, which associated nothing: not fused,
        # whatever its error (NEES 100)
        PoseSample(16.0, np.array([3.0, 0.0, math.pi]), var),
    ]
    e = run_entry(log)
    assert e['max_nees'] == pytest.approx(4.0, rel=1e-6)
    assert pose_nees(np.array([0.0, 0.0, math.pi]), var, np.array([0.0, 0.0, -math.pi])) == (
        pytest.approx(0.0, abs=1e-12)
    )
    log.detections[13.0] = seen  # now viewpoint 2 is fused: its 1 m error counts
    assert run_entry(log)['max_nees'] == pytest.approx(100.0, rel=1e-6)
    log.truth = [(t, x, y, yaw) for t, x, y, yaw in log.truth if t > 11.0]
    log.detections = {10.0: seen}  # only viewpoint 1 fused; its truth is there
    assert run_entry(log)['max_nees'] == pytest.approx(4.0, rel=1e-6)
    log.detections = {}
    assert run_entry(log)['max_nees'] is None


def test_false_goal_and_localizer_counters(corridor: Scenario) -> None:
    """false_goals: the planner's goal with the robot standing outside the tolerance; the
    fusion counts come from the localizer's diagnostics; summed over runs, max_nees the max."""
    log = _straight_log(corridor, steps=7)  # stops at x = 7: 1 m from the goal at (8, 0)
    log.goal_tolerance = 0.5
    assert run_entry(log)['false_goals'] == 0  # no goal declared
    log.goal_declared = True
    assert run_entry(log)['false_goals'] == 1
    log.goal_tolerance = 1.2
    assert run_entry(log)['false_goals'] == 0
    log.goal_tolerance = None
    assert run_entry(log)['false_goals'] is None
    log.goal_tolerance = 0.5
    log.truth.append((40.0, 7.6, 0.0, 0.0))  # where it stood last: 0.4 m from the goal
    assert run_entry(log)['false_goals'] == 0

    assert run_entry(log)['fusions'] is None and run_entry(log)['empty_batches'] is None
    log.localizer_counters = {'fused': 3, 'fused_late': 12, 'empty': 2, 'gated': 7}
    a = run_entry(log)
    assert (a['fusions'], a['empty_batches']) == (15, 2)
    b = dict(a, false_goals=1, max_nees=9.5, wrong_associations=2)
    a['max_nees'], a['wrong_associations'] = 3.0, None
    s = summarize('corridor_test', [a, b])
    assert s['fusions'] == 30 and s['empty_batches'] == 4
    assert s['false_goals'] == 1 and s['wrong_associations'] == 2 and s['max_nees'] == 9.5
    assert perception_line(s) == (
        '30 fusions, 4 empty batches, 2 wrong associations, max NEES 9.50, 1 false goals'
    )
    assert 'max NEES ?' in perception_line(run_entry(RunLog(corridor)))


def test_goal_tolerance_from_the_parameter_file(repo: Path) -> None:
    """bringup takes base_sim's goal_tolerance from the parameter file (0.5 m in the shipped
    one), else base_sim's declared default."""
    from viewplan_ros.cli.bringup import base_sim_goal_tolerance, validate_params_file

    params = validate_params_file(repo / 'config' / 'viewplan.yaml')
    assert base_sim_goal_tolerance(params) == 0.5
    assert base_sim_goal_tolerance({'/robot1/base_sim': {'goal_tolerance': 0.7}}) == 0.7
    assert base_sim_goal_tolerance({}) == 0.3
