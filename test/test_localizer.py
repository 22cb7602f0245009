"""The localizer's publishing rule (Fig. 9 timing) and frame conversion, without DDS."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from viewplan_ros import stereo
from viewplan_ros.localizer import LocalizerConfig, LocalizerCore, RosDetection
from viewplan_ros.scenario import load_scenario

SCENARIO = load_scenario(Path(__file__).resolve().parents[1] / 'config/scenarios/corridor_8m.yaml')
T = SCENARIO.robot.cycle_time


def detections_from(x_true: np.ndarray, ids: list[int]) -> list[RosDetection]:
    """Noise-free detections of the given landmarks, in the ROS stereo_camera frame."""
    out = []
    for lm in SCENARIO.landmarks:
        if lm.id in ids:
            o = stereo.landmark_in_camera(x_true, np.array([lm.x, lm.y]))
            cov = np.diag([1e-6, 1e-5])
            out.append(
                RosDetection(lm.id, stereo.camera_to_ros(o), stereo.covariance_camera_to_ros(cov))
            )
    return out


def core() -> LocalizerCore:
    return LocalizerCore(SCENARIO, LocalizerConfig(detection_timeout=1.5))


def nearest_ids(x: np.ndarray, k: int = 2) -> list[int]:
    ahead = [
        lm
        for lm in SCENARIO.landmarks
        if stereo.landmark_in_camera(x, np.array([lm.x, lm.y]))[1] > 0.5
    ]
    ahead.sort(key=lambda lm: np.hypot(lm.x - x[0], lm.y - x[1]))
    return [lm.id for lm in ahead[:k]]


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
