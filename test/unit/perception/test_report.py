"""perception.report on its own: step 7's reporting rules (the associations of landmarks
step 1 passed; those it held back when the pose a supported pair implies passes them; corners
never from the pair; report_when_empty; associate_border)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from viewplan_ros.core import stereo
from viewplan_ros.perception.detector import DetectionResult, DetectorConfig, MapLandmark
from viewplan_ros.perception.report import reported
from viewplan_ros.perception.segments import ImageGeometry, SearchRegion
from viewplan_ros.perception.windows import SearchWindows

RIG = stereo.StereoRig(400.0, 0.15)
GEOM = ImageGeometry.centred(640, 480, 1.0)
WALL = [(4.0, -3.0), (4.1, -3.0), (4.1, 3.0), (4.0, 3.0)]
BOX = [(2.0, 0.7), (2.2, 0.7), (2.2, 0.9), (2.0, 0.9)]
LANDMARKS = [
    MapLandmark(1, np.array([4.0, -0.5]), 0.2, 1.8),  # in plain view: reported by step 1
    MapLandmark(4, np.array([4.0, 1.1]), 0.2, 1.8),  # held back: the box within its uncertainty
    MapLandmark(6, np.array([4.0, -1.5]), 0.2, 1.8, corner=True),  # a corner (held back below)
]
X = np.zeros(4)  # at the origin, looking along +x
COV = np.diag([0.05**2, 0.05**2, math.radians(2.0) ** 2, 0.0])
# the pose a pair implies, fused with the prediction: at the truth, tight
POSE = np.array([0.0, 0.0, stereo.camera_angle(X)])
POSE_COV = np.diag([1e-4**2, 1e-4**2, math.radians(0.01) ** 2])


def _setup(**overrides: bool) -> tuple[SearchWindows, list[tuple[MapLandmark, SearchRegion]]]:
    windows = SearchWindows(
        LANDMARKS, [WALL, BOX], RIG, dataclasses.replace(DetectorConfig(), **overrides)
    )
    regions = [
        (lm, dataclasses.replace(r, inside=False) if lm.corner else r)
        for lm, r in windows.regions(X, COV, GEOM)
    ]
    assert {lm.id: r.inside for lm, r in regions} == {1: True, 4: False, 6: False}
    return windows, regions


def _result(regions: list[tuple[MapLandmark, SearchRegion]], **fields: object) -> DetectionResult:
    result = DetectionResult(detections=[], regions=[r for _, r in regions])
    for name, value in fields.items():
        setattr(result, name, value)
    return result


def test_step_1_decides_without_a_pair() -> None:
    windows, regions = _setup()
    result = _result(regions, mode='single')
    assert reported({0: 1, 1: 4}, X, regions, GEOM, result, windows) == ({0: 1}, [1])


def test_a_supported_pair_reports_what_it_makes_visible() -> None:
    """From the pair's pose the box no longer reaches landmark 4's window: reported. The
    corner is not re-judged. Without support and with neither of the pair passing step 1,
    nothing is re-judged."""
    windows, regions = _setup(report_when_empty=False)
    pair = _result(
        regions, mode='pair', pair_landmarks=(1, 4), implied_pose=POSE, implied_cov=POSE_COV
    )
    assignment = {0: 1, 1: 4, 2: 6}
    assert reported(assignment, X, regions, GEOM, pair, windows) == ({0: 1, 1: 4}, [1, 4])
    alone = _result(
        regions, mode='pair', pair_landmarks=(4, 6), implied_pose=POSE, implied_cov=POSE_COV
    )
    assert reported({1: 4, 2: 6}, X, regions, GEOM, alone, windows) == ({}, [1])
    alone.support = 1
    assert reported({1: 4, 2: 6}, X, regions, GEOM, alone, windows) == ({1: 4}, [1, 4])
    windows, regions = _setup(report_when_empty=False, report_from_pair=False)
    assert reported(assignment, X, regions, GEOM, pair, windows) == ({0: 1}, [1])


def test_report_when_empty_keeps_faces_not_corners() -> None:
    windows, regions = _setup()
    result = _result(regions, mode='single')
    assert reported({1: 4, 2: 6}, X, regions, GEOM, result, windows) == ({1: 4}, [4])
    windows, regions = _setup(report_when_empty=False)
    assert reported({1: 4, 2: 6}, X, regions, GEOM, result, windows) == ({}, [1])


def test_associate_border_reports_every_searched_landmark() -> None:
    windows, regions = _setup(associate_border=True)
    result = _result(regions, mode='single')
    assert reported({1: 4, 2: 6}, X, regions, GEOM, result, windows) == ({1: 4, 2: 6}, [1, 4, 6])
