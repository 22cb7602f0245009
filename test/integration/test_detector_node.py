"""segment_detector as a real process over DDS, fed and checked from a test-side node."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from sim_nodes import render
from sim_nodes.ros_messages import camera_info, joint_state, mono8
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.ros import convert as ros_convert
from viewplan_ros.ros import detections as ros_detections
from viewplan_ros.ros.node_common import IMAGE_QOS, LATCHED_QOS, TELEMETRY_QOS

from ros_harness import probe_node, spin_for, spin_until

SCENARIO = Path(__file__).resolve().parents[2] / 'config' / 'scenarios' / 'corridor_8m.yaml'
TIMEOUT = 20.0  # s real: process start-up plus discovery


@pytest.fixture
def test_node(ros_env: dict[str, str]) -> Iterator[Node]:
    """A test-side node on the child's isolated domain, in a private rclpy context."""
    with probe_node(ros_env, 'detector_test') as (node, _spin_until):
        yield node


@pytest.fixture
def detector(ros_env: dict[str, str], tmp_path: Path) -> Iterator[tuple[subprocess.Popen, Path]]:
    """The detector process (short timeouts so the bad-input paths show quickly); killed after."""
    log = tmp_path / 'detector.log'
    with log.open('wb') as out:
        proc = subprocess.Popen(
            [sys.executable, '-m', 'viewplan_ros.nodes.segment_detector_node', '--ros-args']
            + ['-p', f'scenario:={SCENARIO}', '-p', 'pair_timeout:=0.5', '-p', 'pose_wait:=1.5']
            + ['-p', 'diagnostics_period:=0.2'],
            env=ros_env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        yield proc, log
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)


def _stamp(t: float) -> Time:
    return ros_convert.to_time(t)


