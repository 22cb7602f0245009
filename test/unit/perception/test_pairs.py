"""perception.pairs on its own: triangulation of a matched pair (Eq. 5, 8; none without a
positive disparity) and steps 2-4 on a synthetic pair with one vertical edge, matched only
inside the window's disparity interval."""

from __future__ import annotations

import numpy as np

from viewplan_ros.core import stereo
from viewplan_ros.perception.detector import MapLandmark
from viewplan_ros.perception.matching import MatchParams, SegmentPair
from viewplan_ros.perception.pairs import extract_in_windows, triangulate_pair, window_pairs
from viewplan_ros.perception.segments import ExtractionParams, ImageGeometry, SearchRegion, Segment

RIG = stereo.StereoRig(400.0, 0.15)
GEOM = ImageGeometry.centred(640, 480, 1.0)
LM = MapLandmark(1, np.array([3.0, 0.0]), 0.2, 1.8)


def _image(edge: int) -> np.ndarray:
    """A mono8 image with one vertical step edge at column ``edge``, rows 100-380."""
    image = np.full((480, 640), 100, np.uint8)
    image[100:381, edge:] = 200
    return image


def _region(depth_range: tuple[float, float]) -> SearchRegion:
    return SearchRegion(
        1, np.array([20.0, -20.0]), np.eye(2) * 4.0, (320, 360), (280, 320), (90, 390), 3.0,
        depth_range,
    )  # fmt: skip


def test_triangulate_pair_is_eq5_and_eq8() -> None:
    seg = Segment(0.0, 0.0, 0.0, 0.0, 10.0, 1, 50.0)
    sp = SegmentPair(seg, seg, 1.0, 5.0)
    found = triangulate_pair(sp, 20.0, -20.0, RIG, 1.5)
    assert found is not None and found.pair is sp
    image = np.array([20.0, -20.0])
    assert np.array_equal(found.o, stereo.triangulate(image, RIG))
    assert np.array_equal(found.cov, stereo.triangulation_covariance(image, RIG, 1.5))
    assert np.isclose(found.o[1], 2.0 * 0.15 * 400.0 / 40.0)
    assert triangulate_pair(sp, 20.0, 20.0, RIG, 1.0) is None
    assert triangulate_pair(sp, -20.0, 20.0, RIG, 1.0) is None


def test_one_edge_is_one_pair_at_its_depth() -> None:
    """The edge at columns 340 (left) and 300 (right), 40 px of disparity: 3 m. Extracted once
    per image, matched in the window, triangulated at 3 m; a window whose depth interval
    excludes 3 m matches nothing."""
    left, right = _image(340), _image(300)
    regions = [(LM, _region((2.5, 3.5)))]
    segs_l, segs_r = extract_in_windows(left, right, regions, ExtractionParams())
    assert len(segs_l) == 1 and len(segs_r) == 1
    assert abs(segs_l[0].u - 339.5) <= 1.0 and segs_l[0].polarity == 1
    pairs, cands = window_pairs(segs_l, segs_r, regions, GEOM, RIG, MatchParams(), 1.0)
    assert cands == {1: [0]}
    (pair,) = pairs
    assert abs(float(pair.o[1]) - 3.0) < 0.1
    assert abs(pair.xl - (pair.pair.u_left - GEOM.cx_left)) < 1e-12
    near = [(LM, _region((1.0, 2.0)))]
    assert window_pairs(segs_l, segs_r, near, GEOM, RIG, MatchParams(), 1.0) == ([], {1: []})
