"""Path and marker messages of the plan (message construction only, no DDS)."""

from __future__ import annotations

import numpy as np
import pytest

from viewplan_ros.core.motion import ellipse_axes
from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.planning.trajectory import TargetTrajectory, plan_target_trajectory
from viewplan_ros.ros.markers import ViewpointLayers, ellipse_points, map_markers, path_message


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
    layers = ViewpointLayers()
    for v in (np.zeros(2), np.ones(2)):
        layers.add_estimate(0.0, v, cov / 4)
        layers.add_viewpoint(0.0, v, cov)
    counts: dict[str, int] = {}
    for m in layers.message(0.0).markers:
        counts[m.ns] = counts.get(m.ns, 0) + 1
    assert counts == {'viewpoints': 1, 'predicted_3sigma': 2, 'estimated_3sigma': 2}


def test_viewpoint_layers_build_each_outline_once() -> None:
    """After every plan the layers are re-sent whole: the outlines built at earlier plans are
    the same objects, stamped when they were planned; only the sphere list is new."""
    layers = ViewpointLayers()
    cov = np.diag([0.01, 0.02])
    layers.add_estimate(1.0, np.zeros(2), cov / 4)
    layers.add_viewpoint(1.0, np.array([0.5, 0.0]), cov)
    first = layers.message(1.0).markers
    layers.add_estimate(4.0, np.array([0.5, 0.0]), cov / 4)  # a stop: no viewpoint
    second = layers.message(4.0).markers
    assert [m.ns for m in second] == [
        'viewpoints', 'predicted_3sigma', 'estimated_3sigma', 'estimated_3sigma'
    ]  # fmt: skip
    assert second[1] is first[1] and second[2] is first[2]
    assert second[0] is not first[0] and second[0].header.stamp.sec == 4
    assert [m.id for m in second[2:]] == [0, 1]
    assert [m.header.stamp.sec for m in second[1:]] == [1, 1, 4]
    assert len(second[0].points) == 1 and second[0].points[0].x == 0.5
    predicted = np.array([[p.x, p.y] for p in second[1].points])
    np.testing.assert_allclose(predicted, ellipse_points(np.array([0.5, 0.0]), cov), atol=1e-12)
