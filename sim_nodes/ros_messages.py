"""Conversions between the simulator's numpy values and ROS messages (the only sim module, with
the ``*_node.py`` files, that imports ROS message types).

Frames (REP-103/105): ``map`` for the world; ``odom`` for dead reckoning, which coincides with
``map`` at start-up (the base starts exactly at the scenario's start pose); ``base_link`` at the
front wheel (the pan axis). Planar poses carry yaw only.
"""

from __future__ import annotations

import array
import math

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from numpy.typing import NDArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState

from viewplan_ros.core.scenario import Camera
from viewplan_ros.ros.convert import (
    BASE_FRAME,
    MAP_FRAME,
    from_time,
    header,
    quaternion_yaw,
    to_time,
    yaw_quaternion,
)

ODOM_FRAME = 'odom'

# Time, headers and planar rotations are the package's shared conversions
# (viewplan_ros.ros.convert), re-exported here for the simulator's modules and tests.
REEXPORTED = (from_time, header, quaternion_yaw, to_time, yaw_quaternion, BASE_FRAME, MAP_FRAME)


def clock(t: float) -> Clock:
    """``/clock`` message for simulated time ``t`` [s]."""
    return Clock(clock=to_time(t))


def pose_stamped(t: float, x: float, y: float, yaw: float, z: float = 0.0) -> PoseStamped:
    """A planar pose in ``map``."""
    msg = PoseStamped(header=header(t, MAP_FRAME))
    msg.pose.position.x = float(x)
    msg.pose.position.y = float(y)
    msg.pose.position.z = float(z)
    msg.pose.orientation = yaw_quaternion(yaw)
    return msg


def odometry(
    t: float,
    state: NDArray[np.float64],
    cov: NDArray[np.float64],
    speed: float,
    steering: float,
    wheelbase: float,
) -> Odometry:
    """Dead-reckoned odometry: pose ``[x, y, theta]`` with its covariance (x, y, yaw block of the
    4x4 Eq. (3) covariance; z, roll, pitch are fixed by the plane, variance 0) and the commanded
    twist of ``base_link`` (the front wheel moves at ``speed`` along ``steering``; the body turns
    at ``speed sin(steering) / d``)."""
    msg = Odometry(header=header(t, ODOM_FRAME), child_frame_id=BASE_FRAME)
    msg.pose.pose.position.x = float(state[0])
    msg.pose.pose.position.y = float(state[1])
    msg.pose.pose.orientation = yaw_quaternion(float(state[2]))
    c = np.zeros((6, 6))
    idx = [0, 1, 5]  # x, y, yaw in ROS's (x, y, z, roll, pitch, yaw) order
    c[np.ix_(idx, idx)] = np.asarray(cov)[:3, :3]
    msg.pose.covariance = [float(v) for v in c.ravel()]
    msg.twist.twist.linear.x = float(speed * math.cos(steering))
    msg.twist.twist.linear.y = float(speed * math.sin(steering))
    msg.twist.twist.angular.z = float(speed * math.sin(steering) / wheelbase)
    return msg


def joint_state(t: float, steering: float, pan: float, pan_rate: float) -> JointState:
    """The head and steering joints."""
    return JointState(
        header=header(t, BASE_FRAME),
        name=['steering', 'pan'],
        position=[float(steering), float(pan)],
        velocity=[0.0, float(pan_rate)],
        effort=[],
    )


def mono8(t: float, frame: str, image: NDArray[np.uint8]) -> Image:
    """A mono8 ``sensor_msgs/Image`` (row-major, step = width)."""
    h, w = image.shape
    msg = Image(header=header(t, frame), height=h, width=w, encoding='mono8', is_bigendian=0)
    msg.step = w
    msg.data = array.array('B', np.ascontiguousarray(image).tobytes())
    return msg


def camera_info(t: float, frame: str, camera: Camera, right: bool) -> CameraInfo:
    """Rectified ``CameraInfo``: ``K = [f 0 cx; 0 f cy; 0 0 1]`` with ``(cx, cy) = (W/2, H/2)``
    (pixel centre i at u = i), no distortion, ``R = I``, and for the right camera
    ``P[3] = -f * 2a`` (ROS stereo convention, ``Tx = -f * baseline``)."""
    f = float(camera.focal_length_px)
    cx, cy = 0.5 * camera.image_width, 0.5 * camera.image_height
    tx = -f * float(camera.baseline) if right else 0.0
    msg = CameraInfo(header=header(t, frame))
    msg.width = int(camera.image_width)
    msg.height = int(camera.image_height)
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [f, 0.0, cx, tx, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg
