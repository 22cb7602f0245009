"""The localizer node over DDS: initial pose, prediction on timeout, late detections folded in."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from sensor_msgs.msg import JointState, PointCloud2

from viewplan_ros.core import stereo
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.ros import convert as ros_convert
from viewplan_ros.ros import detections as ros_detections
from viewplan_ros.ros.node_common import LATCHED_QOS, RELIABLE_QOS

from ros_harness import REPO, describe, node_process, probe_node

SCENARIO_PATH = REPO / 'config' / 'scenarios' / 'corridor_8m.yaml'
SCENARIO = load_scenario(SCENARIO_PATH)
T = SCENARIO.robot.cycle_time


def detection_msg(stamp: float, x: np.ndarray, ids: list[int]) -> PointCloud2:
    """Noise-free detections of landmarks ``ids`` seen from state ``x``."""
    rows = []
    for lm in SCENARIO.landmarks:
        if lm.id in ids:
            o = stereo.landmark_in_camera(x, np.array([lm.x, lm.y]))
            xl, xr = stereo.project_camera(o, SCENARIO.camera.rig)
            rows.append(
                SimpleNamespace(o=o, cov=np.diag([1e-5, 1e-4]), xl=xl, xr=xr, landmark_id=lm.id)
            )
    return ros_detections.to_pointcloud2(stamp, rows)


def test_localizer_cycle_over_dds(ros_env) -> None:
    """Nothing before the first capture; the start pose at the timeout after it; after U_0 the
    prediction for viewpoint 1 on timeout; the late detections of viewpoint 0 then re-publish
    it, with the same stamp and a smaller covariance. A malformed detections message is counted and
    the node keeps running."""
    args = ('-p', f'scenario:={SCENARIO_PATH}', '-p', 'detection_timeout:=0.5')
    with node_process('viewplan_ros.nodes.localizer_node', ros_env, *args) as proc:
        with probe_node(ros_env) as (node, spin_until):
            poses: list[PoseWithCovarianceStamped] = []
            node.create_subscription(PoseWithCovarianceStamped, 'pose', poses.append, LATCHED_QOS)
            trigger = node.create_publisher(PoseStamped, 'camera_trigger', LATCHED_QOS)
            command = node.create_publisher(JointState, 'command', RELIABLE_QOS)
            detections = node.create_publisher(PointCloud2, 'detections', RELIABLE_QOS)
            assert spin_until(
                lambda: (
                    command.get_subscription_count()
                    and trigger.get_subscription_count()
                    and detections.get_subscription_count()
                ),
                30.0,
            ), describe(proc)
            assert not spin_until(lambda: poses, 1.0)  # nothing before the first capture

            t0 = node.get_clock().now().nanoseconds * 1e-9
            trigger.publish(PoseStamped(header=ros_convert.header(t0, 'map')))
            assert spin_until(lambda: poses, 10.0), describe(proc)  # at the timeout
            stamp0, xyt, _ = ros_convert.parse_pose(poses[0])
            assert abs(stamp0 - t0) < 1e-6
            np.testing.assert_allclose(xyt, [SCENARIO.start.x, SCENARIO.start.y, 0.0])
            u = np.array([0.8, 0.0, 0.0])
            command.publish(ros_convert.command_message(t0, u, T))
            assert spin_until(lambda: len(poses) >= 2, 10.0), describe(proc)
            stamp1, x1, cov_predicted = ros_convert.parse_pose(poses[-1])
            # the command came after viewpoint 0's pose (the 0.5 s timeout): a waiting base
            # starts it on receipt, so viewpoint 1 is predicted T after the receipt
            assert t0 + T + 0.5 <= stamp1 < t0 + T + 3.0
            assert abs(x1[0] - 0.8) < 1e-9

            bad = PointCloud2(header=ros_convert.header(t0, 'stereo_camera'))
            detections.publish(bad)  # no fields at all: malformed, counted, ignored
            x_true = np.array([SCENARIO.start.x, SCENARIO.start.y, 0.0, 0.0])
            detections.publish(detection_msg(t0, x_true, [1, 2]))
            assert spin_until(lambda: len(poses) >= 3, 10.0), describe(proc)
            stamp_fused, _, cov_fused = ros_convert.parse_pose(poses[-1])
            assert stamp_fused == stamp1
            assert np.trace(cov_fused[:2, :2]) < np.trace(cov_predicted[:2, :2])
        assert proc.poll() is None, describe(proc)
