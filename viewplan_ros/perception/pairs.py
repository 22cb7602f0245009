"""Steps 2-4 of the detector: the segments in the search windows, their stereo pairs, and
each pair triangulated into a measurement.

* :func:`extract_in_windows` (step 2): one extraction per image over the union of the windows
  (:func:`segments.extract_segments`);
* :func:`window_pairs` (steps 3 and 4): each window's segments matched by dynamic programming
  inside its disparity interval (:class:`matching.MatchTables`), every pair triangulated once
  (:func:`triangulate_pair`: position Eq. 5, covariance Eq. 8).

Used by :class:`viewplan_ros.perception.detector.SegmentDetector`; imports no rclpy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core import stereo
from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray
from viewplan_ros.perception.association import Triangulated
from viewplan_ros.perception.matching import MatchParams, MatchTables, SegmentPair
from viewplan_ros.perception.segments import (
    ExtractionParams,
    ImageGeometry,
    SearchRegion,
    Segment,
    extract_segments,
)

if TYPE_CHECKING:  # the detector module imports this one
    from viewplan_ros.perception.detector import MapLandmark


def _rows_and_columns(segments: list[Segment]) -> FloatArray:
    """``(4, n)``: top, bottom, u at v = 0, slope of each segment (for :func:`_inside_many`)."""
    return np.array(
        [[g.top, g.bottom, g.u - g.slope * g.v_mid, g.slope] for g in segments], dtype=float
    ).T.reshape(4, len(segments))


def _inside_many(attr: FloatArray, columns: FloatArray, rows: FloatArray) -> NDArray[np.bool_]:
    """Which segments lie in each of ``r`` windows (``(r, 2)`` inclusive columns and rows):
    ``(r, n)``, true where the segment's line crosses the window's columns within its rows (the
    segment and the rows overlapping), for ``attr`` from :func:`_rows_and_columns`."""
    top = np.maximum(attr[0][None, :], rows[:, 0:1])
    bottom = np.minimum(attr[1][None, :], rows[:, 1:2])
    u = attr[2][None, :] + attr[3][None, :] * 0.5 * (top + bottom)
    inside: NDArray[np.bool_] = (bottom >= top) & (u >= columns[:, 0:1]) & (u <= columns[:, 1:2])
    return inside


def extract_in_windows(
    left: NDArray[np.uint8],
    right: NDArray[np.uint8],
    regions: list[tuple[MapLandmark, SearchRegion]],
    params: ExtractionParams,
) -> tuple[list[Segment], list[Segment]]:
    """Step 2: one extraction per image over the union of the windows; each region then
    takes the segments inside its columns that overlap its rows (:func:`window_pairs`)."""
    rows = (min(r.rows[0] for _, r in regions), max(r.rows[1] for _, r in regions))
    all_l = extract_segments(
        left,
        (min(r.u_left[0] for _, r in regions), max(r.u_left[1] for _, r in regions)),
        rows,
        params,
    )
    all_r = extract_segments(
        right,
        (min(r.u_right[0] for _, r in regions), max(r.u_right[1] for _, r in regions)),
        rows,
        params,
    )
    return all_l, all_r


def triangulate_pair(
    sp: SegmentPair, xl: float, xr: float, rig: StereoRig, sigma_pixel: float
) -> Triangulated | None:
    """The pair ``sp`` at image offsets ``xl``, ``xr`` [px] as a measurement: position (Eq. 5)
    and covariance (Eq. 8, pixel error ``sigma_pixel``); None without a positive disparity."""
    image = np.array([xl, xr])
    if not xl - xr > 0.0:
        return None
    o = stereo.triangulate(image, rig)  # Eq. (5)
    cov = stereo.triangulation_covariance(image, rig, sigma_pixel)  # Eq. (8)
    return Triangulated(sp, o, cov, xl, xr)


def window_pairs(
    all_l: list[Segment],
    all_r: list[Segment],
    regions: list[tuple[MapLandmark, SearchRegion]],
    geometry: ImageGeometry,
    rig: StereoRig,
    matching: MatchParams,
    sigma_pixel: float,
) -> tuple[list[Triangulated], dict[int, list[int]]]:
    """Steps 3 and 4: match the segments of each window inside its disparity interval and
    triangulate every pair once. Returns the pairs and, per landmark id, the indices of the
    pairs matched in its window."""
    pairs: list[Triangulated] = []
    seen: dict[tuple[int, int], int] = {}
    cands: dict[int, list[int]] = {}
    tables = MatchTables(all_l, all_r, matching)
    rows_arr = np.array([r.rows for _, r in regions], dtype=float)
    in_l = _inside_many(
        _rows_and_columns(all_l), np.array([r.u_left for _, r in regions], float), rows_arr
    )
    in_r = _inside_many(
        _rows_and_columns(all_r), np.array([r.u_right for _, r in regions], float), rows_arr
    )
    two_af = 2.0 * rig.half_baseline * rig.focal_length
    for k, (lm, region) in enumerate(regions):
        segs_l = np.flatnonzero(in_l[k])
        segs_r = np.flatnonzero(in_r[k])
        if not len(segs_l) or not len(segs_r):
            cands[lm.id] = []
            continue
        # The region's depth interval (segments.disparity_interval) as disparities; in
        # columns: u_l - u_r = x_l - x_r + (cx_l - cx_r).
        shift = geometry.cx_left - geometry.cx_right
        near, far = region.depth_range
        d_range = (max(two_af / far, 0.5) + shift, two_af / near + shift)
        matched = tables.match(segs_l, segs_r, d_range, ascending=True)
        ids: list[int] = []
        for sp in matched:
            key = (id(sp.left), id(sp.right))
            idx = seen.get(key)
            if idx is None:
                new_pair = triangulate_pair(
                    sp,
                    sp.u_left - geometry.cx_left,
                    sp.u_right - geometry.cx_right,
                    rig,
                    sigma_pixel,
                )
                if new_pair is None:
                    continue
                pairs.append(new_pair)
                idx = seen[key] = len(pairs) - 1
            if idx not in ids:
                ids.append(idx)
        cands[lm.id] = ids
    return pairs, cands
