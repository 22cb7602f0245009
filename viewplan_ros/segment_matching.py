"""Stereo correspondence of vertical segments by dynamic programming (section 4, Lee and Leou).

The similarity of a left segment ``l`` and a right segment ``r`` combines, as in section 4,

* the overlap ratio of their row spans (rectified images: a point is on the same row in both),
  ``|rows(l) & rows(r)| / |rows(l) | rows(r)|``;
* orientation similarity ``1 - |angle(l) - angle(r)| / max_angle_diff``;
* length similarity ``min(len) / max(len)``;

weighted and summed (weights add up to 1). Candidates must have the same edge polarity and a
similar contrast, a
disparity ``u_l - u_r`` inside the allowed interval and a similarity of at least
``min_similarity``. Dynamic programming over the two column-ordered lists then picks the set of
pairs with the largest total similarity that keeps the left-to-right order in both images (the
epipolar ordering constraint of opaque surfaces): pair ``(i, j)`` and ``(i', j')`` with ``i < i'``
must have ``j < j'``.

This module imports no rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from viewplan_ros.segments import Segment


@dataclass(frozen=True)
class MatchParams:
    """Weights and limits of the similarity (see the module docstring)."""

    w_overlap: float = 0.5
    w_orientation: float = 0.25
    w_length: float = 0.25
    max_angle_diff: float = np.radians(10.0)
    min_similarity: float = 0.85
    min_contrast_ratio: float = 0.6


@dataclass(frozen=True)
class SegmentPair:
    """A left/right correspondence; ``v`` is the middle row of the overlap [px]."""

    left: Segment
    right: Segment
    similarity: float
    v: float

    @property
    def u_left(self) -> float:
        """Left column at the overlap's middle row [px]."""
        return self.left.column_at(self.v)

    @property
    def u_right(self) -> float:
        """Right column at the overlap's middle row [px]."""
        return self.right.column_at(self.v)


def similarity(left: Segment, right: Segment, params: MatchParams) -> float:
    """Overlap, orientation and length similarity in [0, 1]; 0 for incompatible segments.

    Incompatible: another polarity, no common row, or contrasts (mean gradient) whose ratio is
    below ``min_contrast_ratio`` -- both cameras see the same surfaces, so a true pair has about
    the same contrast (our addition to Lee and Leou's three terms).
    """
    if left.polarity != right.polarity:
        return 0.0
    lo, hi = sorted((left.strength, right.strength))
    if hi <= 0.0 or lo / hi < params.min_contrast_ratio:
        return 0.0
    inter = min(left.bottom, right.bottom) - max(left.top, right.top) + 1.0
    if inter <= 0.0:
        return 0.0
    union = max(left.bottom, right.bottom) - min(left.top, right.top) + 1.0
    overlap = inter / union
    dangle = abs(left.orientation - right.orientation)
    orient = max(0.0, 1.0 - dangle / params.max_angle_diff)
    length = min(left.length, right.length) / max(left.length, right.length)
    return params.w_overlap * overlap + params.w_orientation * orient + params.w_length * length


def match_segments(
    left: list[Segment],
    right: list[Segment],
    disparity_range: tuple[float, float],
    params: MatchParams,
) -> list[SegmentPair]:
    """The order-preserving set of pairs with the largest total similarity (dynamic programming).

    ``left`` and ``right`` may come in any order; they are sorted by column here.
    ``disparity_range`` bounds ``u_l - u_r`` [px] (inclusive).
    """
    if not left or not right:
        return []
    ls = sorted(left, key=lambda s: s.u)
    rs = sorted(right, key=lambda s: s.u)
    n, m = len(ls), len(rs)
    d_lo, d_hi = disparity_range
    sim = np.zeros((n, m))
    for i, a in enumerate(ls):
        for j, b in enumerate(rs):
            v = _overlap_mid(a, b)
            if v is None:
                continue
            d = a.column_at(v) - b.column_at(v)
            if not d_lo <= d <= d_hi:
                continue
            s = similarity(a, b, params)
            if s >= params.min_similarity:
                sim[i, j] = s
    if not sim.any():
        return []
    # score[i, j]: best total over ls[:i] and rs[:j]; a pair adds its similarity.
    score = np.zeros((n + 1, m + 1))
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            best = max(score[i - 1, j], score[i, j - 1])
            s = sim[i - 1, j - 1]
            if s > 0.0:
                best = max(best, score[i - 1, j - 1] + s)
            score[i, j] = best
    pairs: list[SegmentPair] = []
    i, j = n, m
    while i > 0 and j > 0:
        s = sim[i - 1, j - 1]
        if s > 0.0 and score[i, j] == score[i - 1, j - 1] + s:
            a, b = ls[i - 1], rs[j - 1]
            v = _overlap_mid(a, b)
            assert v is not None
            pairs.append(SegmentPair(a, b, float(s), v))
            i, j = i - 1, j - 1
        elif score[i, j] == score[i - 1, j]:
            i -= 1
        else:
            j -= 1
    pairs.reverse()
    return pairs


def _overlap_mid(a: Segment, b: Segment) -> float | None:
    """Middle row of the two row spans' overlap, or None if they do not overlap."""
    top = max(a.top, b.top)
    bottom = min(a.bottom, b.bottom)
    if bottom < top:
        return None
    return 0.5 * (top + bottom)
