"""Shared by the localizer's and the pose gate's unit tests: the corridor scenario, noise-free
detections of chosen landmarks, and the landmarks nearest ahead of a pose."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from viewplan_ros.core import stereo
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.estimation.localizer import RosDetection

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


def nearest_ids(x: np.ndarray, k: int = 2) -> list[int]:
    ahead = [
        lm
        for lm in SCENARIO.landmarks
        if stereo.landmark_in_camera(x, np.array([lm.x, lm.y]))[1] > 0.5
    ]
    ahead.sort(key=lambda lm: np.hypot(lm.x - x[0], lm.y - x[1]))
    return [lm.id for lm in ahead[:k]]
