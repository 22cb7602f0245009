"""Conversions between ROS messages and the library's numpy values, shared by every node.

This is the node boundary: it imports message types and is not part of the algorithm library.

The ``command`` contract (docs/interfaces.md, "command") is :mod:`viewplan_ros.ros.contract`:
its joint names and its build and parse, re-exported here (``command_message``,
``parse_command``, ``COMMAND_JOINTS``) with the frames.

``pose``: ``geometry_msgs/PoseWithCovarianceStamped`` in ``map``; the 6x6 covariance is
(x, y, z, roll, pitch, yaw) and carries the x, y, theta block of the 4x4 state covariance. The
pan angle phi is not part of a base pose; nodes that need it read the ``pan`` joint of
``joint_states``.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseWithCovarianceStamped, Quaternion
from std_msgs.msg import Header

from viewplan_ros.core.types import FloatArray
from viewplan_ros.ros.contract import (
    BASE_FRAME,
    CAMERA_FRAME,
    COMMAND_JOINTS,
    MAP_FRAME,
    command_message,
    parse_command,
)

# The command contract and the frames live in viewplan_ros.ros.contract; these modules' users
# (the nodes, bringup, replay, the tests) reach them here too.
REEXPORTED = (BASE_FRAME, CAMERA_FRAME, COMMAND_JOINTS, MAP_FRAME, command_message, parse_command)


def to_time(t: float) -> Time:
    """Seconds to ``builtin_interfaces/Time``."""
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def from_time(stamp: Time) -> float:
    """``builtin_interfaces/Time`` to seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def header(t: float, frame: str) -> Header:
    """A header stamped ``t`` [s] in ``frame``."""
    return Header(stamp=to_time(t), frame_id=frame)


def yaw_quaternion(yaw: float) -> Quaternion:
    """Rotation about z by ``yaw`` [rad]."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))


def quaternion_yaw(q: Quaternion) -> float:
    """Yaw [rad] of a rotation (its planar part)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# --- pose with covariance ---------------------------------------------------------------------


def pose_message(stamp: float, x: FloatArray, cov: FloatArray) -> PoseWithCovarianceStamped:
    """``pose`` from a state ``[x, y, theta, phi]`` and its 4x4 covariance."""
    msg = PoseWithCovarianceStamped(header=header(stamp, MAP_FRAME))
    msg.pose.pose.position.x = float(x[0])
    msg.pose.pose.position.y = float(x[1])
    msg.pose.pose.orientation = yaw_quaternion(float(x[2]))
    c6 = np.zeros((6, 6))
    idx = [0, 1, 5]  # x, y, yaw
    c6[np.ix_(idx, idx)] = np.asarray(cov)[:3, :3]
    msg.pose.covariance = [float(v) for v in c6.ravel()]
    return msg


def parse_pose(msg: PoseWithCovarianceStamped) -> tuple[float, FloatArray, FloatArray] | str:
    """``(stamp, [x, y, theta], 3x3 covariance)`` from a ``pose``, or why it is malformed.

    Malformed: a non-finite position, orientation or covariance; an orientation that is not a
    unit quaternion (to 1e-3, so a float32 producer passes); an (x, y, yaw) covariance block that
    is not symmetric positive semi-definite (to rounding)."""
    p = msg.pose.pose
    q = p.orientation
    quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
    c6 = np.asarray(msg.pose.covariance, dtype=float)
    if c6.size != 36:
        return f'covariance has {c6.size} entries, not 36'
    position = np.array([p.position.x, p.position.y], dtype=float)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat))):
        return 'non-finite pose'
    if not np.all(np.isfinite(c6)):
        return 'non-finite covariance'
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > 1e-3:
        return f'orientation is not a unit quaternion (norm {norm:.6g})'
    xyt = np.array([position[0], position[1], quaternion_yaw(q)])
    idx = [0, 1, 5]
    cov = c6.reshape(6, 6)[np.ix_(idx, idx)]
    problem = psd_problem(cov)
    if problem:
        return f'(x, y, yaw) covariance {problem}'
    return from_time(msg.header.stamp), xyt, cov


def psd_problem(cov: FloatArray) -> str:
    """Why ``cov`` is not a covariance matrix (symmetric positive semi-definite, to rounding);
    ``''`` if it is one."""
    cov = np.asarray(cov, dtype=float)
    scale = max(float(np.max(np.abs(cov))), 1e-300)
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12 * scale):
        return 'is not symmetric'
    low = float(np.min(np.linalg.eigvalsh(0.5 * (cov + cov.T))))
    if low < -1e-9 * scale:
        return f'is not positive semi-definite (eigenvalue {low:.3g})'
    return ''
