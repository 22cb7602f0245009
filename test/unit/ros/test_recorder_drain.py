"""The recorder's drain rule after a stop signal (:func:`recorder_node.drained`)."""

from __future__ import annotations

import pytest

from viewplan_ros.nodes.recorder_node import DISCOVERY_S, DRAIN_S, QUIET_S, drained

EPS = 1e-9  # past a limit, in float seconds


def test_quiet_long_after_subscribing_ends_the_drain() -> None:
    start = 0.0
    assert not drained(start + 0.5 * QUIET_S, start, start, subscribed_at=-DISCOVERY_S)
    assert drained(start + QUIET_S + EPS, start, start, subscribed_at=-DISCOVERY_S)


def test_a_message_restarts_the_quiet_time() -> None:
    start = 0.0
    last = start + 0.9 * QUIET_S
    assert not drained(start + QUIET_S, start, last, subscribed_at=-DISCOVERY_S)
    assert drained(last + QUIET_S + EPS, start, last, subscribed_at=-DISCOVERY_S)


@pytest.mark.parametrize('since_subscribed', [0.0, 0.1, 0.5 * DISCOVERY_S])
def test_quiet_right_after_subscribing_waits_for_discovery(since_subscribed: float) -> None:
    """Stopped during start-up: nothing has arrived because the new subscriptions have not
    matched their publishers yet, which is not quiet."""
    subscribed = 0.0
    start = subscribed + since_subscribed
    assert not drained(start + QUIET_S, start, start, subscribed)
    assert not drained(subscribed + DISCOVERY_S - 1e-3, start, start, subscribed)
    assert drained(subscribed + DISCOVERY_S + EPS, start, start, subscribed)


def test_messages_after_discovery_keep_it_going_until_quiet() -> None:
    subscribed = start = 0.0
    last = subscribed + DISCOVERY_S + 0.2
    assert not drained(last + 0.5 * QUIET_S, start, last, subscribed)
    assert drained(last + QUIET_S + EPS, start, last, subscribed)


def test_the_drain_is_bounded() -> None:
    start = 0.0
    assert drained(start + DRAIN_S, start, start + DRAIN_S - 1e-3, subscribed_at=start)
    assert drained(start + DRAIN_S, start, start, subscribed_at=start + DRAIN_S)
    assert DISCOVERY_S + QUIET_S < DRAIN_S
