"""The localizer's publishing rule (Fig. 9 timing) and frame conversion, without DDS."""

from __future__ import annotations

import numpy as np
import pytest

from viewplan_ros.estimation.localizer import LocalizerConfig, LocalizerCore, RosDetection

from localizer_fixtures import SCENARIO, T, detections_from, nearest_ids


def core() -> LocalizerCore:
    return LocalizerCore(SCENARIO, LocalizerConfig(detection_timeout=1.5))


def test_viewpoint_zero_waits_for_its_capture_and_detections() -> None:
    """Nothing before the first capture; then the start estimate once its detections are in,
    or at the timeout without them."""
    c = core()
    assert c.due(10.0) is None
    assert c.on_capture(20.0)
    assert c.due(20.5) is None
    start = c.due(21.6)
    assert start is not None and start.index == 0 and not start.fused and start.stamp == 20.0
    np.testing.assert_allclose(start.x[:2], [SCENARIO.start.x, SCENARIO.start.y])
    assert c.due(22.0) is None


def test_prediction_on_timeout_then_republish_when_late_detections_arrive() -> None:
    """After U_0: nothing before the timeout, the prediction at it, the fused e4 when the
    detections of viewpoint 0 arrive late; each exactly once, all stamped t_1 = t_0 + T."""
    c = core()
    x0 = c.x0.copy()
    assert c.on_command(0.0, np.array([0.8, 0.0, 0.0]))
    assert c.due(1.0) is None  # still waiting for viewpoint 0's detections
    predicted = c.due(1.6)
    assert predicted is not None and predicted.index == 1 and not predicted.fused
    assert predicted.stamp == pytest.approx(T)
    assert c.due(1.7) is None  # published once
    assert c.on_detections(0.0, detections_from(x0, nearest_ids(x0))) == 'fused_late'
    fused = c.due(2.0)
    assert fused is not None and fused.fused and fused.index == 1
    assert fused.stamp == pytest.approx(T)
    assert np.trace(fused.cov[:2, :2]) < np.trace(predicted.cov[:2, :2])
    # viewpoint 1 has no observation of its own yet: its prior is re-predicted from the fused
    # posterior at 0 (e4), and is what it publishes
    np.testing.assert_array_equal(fused.prior_cov, fused.cov)
    assert c.due(2.1) is None
    assert c.on_capture(T + 0.4)  # the base really arrived 0.4 s later: published again
    moved = c.due(T + 0.5)
    assert moved is not None and moved.stamp == pytest.approx(T + 0.4) and moved.index == 1


def test_detections_before_any_command_anchor_viewpoint_zero() -> None:
    """The start image's detections are fused at viewpoint 0 and published at once."""
    c = core()
    x0 = c.x0.copy()
    assert c.on_detections(5.0, detections_from(x0, nearest_ids(x0))) == 'fused'
    e = c.due(5.01)
    assert e is not None and e.index == 0 and e.fused and e.stamp == 5.0
    np.testing.assert_allclose(e.x[:2], x0[:2], atol=1e-6)


def test_ros_frame_detections_pull_the_estimate_to_the_truth() -> None:
    """Detections converted from the ROS camera frame correct a wrong prior (frames agree)."""
    c = core()
    truth = c.x0 + np.array([0.0, 0.02, 0.0, 0.0])  # the robot is 2 cm left of where it thinks
    c.on_detections(0.0, detections_from(truth, nearest_ids(truth)))
    e = c.due(0.0)
    assert e is not None
    assert abs(e.x[1] - truth[1]) < 0.005


def test_unassociated_and_unknown_detections_are_counted() -> None:
    """landmark_id -1 and ids not in the map are left out and counted."""
    c = core()
    good = detections_from(c.x0, nearest_ids(c.x0, 1))
    bad = [RosDetection(-1, good[0].xy, good[0].cov), RosDetection(999, good[0].xy, good[0].cov)]
    assert c.on_detections(0.0, good + bad) == 'fused'
    counts = c.counters()
    assert counts['unassociated'] == 1 and counts['unknown_landmarks'] == 1
    assert counts['fused'] == 1


def _run_cycles(c: LocalizerCore, n: int, u: np.ndarray) -> list:
    """n cycles of: capture, detections of that viewpoint, command; every estimate published."""
    published = []
    for k in range(n):
        t = k * T
        assert c.on_capture(t)
        x = c.estimator.latest.x  # type: ignore[union-attr]
        c.on_detections(t, detections_from(x, nearest_ids(x)))
        e = c.due(t + 0.1)
        if e is not None:
            published.append(e)
        assert c.on_command(t + 0.1, u)
        e = c.due(t + 0.2)
        if e is not None:
            published.append(e)
    return published


def test_resume_continues_from_the_last_published_estimate() -> None:
    """A restarted localizer resumed from its last estimate: viewpoints numbered on, nothing
    republished, old commands skipped, the command leaving the resumed viewpoint predicted from
    its stamp (not its late receipt), and an early capture kept for the next viewpoint."""
    u = np.array([0.5, 0.0, 0.0])
    first = core()
    last = _run_cycles(first, 3, u)[-1]
    assert last.index == 3 and last.anchored is False  # predicted for viewpoint 3
    resumed = core()
    resumed.resume(last.index, last.stamp, last.x, last.cov, last.anchored)
    assert resumed.viewpoint == 3
    assert resumed.due(100.0) is None  # the planner has it already
    # the latched trigger of viewpoint 3 (a capture instant) anchors it
    assert resumed.on_capture(last.stamp + 0.2)
    # the transient-local command history: two old commands, then the one leaving viewpoint 3
    assert resumed.on_command(0.1, u) and resumed.on_command(T + 0.1, u)
    assert resumed.counters()['old_commands'] == 2
    assert resumed.on_command(last.stamp + 0.2, u, received=200.0)
    nxt = resumed.due(200.0)
    assert nxt is not None and nxt.index == 4 and not nxt.fused
    assert nxt.stamp == pytest.approx(last.stamp + 0.2 + T)  # not 200 + T
    np.testing.assert_allclose(nxt.x[0], last.x[0] + 0.5, atol=1e-9)
    assert np.trace(nxt.cov[:2, :2]) > np.trace(last.cov[:2, :2])


@pytest.mark.parametrize('anchored', [True, False])
def test_resume_keeps_a_capture_that_comes_before_its_command(anchored: bool) -> None:
    """After a restart the latched trigger of the next viewpoint may come before the command
    leading there: it anchors that viewpoint when the command comes, not counted unmatched.
    It does so also when the resumed stamp was a prediction (the previous instance published
    it before its trigger came): anchoring the resumed viewpoint at the next one's capture put
    every later prediction a cycle late (over DDS, the respawned localizer's run stood still)."""
    c = core()
    x = np.array([1.0, 0.0, 0.0, 0.0])
    c.resume(2, 10.0, x, np.diag([1e-4, 1e-4, 1e-5, 0.0]), anchored=anchored)
    assert c.on_capture(13.7)  # viewpoint 3 captured (the base waited 0.7 s for U_2)
    assert c.on_command(10.0, np.array([0.4, 0.0, 0.0]), received=50.0)
    e = c.due(50.0)
    assert e is not None and e.index == 3 and e.stamp == pytest.approx(13.7)
    counts = c.counters()
    assert counts['early_captures'] == 1 and counts['unmatched_captures'] == 0
    with pytest.raises(ValueError, match='already'):
        c.resume(2, 10.0, x, np.eye(4))
    with pytest.raises(ValueError, match='not finite'):
        core().resume(2, 10.0, np.array([np.nan, 0, 0, 0]), np.eye(4))
