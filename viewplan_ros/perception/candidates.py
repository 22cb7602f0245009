"""Step 5 of the detector: which triangulated pairs are candidates of which landmark.

A pair is a candidate of a landmark when its image position lies inside the landmark's gate
(chi-square on the image offsets against Eq. 13, 14) and its top and bottom rows agree with the
landmark's ``z_max`` and ``z_min`` at the measured depth (:func:`extent_ok`; the landmark's
length is a known attribute). :func:`candidates` returns the gated candidates and, for the
support of step 6, every extent-checked pair of each window.

Used by :class:`viewplan_ros.perception.detector.SegmentDetector`; imports no rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray
from viewplan_ros.perception.association import Triangulated
from viewplan_ros.perception.segments import (
    ImageGeometry,
    SearchRegion,
    iterated_gate_d2,
    row_of,
)

if TYPE_CHECKING:  # the detector module imports this one
    from viewplan_ros.perception.detector import DetectorConfig, MapLandmark

PIECE_PX = 1.5  # pieces of one edge lie this close in both images [px]


@dataclass
class Candidates:
    """What :func:`candidates` found: per landmark id with candidates, ``gated`` (pair index,
    squared image distance) and ``windowed`` (every extent-checked pair index of its window);
    ``rejected_gate`` and ``rejected_extent`` count the (landmark, pair) combinations the gate
    and the extent check turned down."""

    gated: dict[int, list[tuple[int, float]]]
    windowed: dict[int, list[int]]
    rejected_gate: int = 0
    rejected_extent: int = 0

    @property
    def count(self) -> int:
        """How many (landmark, pair) candidates passed both checks."""
        return sum(len(v) for v in self.gated.values())


def extent_tolerance(config: DetectorConfig, length_px: float) -> float:
    """How far a segment's ends may lie from a landmark's predicted rows [px], for a predicted
    length of ``length_px``."""
    return config.extent_tolerance_px + config.extent_tolerance_ratio * length_px


def extent_ok(
    pr: Triangulated,
    lm: MapLandmark,
    geometry: ImageGeometry,
    rig: StereoRig,
    config: DetectorConfig,
    pairs: list[Triangulated] | None = None,
) -> bool:
    """Do the segment's ends agree with ``z_max`` / ``z_min`` at the measured depth?

    With ``pairs``, the pieces of one edge count together: every pair within ``PIECE_PX``
    of this one in both images. An occluding edge in front of a background that changes
    brightness (a wall, then a window, then the floor) flips its polarity along its
    length, and the extraction gives one segment per polarity.
    """
    depth = float(pr.o[1])
    f = rig.focal_length
    v_top = row_of(lm.z_max, depth, geometry, f)
    v_bot = row_of(lm.z_min, depth, geometry, f)
    lo, hi = 0.0, float(geometry.height - 1)
    p_top, p_bot = min(max(v_top, lo), hi), min(max(v_bot, lo), hi)
    predicted = p_bot - p_top + 1.0
    if predicted < 2.0:
        return False
    tol = extent_tolerance(config, v_bot - v_top + 1.0)
    pieces = [pr]
    if pairs is not None:
        pieces = [
            q for q in pairs if abs(q.xl - pr.xl) <= PIECE_PX and abs(q.xr - pr.xr) <= PIECE_PX
        ] or [pr]
    spans = sorted(
        (
            0.5 * (q.pair.left.top + q.pair.right.top),
            0.5 * (q.pair.left.bottom + q.pair.right.bottom),
        )
        for q in pieces
    )
    top = spans[0][0]
    bottom = max(b for _, b in spans)
    if not lm.corner and (top < p_top - tol or bottom > p_bot + tol):
        return False
    covered, reach = 0.0, -math.inf
    for a, b in spans:  # the union of the pieces' rows inside the predicted extent
        a, b = max(a, p_top, reach), min(b, p_bot)
        if b >= a:
            covered += b - a + 1.0
            reach = b + 1.0
    clipped = v_top < lo and v_bot > hi
    need = config.min_coverage_clipped if clipped else config.min_coverage
    return covered >= need * predicted


def candidates(
    x: FloatArray,
    cov: FloatArray,
    pairs: list[Triangulated],
    cands: dict[int, list[int]],
    regions: list[tuple[MapLandmark, SearchRegion]],
    geometry: ImageGeometry,
    rig: StereoRig,
    config: DetectorConfig,
) -> Candidates:
    """Step 5: candidates per landmark, gated in the image against Eq. (13), (14) at the final
    linearisation of an iterated update from the prior ``(x, cov)``
    (:func:`~viewplan_ros.perception.segments.iterated_gate_d2`), and checked against the
    landmark's extent. ``cands`` holds, per landmark id, the indices of the
    pairs matched in its window. Returns, per landmark id with candidates, the gated ones
    ``(pair index, squared image distance)`` and every extent-checked pair of its window (the
    support of step 6: the right hypothesis moves the others' predicted columns, often out of
    the gates drawn around the wrong prediction)."""
    found = Candidates(gated={}, windowed={})
    gated = found.gated
    by_id = {lm.id: lm for lm, _ in regions}
    # All (region, candidate) combinations at once for the gate; the extent check (a few
    # rows of arithmetic) only for the ones that pass it.
    flat = [(k, idx) for k, (lm, _) in enumerate(regions) for idx in cands[lm.id]]
    if flat:
        rk = np.array([k for k, _ in flat], dtype=np.intp)
        pk = np.array([idx for _, idx in flat], dtype=np.intp)
        lm_xy = np.array([lm.xy for lm, _ in regions], dtype=float).reshape(-1, 2)[rk]
        meas = np.array([[pr.xl, pr.xr] for pr in pairs])[pk]
        d2_all = iterated_gate_d2(x, cov, lm_xy, meas, rig, config.sigma_pixel)
        passed = d2_all <= config.gate_chi2
        found.rejected_gate += int(np.count_nonzero(~passed))
        for j in np.flatnonzero(passed).tolist():
            lm = regions[int(rk[j])][0]
            idx = int(pk[j])
            if not extent_ok(pairs[idx], lm, geometry, rig, config, pairs):
                found.rejected_extent += 1
                continue
            gated.setdefault(lm.id, []).append((idx, float(d2_all[j])))
    found.windowed.update(
        {
            lid: [
                idx
                for idx in cands.get(lid, [])
                if any(idx == g for g, _ in gated[lid])
                or extent_ok(pairs[idx], by_id[lid], geometry, rig, config, pairs)
            ]
            for lid in gated
        }
    )
    return found
