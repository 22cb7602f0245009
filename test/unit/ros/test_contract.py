"""The command contract (viewplan_ros.ros.contract): one definition of the joint names and one
parse, which the planner's messages, the localizer and the simulated base all go through."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from sim_nodes import base_core
from viewplan_ros.ros import contract, convert


def test_command_message_layout() -> None:
    """name [travel, steering, pan], position U, velocity [s/T, 0, psi/T], frame base_link,
    the stamp of the pose planned from."""
    msg = contract.command_message(12.25, np.array([0.6, -0.1, 0.3]), 3.0)
    assert list(msg.name) == ['travel', 'steering', 'pan']
    assert list(msg.position) == pytest.approx([0.6, -0.1, 0.3])
    assert list(msg.velocity) == pytest.approx([0.2, 0.0, 0.1])
    assert list(msg.effort) == []
    assert msg.header.frame_id == 'base_link'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 250_000_000)


def test_parse_is_the_inverse_of_build() -> None:
    u = np.array([-0.4, 0.2, -0.05])
    parsed = contract.parse_command(contract.command_message(7.5, u, 3.0))
    assert not isinstance(parsed, str)
    stamp, back = parsed
    assert stamp == pytest.approx(7.5)
    np.testing.assert_array_equal(back, u)


def test_joints_are_looked_up_by_name() -> None:
    msg = JointState(name=['pan', 'travel', 'steering'], position=[0.3, 0.5, 0.1])
    parsed = contract.parse_command(msg)
    assert not isinstance(parsed, str)
    np.testing.assert_array_equal(parsed[1], [0.5, 0.1, 0.3])


@pytest.mark.parametrize(
    ('names', 'positions', 'n_velocity', 'reason'),
    [
        (['travel', 'travel', 'pan'], [0.5, 0.5, 0.0], 0, 'repeated joint names'),
        (['travel', 'steering'], [0.5, 0.0], 0, 'missing joints'),
        (['travel', 'steering', 'tilt'], [0.5, 0.0, 0.0], 0, 'missing joints'),
        (['travel', 'steering', 'pan', 'x'], [0.5, 0.0, 0.0, 0.0], 0, 'unknown joints'),
        (['travel', 'steering', 'pan'], [0.5, 0.0], 0, '3 names but 2 positions'),
        (['travel', 'steering', 'pan'], [0.5, 0.0, 0.0], 2, '3 names but 2 velocity values'),
        (['travel', 'steering', 'pan'], [math.nan, 0.0, 0.0], 0, 'non-finite position'),
    ],
)
def test_malformed_commands_say_why(
    names: list[str], positions: list[float], n_velocity: int, reason: str
) -> None:
    problem = contract.parse_command_fields(names, positions, n_velocity)
    assert isinstance(problem, str) and reason in problem, problem


def test_every_reader_takes_the_contract() -> None:
    """The names and the parse are defined once: the base core and the message conversions
    re-export the contract's, not copies."""
    assert base_core.JOINT_NAMES is contract.COMMAND_JOINTS
    assert convert.COMMAND_JOINTS is contract.COMMAND_JOINTS
    assert convert.parse_command is contract.parse_command
    assert convert.command_message is contract.command_message
    u, reason = base_core.parse_command(['steering', 'pan', 'travel'], [0.1, 0.0, 0.5])
    assert reason == '' and u is not None
    np.testing.assert_array_equal(u, [0.5, 0.1, 0.0])
    assert base_core.parse_command(['travel'], [0.5]) == (
        None,
        contract.parse_command_fields(['travel'], [0.5]),
    )


@pytest.mark.parametrize(
    ('value', 'needle'),
    [
        (None, None),
        ('', None),
        ('0', None),
        ('232', None),
        (' 17 ', None),
        ('233', 'ROS_DOMAIN_ID=233 is above 232'),
        ('240', 'ROS_DOMAIN_ID=240 is above 232'),
        ('abc', "ROS_DOMAIN_ID='abc' is not a whole number from 0 to 232"),
        ('-1', "ROS_DOMAIN_ID='-1' is not a whole number"),
        ('5x', "ROS_DOMAIN_ID='5x' is not a whole number"),
    ],
)
def test_domain_id_problem_names_the_value(value: str | None, needle: str | None) -> None:
    """0..232 (Fast DDS's ports) and unset pass; anything else is named, with the range."""
    problem = contract.domain_id_problem(value)
    if needle is None:
        assert problem is None
    else:
        assert problem is not None and needle in problem
