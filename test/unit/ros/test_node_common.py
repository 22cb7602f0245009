"""node_common's pure parts: the QoS profiles and who can read whom, the future-stamp rule, and
the non-finite parameter check (docs/interfaces.md, "QoS")."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from rclpy.qos import (
    DurabilityPolicy,
    QoSCompatibility,
    QoSProfile,
    ReliabilityPolicy,
    qos_check_compatible,
)

from viewplan_ros.ros import node_common as nc

# (profile, depth, transient local); test_the_interface_document_states_them checks the table
PROFILES = {
    'COMMAND_QOS': (nc.COMMAND_QOS, 10, True),
    'RELIABLE_QOS': (nc.RELIABLE_QOS, 10, False),
    'LATCHED_QOS': (nc.LATCHED_QOS, 1, True),
    'LATCHED_READER_QOS': (nc.LATCHED_READER_QOS, 10, True),
    'POSE_QOS': (nc.POSE_QOS, 4, True),
    'IMAGE_QOS': (nc.IMAGE_QOS, 4, True),
    'TELEMETRY_QOS': (nc.TELEMETRY_QOS, 10, False),
}
# what `ros2 topic echo`, `ros2 bag record` and RViz subscribe with by default
VOLATILE_READER = QoSProfile(depth=10)


def _matches(writer: QoSProfile, reader: QoSProfile) -> bool:
    return qos_check_compatible(writer, reader)[0] != QoSCompatibility.ERROR


@pytest.mark.parametrize('name', sorted(PROFILES))
def test_every_profile_is_reliable_with_its_documented_depth_and_durability(name: str) -> None:
    profile, depth, latched = PROFILES[name]
    assert profile.reliability == ReliabilityPolicy.RELIABLE
    assert profile.depth == depth
    expected = DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
    assert profile.durability == expected


def test_the_interface_document_states_them() -> None:
    """docs/interfaces.md's QoS table gives every profile's durability and depth as the code
    has them."""
    table = {}
    doc = Path(__file__).resolve().parents[3] / 'docs' / 'interfaces.md'
    for line in doc.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) >= 4 and cells[0].strip('`') in PROFILES:
            table[cells[0].strip('`')] = (cells[1], cells[2], int(cells[3]))
    assert set(table) == set(PROFILES)
    for name, (_, depth, latched) in PROFILES.items():
        assert table[name] == ('reliable', 'transient local' if latched else 'volatile', depth)


@pytest.mark.parametrize('name', sorted(PROFILES))
def test_a_default_ros2_cli_reader_matches_every_writer(name: str) -> None:
    """A user's ``ros2 topic echo`` (reliable, volatile) reads every topic of the package."""
    assert _matches(PROFILES[name][0], VOLATILE_READER)


def test_the_deep_latched_readers_match_the_latched_writers_and_not_volatile_ones() -> None:
    """pose and camera_trigger readers (transient local) match their latched writers; a
    volatile writer would be refused, which is why the readers' durability follows the
    writers'."""
    for writer in (nc.LATCHED_QOS, nc.POSE_QOS, nc.COMMAND_QOS):
        assert _matches(writer, nc.LATCHED_READER_QOS)
    assert not _matches(nc.RELIABLE_QOS, nc.LATCHED_READER_QOS)


@given(
    stamp=st.floats(-1e6, 1e6),
    now=st.floats(0.0, 1e6),
    cycle=st.floats(0.01, 100.0),
)
def test_a_stamp_is_far_ahead_only_beyond_two_cycles_of_a_started_clock(
    stamp: float, now: float, cycle: float
) -> None:
    far = nc.stamp_far_ahead(stamp, now, cycle)
    assert far == (now > 0.0 and stamp > now + nc.FUTURE_CYCLES * cycle)
    if now == 0.0:
        assert not far  # the clock has not started: nothing is refused


@pytest.mark.parametrize(
    ('value', 'bad'),
    [
        (1.0, False),
        (math.nan, True),
        (math.inf, True),
        ([0.0, 1.0], False),
        ([0.0, -math.inf], True),
        ('nan', False),
        (3, False),
    ],
)
def test_non_finite_numbers_are_named(value: object, bad: bool) -> None:
    reason = nc._non_finite(value)
    assert bool(reason) == bad
    if bad:
        assert 'finite' in reason


def test_log_lines_writes_each_level_from_its_own_call_site(
    capfd: pytest.CaptureFixture[str],
) -> None:
    """A warning, then an error, then a warning again: rclpy refuses one call site that logs
    at two severities (the planner node died of it), log_lines writes every line."""
    from dataclasses import dataclass

    import rclpy.logging

    @dataclass
    class Line:
        level: str
        text: str

    logger = rclpy.logging.get_logger('test_log_lines')

    def one_call_site(line: Line) -> None:
        {'warning': logger.warning, 'error': logger.error}[line.level](line.text)

    one_call_site(Line('warning', 'first'))
    with pytest.raises(ValueError, match='severity'):
        one_call_site(Line('error', 'second'))
    lines = [Line('warning', 'w1'), Line('error', 'e1'), Line('info', 'i1'), Line('warning', 'w2')]
    nc.log_lines(logger, lines)
    nc.log_lines(logger, reversed(lines))
    err = capfd.readouterr().err
    for level, text in (('WARN', 'w1'), ('ERROR', 'e1'), ('INFO', 'i1'), ('WARN', 'w2')):
        assert err.count(f'[{level}]') >= 1 and err.count(f'[test_log_lines]: {text}') == 2
