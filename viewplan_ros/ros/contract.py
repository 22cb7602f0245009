"""The interface contract between the nodes: topic names, and the ``command`` message.

One definition that the planner (which builds commands), the localizer and the simulated base
(which parse them) and the tools take them from; docs/interfaces.md is its prose.

``command``: ``sensor_msgs/JointState`` with ``name = [travel, steering, pan]``
(:data:`COMMAND_JOINTS`), ``position = [s (m), lambda (rad), psi (rad)]``,
``velocity = [s/T, 0, psi/T]``, ``effort = []``, frame ``base_link``, header stamp = the stamp of
the ``pose`` planned from (the viewpoint the command leaves). A reader looks the joints up by
name, so their order does not matter (:func:`parse_command_fields`).

This module imports no ROS package when imported, so that the simulator's rclpy-free core
(:mod:`sim_nodes.base_core`) takes the joint names and the parsing rule from here too; the
message type is imported where a message is built (:func:`command_message`), in a process
that has the messages loaded already.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from viewplan_ros.core.types import FloatArray

if TYPE_CHECKING:
    from sensor_msgs.msg import JointState


# --- topics (relative names: a namespace or remapping applies to all) ---------------------------

COMMAND = 'command'
POSE = 'pose'
DETECTIONS = 'detections'
CAMERA_TRIGGER = 'camera_trigger'
TARGET_TRAJECTORY = 'target_trajectory'
MARKERS = 'markers'
DIAGNOSTICS = 'diagnostics'
JOINT_STATES = 'joint_states'
GROUND_TRUTH = 'ground_truth'
ODOM = 'odom'
LEFT_IMAGE = 'stereo/left/image_raw'
RIGHT_IMAGE = 'stereo/right/image_raw'
LEFT_CAMERA_INFO = 'stereo/left/camera_info'
RIGHT_CAMERA_INFO = 'stereo/right/camera_info'
# the detector's output under ``viewplan-bringup --faults`` (remapped), the fault relay's input
DETECTIONS_RAW = 'detections_raw'
CLOCK = '/clock'  # global: one simulated clock for every namespace

# --- frames (REP-103/105) ---------------------------------------------------------------------

MAP_FRAME = 'map'
BASE_FRAME = 'base_link'  # at the front wheel (the pan axis); the frame of a command
CAMERA_FRAME = 'stereo_camera'

# --- command ----------------------------------------------------------------------------------

COMMAND_JOINTS = ('travel', 'steering', 'pan')  # the order of U = [s, lambda, psi]

# --- the DDS domain --------------------------------------------------------------------------

MAX_DOMAIN_ID = 232
"""The largest ``ROS_DOMAIN_ID`` Fast DDS maps to ports (7400 + 250 x domain plus offsets must
stay below 65536). On a larger one, creating a node ends the process with status 1, no Python
exception and only Fast DDS's log line on stdout (measured: 233 and 240)."""


def domain_id_problem(value: str | None) -> str | None:
    """What is wrong with a ``ROS_DOMAIN_ID`` value, in words; None when it is unset, empty, or
    a whole number from 0 to :data:`MAX_DOMAIN_ID`."""
    if value is None or not value.strip():
        return None
    text = value.strip()
    if not text.isdigit():
        return f'ROS_DOMAIN_ID={value!r} is not a whole number from 0 to {MAX_DOMAIN_ID}'
    if int(text) > MAX_DOMAIN_ID:
        return (
            f'ROS_DOMAIN_ID={text} is above {MAX_DOMAIN_ID}, the largest domain Fast DDS has '
            'ports for (a node on it would end without an error)'
        )
    return None


def parse_command_fields(
    names: Sequence[str],
    positions: Sequence[float],
    n_velocity: int = 0,
    n_effort: int = 0,
) -> FloatArray | str:
    """``U = [s, lambda, psi]`` from a command's joint names and positions (and the lengths of
    its velocity and effort fields), or the reason it is malformed.

    Malformed: a missing, repeated or unknown joint, a ``position`` (or a non-empty
    ``velocity``/``effort``) whose length differs from ``name``, a non-finite value. A negative
    travel is a reverse step (the planner's back-up manoeuvre); its bound, ``|s| <= s_max``, is
    the base's (:func:`sim_nodes.base_core.validate_command`)."""
    names = list(names)
    if len(set(names)) != len(names):
        return f'repeated joint names {names}'
    if len(positions) != len(names):
        return f'{len(names)} names but {len(positions)} positions'
    for field, n in (('velocity', n_velocity), ('effort', n_effort)):
        if n not in (0, len(names)):
            return f'{len(names)} names but {n} {field} values'
    missing = [j for j in COMMAND_JOINTS if j not in names]
    if missing:
        return f'missing joints {missing} (got {names})'
    unknown = [j for j in names if j not in COMMAND_JOINTS]
    if unknown:
        return f'unknown joints {unknown} (a command has {list(COMMAND_JOINTS)})'
    u = np.array([positions[names.index(j)] for j in COMMAND_JOINTS], dtype=float)
    if not np.all(np.isfinite(u)):
        return f'non-finite position {u.tolist()}'
    return u


def parse_command(msg: JointState) -> tuple[float, FloatArray] | str:
    """``(stamp, u)`` from a ``command`` message, or the reason it is malformed
    (:func:`parse_command_fields`)."""
    from viewplan_ros.ros.convert import from_time

    u = parse_command_fields(msg.name, msg.position, len(msg.velocity), len(msg.effort))
    if isinstance(u, str):
        return u
    return from_time(msg.header.stamp), u


def command_message(stamp: float, u: FloatArray, cycle_time: float) -> JointState:
    """The ``command`` for input ``u = [s, lambda, psi]`` starting at ``stamp``, over a cycle of
    ``cycle_time`` seconds."""
    from sensor_msgs.msg import JointState

    from viewplan_ros.ros.convert import header

    s, lam, psi = (float(v) for v in u)
    return JointState(
        header=header(stamp, BASE_FRAME),
        name=list(COMMAND_JOINTS),
        position=[s, lam, psi],
        velocity=[s / cycle_time, 0.0, psi / cycle_time],
        effort=[],
    )