def test_detections_over_dds(test_node: Node, detector: tuple[subprocess.Popen, Path]) -> None:
    """A pose, a pan reading and an image pair in; detections with the capture stamp out.

    Then bad input (a wrong encoding, an image without partner, a pair without prediction)
    is counted in diagnostics and the node keeps working.
    """
    proc, log = detector
    scenario = load_scenario(SCENARIO)
    cam = scenario.camera
    got: list[PointCloud2] = []
    diags: list[dict[str, str]] = []
    test_node.create_subscription(PointCloud2, 'detections', got.append, 10)
    test_node.create_subscription(
        DiagnosticArray,
        'diagnostics',
        lambda m: diags.extend({kv.key: kv.value for kv in s.values} for s in m.status),
        TELEMETRY_QOS,
    )
    pose_pub = test_node.create_publisher(
        ros_convert.PoseWithCovarianceStamped, 'pose', LATCHED_QOS
    )
    joint_pub = test_node.create_publisher(JointState, 'joint_states', TELEMETRY_QOS)
    left_pub = test_node.create_publisher(Image, 'stereo/left/image_raw', IMAGE_QOS)
    right_pub = test_node.create_publisher(Image, 'stereo/right/image_raw', IMAGE_QOS)
    info_l = test_node.create_publisher(CameraInfo, 'stereo/left/camera_info', IMAGE_QOS)
    info_r = test_node.create_publisher(CameraInfo, 'stereo/right/camera_info', IMAGE_QOS)

    spin_until(
        test_node,
        lambda: (
            left_pub.get_subscription_count() > 0
            and right_pub.get_subscription_count() > 0
            and pose_pub.get_subscription_count() > 0
            and joint_pub.get_subscription_count() > 0
            and bool(diags)
        ),
        TIMEOUT,
        'the detector to subscribe',
        log.read_text,
    )

    t_cap = 12.345678901
    x_true = np.array([2.0, 0.05, 0.02, 0.3])
    x_hat = x_true + np.array([0.03, -0.02, 0.01, 0.0])
    cov = np.diag([0.05**2, 0.05**2, np.radians(2.0) ** 2, 0.0])
    rng = np.random.default_rng(5)
    left, right = render.render_pair(scenario, x_true, rng)
    pose_pub.publish(ros_convert.pose_message(t_cap, x_hat, cov))
    for t in (t_cap - 0.1, t_cap + 0.1):  # the head pans at a constant pan
        joint_pub.publish(joint_state(t, 0.0, float(x_true[3]), 0.0))
    info_l.publish(camera_info(t_cap, 'stereo_camera', cam, right=False))
    info_r.publish(camera_info(t_cap, 'stereo_camera', cam, right=True))
    spin_for(test_node, 0.5)
    left_pub.publish(mono8(t_cap, 'stereo_camera', left))
    right_pub.publish(mono8(t_cap, 'stereo_camera', right))
    spin_until(test_node, lambda: bool(got), TIMEOUT, 'detections', log.read_text)

    msg = got[0]
    assert msg.header.frame_id == 'stereo_camera'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (
        _stamp(t_cap).sec,
        _stamp(t_cap).nanosec,
    )
    names = {f.name for f in msg.fields}
    assert {'x', 'y', 'cxx', 'cxy', 'cyy', 'xl', 'xr', 'landmark_id'} <= names
    stamp, rows = ros_detections.from_pointcloud2(msg)
    assert stamp == pytest.approx(t_cap, abs=1e-9)
    views = {v.id: v for v in render.landmark_views(scenario, x_true)}
    associated = [r for r in rows if r.landmark_id >= 0]
    assert len(associated) >= 2, rows
    for r in associated:
        v = views[r.landmark_id]
        assert v.visible
        # ROS frame: x forward = depth c_y; xl/xr are offsets from the principal point.
        assert r.x == pytest.approx(v.depth, rel=0.1)
        assert r.xl + 0.5 * cam.image_width == pytest.approx(v.u_left, abs=3.0)
        assert r.xr + 0.5 * cam.image_width == pytest.approx(v.u_right, abs=3.0)
        assert r.cov[0, 0] > 0.0 and r.cov[1, 1] > 0.0

    # Bad input: a colour image, a lone left image, a pair long after any prediction.
    bad = mono8(t_cap + 3.0, 'stereo_camera', left)
    bad.encoding = 'rgb8'
    left_pub.publish(bad)
    left_pub.publish(mono8(t_cap + 6.0, 'stereo_camera', left))
    joint_pub.publish(joint_state(t_cap + 60.0, 0.0, float(x_true[3]), 0.0))
    spin_for(test_node, 0.5)
    left_pub.publish(mono8(t_cap + 60.0, 'stereo_camera', left))
    right_pub.publish(mono8(t_cap + 60.0, 'stereo_camera', right))

    def counted() -> bool:
        if not diags:
            return False
        d = diags[-1]
        # A pair without prediction: no pose near its stamp (or, if DDS was slow to deliver the
        # pan reading, no pan reading either); both mean it was dropped, not processed.
        missing = int(d['no_prediction']) + int(d['no_pan'])
        return int(d['bad_image']) >= 1 and int(d['unpaired']) >= 1 and missing >= 1

    spin_until(test_node, counted, TIMEOUT, 'bad input in diagnostics', log.read_text)
    assert int(diags[-1]['pairs_processed']) == 1
    assert int(diags[-1]['errors']) == 0

    # Still alive: a second good pair with a new prediction is processed.
    t2 = t_cap + 3.0
    pose_pub.publish(ros_convert.pose_message(t2, x_hat, cov))
    joint_pub.publish(joint_state(t2, 0.0, float(x_true[3]), 0.0))
    spin_for(test_node, 0.5)  # the prediction is there before the images, as in a real cycle
    left_pub.publish(mono8(t2, 'stereo_camera', left))
    right_pub.publish(mono8(t2, 'stereo_camera', right))
    spin_until(test_node, lambda: len(got) >= 2, TIMEOUT, 'the second detections', log.read_text)
    assert ros_detections.from_pointcloud2(got[-1])[0] == pytest.approx(t2, abs=1e-9)
    assert proc.poll() is None


def test_missing_scenario_exits_cleanly(ros_env: dict[str, str]) -> None:
    """Without a scenario the node says so and exits with status 2, no traceback."""
    out = subprocess.run(
        [sys.executable, '-m', 'viewplan_ros.nodes.segment_detector_node'],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2, out.stderr
    assert 'scenario' in out.stderr and 'Traceback' not in out.stderr
