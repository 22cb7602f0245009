"""Path and marker messages of the plan (message construction only, no DDS)."""

from __future__ import annotations

import numpy as np
import pytest

from viewplan_ros.core.motion import ellipse_axes
from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.planning.trajectory import TargetTrajectory, plan_target_trajectory
from viewplan_ros.ros.markers import ellipse_points, map_markers, path_message, viewpoint_markers


def test_path_follows_the_trajectory(repo) -> None:
    """Every Path pose lies on the trajectory, from start to goal, heading along it."""
    traj = TargetTrajectory.straight((0.0, 0.0), (8.0, 0.0))
    msg = path_message(traj, 1.5, step=0.5)
    assert msg.header.frame_id == 'map' and len(msg.poses) == 17
    xs = [p.pose.position.x for p in msg.poses]
    assert xs[0] == pytest.approx(0.0) and xs[-1] == pytest.approx(8.0)
    assert all(abs(p.pose.position.y) < 1e-12 for p in msg.poses)
    assert all(p.pose.orientation.w == pytest.approx(1.0) for p in msg.poses)


def test_ellipse_points_lie_on_the_3sigma_contour() -> None:
    """Every point satisfies (p - m)^T cov^-1 (p - m) = 9."""
    cov = np.array([[0.04, 0.01], [0.01, 0.02]])
    mean = np.array([1.0, 2.0])
    pts = ellipse_points(mean, cov)
    d = pts - mean
    np.testing.assert_allclose(np.einsum('ij,jk,ik->i', d, np.linalg.inv(cov), d), 9.0, rtol=1e-9)
    assert np.ptp(pts[:, 0]) <= 2 * ellipse_axes(cov)[0] + 1e-9


def test_markers_cover_map_and_viewpoints(repo) -> None:
    """Map markers have the three layers; viewpoint markers one ellipse per viewpoint."""
    scenario = load_scenario(repo / 'config/scenarios/corridor_8m.yaml')
    pm = PlanningMap.from_scenario(scenario)
    plan_target_trajectory(scenario, pm)
    namespaces = {m.ns for m in map_markers(pm, 0.0).markers}
    assert {'obstacle_regions', 'enlarged_regions'} <= namespaces
    cov = np.diag([0.01, 0.02])
    vm = viewpoint_markers(
        0.0, [np.zeros(2), np.ones(2)], [(np.zeros(2), cov)] * 2, [(np.zeros(2), cov / 4)] * 2
    )
    counts = {}
    for m in vm.markers:
        counts[m.ns] = counts.get(m.ns, 0) + 1
    assert counts == {'viewpoints': 1, 'predicted_3sigma': 2, 'estimated_3sigma': 2}
