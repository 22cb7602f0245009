"""perception.windows on its own: SearchWindows' step 1 (regions, the reporting rules held
back by an occluder within the lateral uncertainty), the same rules from another pose
(visible_from, step 7's), the image-edge rule (outside_px) and with_config."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from viewplan_ros.core import stereo
from viewplan_ros.perception.detector import DetectorConfig, MapLandmark, SegmentDetector
from viewplan_ros.perception.segments import ImageGeometry, SearchRegion
from viewplan_ros.perception.windows import SearchWindows

RIG = stereo.StereoRig(400.0, 0.15)
GEOM = ImageGeometry.centred(640, 480, 1.0)
WALL = [(4.0, -3.0), (4.1, -3.0), (4.1, 3.0), (4.0, 3.0)]
BOX = [(2.0, 0.7), (2.2, 0.7), (2.2, 0.9), (2.0, 0.9)]
LANDMARKS = [
    MapLandmark(1, np.array([4.0, -0.5]), 0.2, 1.8),  # in plain view
    MapLandmark(3, np.array([4.0, 1.6]), 0.2, 1.8),  # behind the box
    MapLandmark(4, np.array([4.0, 1.1]), 0.2, 1.8),  # the box within its uncertainty
    MapLandmark(5, np.array([3.0, -2.6]), 0.2, 1.8),  # beside the image at the origin
]
X = np.zeros(4)  # at the origin, looking along +x
COV = np.diag([0.05**2, 0.05**2, math.radians(2.0) ** 2, 0.0])


def _windows(**overrides: float) -> SearchWindows:
    config = dataclasses.replace(DetectorConfig(), **overrides)
    return SearchWindows(LANDMARKS, [WALL, BOX], RIG, config)


def test_regions_hold_back_what_an_occluder_may_hide() -> None:
    """Landmark 3 is behind the box (no window); 4 is searched but not reported (the box lies
    within its lateral uncertainty, and a tight covariance clears it); 5 lies beside the
    image and is not searched at outside_px = 0."""
    windows = _windows()
    by_id = {lm.id: r for lm, r in windows.regions(X, COV, GEOM)}
    assert set(by_id) == {1, 4}
    assert by_id[1].inside and not by_id[4].inside
    assert windows.occluded(X, LANDMARKS[1]) and not windows.occluded(X, LANDMARKS[0])
    tight = np.diag([1e-4**2, 1e-4**2, math.radians(0.01) ** 2, 0.0])
    assert {lm.id: r.inside for lm, r in windows.regions(X, tight, GEOM)}[4]
    # the lateral half width is region_sigma sigma_px depth / f
    sigma = math.sqrt(max(by_id[4].cov[0, 0], by_id[4].cov[1, 1]))
    assert math.isclose(windows.lateral_half(by_id[4]), 3.0 * sigma * by_id[4].depth / 400.0)


def test_outside_px_searches_beyond_the_image_edge() -> None:
    """A landmark predicted beside the image is searched only within outside_px of its edge."""
    assert 5 not in {lm.id for lm, _ in _windows().regions(X, COV, GEOM)}
    assert 5 in {lm.id for lm, _ in _windows(outside_px=400.0).regions(X, COV, GEOM)}


def test_visible_from_applies_the_rules_at_another_pose() -> None:
    """From the origin with a tiny covariance, step 7's check passes 1 and 4 (whose wedge no
    longer reaches the box) and never 3 (behind the box); max_range holds all back."""
    windows = _windows()
    pose = np.array([0.0, 0.0, stereo.camera_angle(X)])
    cov3 = np.diag([1e-4**2, 1e-4**2, math.radians(0.01) ** 2])
    assert windows.visible_from(pose, cov3, 0.0, [1, 3, 4], GEOM) == {1, 4}
    assert windows.visible_from(pose, cov3, 0.0, [], GEOM) == set()
    assert _windows(max_range=3.0).visible_from(pose, cov3, 0.0, [1, 4], GEOM) == set()


def test_with_config_shares_the_map_and_widens_the_windows() -> None:
    """with_config keeps the map's arrays (not copied) and its windows follow the new sigma;
    the detector's own regions are its windows' regions."""
    windows = _windows()
    wide = windows.with_config(dataclasses.replace(windows.config, region_sigma=5.0))
    assert wide.corner_faces is windows.corner_faces and wide.landmarks is windows.landmarks
    assert windows.config.region_sigma == 3.0
    narrow = {lm.id: r for lm, r in windows.regions(X, COV, GEOM)}[1]
    broad = {lm.id: r for lm, r in wide.regions(X, COV, GEOM)}[1]
    assert broad.u_left[1] - broad.u_left[0] > narrow.u_left[1] - narrow.u_left[0]
    det = SegmentDetector(LANDMARKS, [WALL, BOX], RIG, 1.0)

    def key(regions: list[tuple[MapLandmark, SearchRegion]]) -> list[tuple[object, ...]]:
        return [(lm.id, r.u_left, r.u_right, r.rows, r.depth, r.inside) for lm, r in regions]

    assert key(det.regions(X, COV, GEOM)) == key(windows.regions(X, COV, GEOM))
