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

from viewplan_ros import motion
from viewplan_ros.run_summary import (
    SUMMARY_FIELDS,
    CommandSample,
    PoseSample,
    RunLog,
    along_trajectory,
    min_clearance,
    path_length,
    plot_run,
    run_entry,
    status_line,
    summarize,
    viewpoint_ellipses,
)
from viewplan_ros.scenario import Scenario, parse_scenario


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
    """Summary keys are DESIGN.md's (those of viewplan-evaluate); means and counts over runs."""
    from viewplan_ros import evaluate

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


def test_run_summary_imports_no_rclpy() -> None:
    """run_summary is library code: importing it does not load rclpy."""
    code = 'import sys, viewplan_ros.run_summary; print("rclpy" in sys.modules)'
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
