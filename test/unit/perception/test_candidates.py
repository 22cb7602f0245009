"""perception.candidates on its own: the extent check (ends, coverage, corners, the pieces of
one edge counted together) and step 5's gate with its counters."""

from __future__ import annotations

import math

import numpy as np

from viewplan_ros.core import stereo
from viewplan_ros.perception.association import Triangulated
from viewplan_ros.perception.candidates import (
    PIECE_PX,
    candidates,
    extent_ok,
    extent_tolerance,
)
from viewplan_ros.perception.detector import DetectorConfig, MapLandmark
from viewplan_ros.perception.matching import SegmentPair
from viewplan_ros.perception.pairs import triangulate_pair
from viewplan_ros.perception.segments import ImageGeometry, SearchRegion, Segment, row_of

RIG = stereo.StereoRig(400.0, 0.15)
GEOM = ImageGeometry.centred(640, 480, 1.0)
CONFIG = DetectorConfig()
LM = MapLandmark(1, np.array([4.0, 0.0]), 0.2, 1.8)
DEPTH = 4.0
XL = 400.0 * 0.15 / DEPTH  # Eq. (11) for a landmark straight ahead at DEPTH
TOP = row_of(LM.z_max, DEPTH, GEOM, RIG.focal_length)
BOTTOM = row_of(LM.z_min, DEPTH, GEOM, RIG.focal_length)


def _pair(top: float, bottom: float, xl: float = XL, xr: float = -XL) -> Triangulated:
    seg = Segment(0.0, 0.5 * (top + bottom), 0.0, top, bottom, 1, 50.0)
    found = triangulate_pair(SegmentPair(seg, seg, 1.0, seg.v_mid), xl, xr, RIG, 1.0)
    assert found is not None
    return found


def test_extent_tolerance_is_pixels_plus_a_fraction() -> None:
    assert extent_tolerance(CONFIG, 100.0) == CONFIG.extent_tolerance_px + 0.1 * 100.0


def test_extent_check_ends_and_coverage() -> None:
    """The whole landmark passes; a segment reaching far beyond its ends fails unless the
    landmark is a corner; one covering a third of it fails."""
    assert extent_ok(_pair(TOP, BOTTOM), LM, GEOM, RIG, CONFIG)
    long = _pair(TOP - 60.0, BOTTOM + 60.0)
    assert not extent_ok(long, LM, GEOM, RIG, CONFIG)
    corner = MapLandmark(1, LM.xy, LM.z_min, LM.z_max, corner=True)
    assert extent_ok(long, corner, GEOM, RIG, CONFIG)
    third = TOP + (BOTTOM - TOP) / 3.0
    assert not extent_ok(_pair(TOP, third), LM, GEOM, RIG, CONFIG)


def test_pieces_of_one_edge_count_together() -> None:
    """Two halves of one edge (polarity flips along it) fail alone and pass together when they
    lie within PIECE_PX in both images; a piece farther away does not help."""
    mid = 0.5 * (TOP + BOTTOM)
    upper, lower = _pair(TOP, mid), _pair(mid + 1.0, BOTTOM, XL + 0.5 * PIECE_PX)
    assert not extent_ok(upper, LM, GEOM, RIG, CONFIG)
    assert extent_ok(upper, LM, GEOM, RIG, CONFIG, [upper, lower])
    away = _pair(mid + 1.0, BOTTOM, XL + 2.0 * PIECE_PX)
    assert not extent_ok(upper, LM, GEOM, RIG, CONFIG, [upper, away])


def test_candidates_gate_and_count() -> None:
    """Step 5: the pair at the predicted position is a candidate; one 10 sigma off is counted
    by the gate, a short one by the extent check; windowed keeps every extent-checked pair of
    the window (the gated one among them). The gate is the landmark's position in the map
    against the prior (``ekf.innovation_nis_many``): here a pose known to 1 cm and 0.2 deg,
    looking along x at the landmark 4 m ahead, about 2 px in the image."""
    sigma = 2.0
    x = np.zeros(4)
    cov = np.diag([1e-4, 1e-4, 1e-5, 0.0])
    region = SearchRegion(
        1,
        np.array([XL, -XL]),
        np.eye(2) * sigma**2,
        (300, 340),
        (280, 320),
        (int(math.floor(TOP)), int(math.ceil(BOTTOM))),
        DEPTH,
        (3.5, 4.5),
    )
    good = _pair(TOP, BOTTOM)
    far = _pair(TOP, BOTTOM, XL + 10.0 * sigma, -XL + 10.0 * sigma)
    short = _pair(TOP, TOP + 10.0, XL + 1.5 * sigma)  # beyond PIECE_PX of good
    pairs = [good, far, short]
    found = candidates(x, cov, pairs, {1: [0, 1, 2]}, [(LM, region)], GEOM, RIG, CONFIG)
    assert [idx for idx, _ in found.gated[1]] == [0]
    assert found.gated[1][0][1] < 1e-9
    assert (found.rejected_gate, found.rejected_extent, found.count) == (1, 1, 1)
    assert found.windowed == {1: [0, 1]}
    empty = candidates(x, cov, pairs, {1: []}, [(LM, region)], GEOM, RIG, CONFIG)
    assert (empty.gated, empty.windowed, empty.count) == ({}, {}, 0)
