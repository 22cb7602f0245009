"""Message conversions of the simulator (sim_nodes.ros_messages)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim_nodes import ros_messages as rm
from viewplan_ros.core.scenario import Camera


@given(st.floats(min_value=0.0, max_value=1.0e6, allow_nan=False))
def test_time_round_trip(t: float) -> None:
    """Seconds -> Time -> seconds to the nanosecond."""
    stamp = rm.to_time(t)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert rm.from_time(stamp) == pytest.approx(t, abs=1e-9 + 1e-15 * t)


@given(st.floats(min_value=-math.pi + 1e-9, max_value=math.pi - 1e-9))
def test_yaw_round_trip(yaw: float) -> None:
    """A yaw survives the quaternion."""
    assert rm.quaternion_yaw(rm.yaw_quaternion(yaw)) == pytest.approx(yaw, abs=1e-12)


def test_camera_info_is_rectified_ros_stereo() -> None:
    """K from f and (W/2, H/2); the right projection carries Tx = -f * baseline."""
    cam = Camera(400.0, 0.3, 640, 480, 1.0, math.radians(90))
    left = rm.camera_info(2.5, 'cam', cam, right=False)
    right = rm.camera_info(2.5, 'cam', cam, right=True)
    assert list(left.k) == [400.0, 0.0, 320.0, 0.0, 400.0, 240.0, 0.0, 0.0, 1.0]
    assert left.p[3] == 0.0 and right.p[3] == pytest.approx(-400.0 * 0.3)
    assert rm.from_time(right.header.stamp) == 2.5 and (right.width, right.height) == (640, 480)


def test_odometry_covariance_layout() -> None:
    """The x, y, theta block of the 4x4 covariance lands at x, y, yaw of the 6x6."""
    cov = np.arange(16, dtype=float).reshape(4, 4)
    msg = rm.odometry(1.0, np.array([1.0, 2.0, 0.3, 0.1]), cov, 0.2, 0.1, 0.5)
    c = np.array(msg.pose.covariance).reshape(6, 6)
    idx = [0, 1, 5]
    np.testing.assert_array_equal(c[np.ix_(idx, idx)], cov[:3, :3])
    assert c[2, 2] == 0.0 and c[3, 3] == 0.0
    assert msg.twist.twist.angular.z == pytest.approx(0.2 * math.sin(0.1) / 0.5)


def test_mono8_layout() -> None:
    """Row-major mono8 with step = width."""
    img = (np.arange(12, dtype=np.uint8) * 7).reshape(3, 4)
    msg = rm.mono8(0.0, 'cam', img)
    assert (msg.height, msg.width, msg.step, msg.encoding) == (3, 4, 4, 'mono8')
    np.testing.assert_array_equal(np.frombuffer(bytes(msg.data), np.uint8).reshape(3, 4), img)
