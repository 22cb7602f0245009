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

Beyond the paper, for the pieces an edge breaks into. An occluding edge in front of a background
that changes along it (ceiling, a wall, the floor) flips its polarity or fades where the
background does, and the two cameras, looking past the edge along different rays, see those
changes at different rows: the edge is one, its pieces differ between the images. So

* segments within ``collinear_px`` columns of each other form a *column* (:func:`columns`); in
  the DP's order a column's pieces go from top to bottom (:func:`dp_order`), since the ordering
  constraint binds along each row and pieces that share no row do not constrain each other;
* the overlap and length terms are the better of the two segments' and of their columns' row
  spans (the two segments must still share a row).

This module imports no rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core.types import FloatArray
from viewplan_ros.perception.segments import Segment, join_pieces


@dataclass(frozen=True)
class MatchParams:
    """Weights and limits of the similarity (see the module docstring); ``collinear_px``: the
    largest column difference [px] of two segments of one column (:func:`columns`); negative:
    every segment is a column of its own, the matching as section 4 has it."""

    w_overlap: float = 0.5
    w_orientation: float = 0.25
    w_length: float = 0.25
    max_angle_diff: float = np.radians(10.0)
    min_similarity: float = 0.85
    min_contrast_ratio: float = 0.6
    max_grey_diff: float = 15.0
    collinear_px: float = 1.0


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
    the same contrast (our addition to Lee and Leou's three terms).  :func:`match_segments` also
    requires the grey level on at least one side of the edge to agree within ``max_grey_diff``.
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


class MatchTables:
    """Similarity and disparity of every left/right pair of two segment lists, computed once.

    The detector extracts segments once per image and matches them inside many search regions;
    :meth:`match` runs the dynamic programming of :func:`match_segments` on a subset.
    """

    def __init__(self, left: list[Segment], right: list[Segment], params: MatchParams) -> None:
        self.left, self.right, self.params = left, right, params
        at_l, at_r = _attributes(left), _attributes(right)
        # rank of every segment in the DP's order (dp_order); when that is the index order, as
        # it mostly is (extract_segments returns its segments in column order), no sorting
        order_l, column_l = columns(at_l[0], at_l[3], params.collinear_px)
        order_r, column_r = columns(at_r[0], at_r[3], params.collinear_px)
        self._rank_left, self._rank_right = _ranks(order_l), _ranks(order_r)
        self._ordered = bool(
            np.all(np.diff(self._rank_left) > 0) and np.all(np.diff(self._rank_right) > 0)
        )
        self._column_left, self._column_right = column_l, column_r
        # segments alone in their column (most): their edge is the segment itself
        self._alone_left = (np.bincount(column_l) == 1)[column_l].tolist() if left else []
        self._alone_right = (np.bincount(column_r) == 1)[column_r].tolist() if right else []
        self._edges: dict[tuple[int, int], tuple[Segment, Segment, float]] = {}
        if not left or not right:
            self.sim = np.zeros((len(left), len(right)))
            self.disparity = np.zeros_like(self.sim)
            self.v_mid = np.zeros_like(self.sim)
            return
        a = at_l[:, :, None]
        b = at_r[:, None, :]
        top_l, bottom_l = _column_extent(at_l[3], at_l[4], column_l)
        top_r, bottom_r = _column_extent(at_r[3], at_r[4], column_r)
        lines = (top_l[:, None], bottom_l[:, None], top_r[None, :], bottom_r[None, :])
        self.sim = _similarity_matrix(left, right, params, a, b, lines)
        self.sim[self.sim < params.min_similarity] = 0.0
        # middle row of the overlap and the disparity u_l - u_r there, for every (i, j)
        self.v_mid = 0.5 * (np.maximum(a[3], b[3]) + np.minimum(a[4], b[4]))
        v = self.v_mid
        self.disparity = (a[0] + a[2] * (v - a[1])) - (b[0] + b[2] * (v - b[1]))

    def match(
        self,
        li: NDArray[np.intp],
        ri: NDArray[np.intp],
        disparity_range: tuple[float, float],
        ascending: bool = False,
    ) -> list[SegmentPair]:
        """DP over the left segments ``li`` and right segments ``ri`` (indices, any order;
        ``ascending`` says that they are in ascending order)."""
        if len(li) == 0 or len(ri) == 0:
            return []
        if not (ascending and self._ordered):
            li = li[np.argsort(self._rank_left[li], kind='stable')]
            ri = ri[np.argsort(self._rank_right[ri], kind='stable')]
        sim = self.sim[li][:, ri]
        disparity = self.disparity[li][:, ri]
        d_lo, d_hi = disparity_range
        sim[(disparity < d_lo) | (disparity > d_hi)] = 0.0
        rows, cols = np.nonzero(sim)
        if not len(rows):
            return []
        if len(rows) == 1 or (np.all(np.diff(rows) > 0) and np.all(np.diff(cols) > 0)):
            # no two candidates conflict (one per row and column, in order): the DP's optimum
            # is all of them, and the only one (every similarity is positive)
            matched = [
                (int(li[r]), int(ri[c]), float(sim[r, c]))
                for r, c in zip(rows.tolist(), cols.tolist(), strict=True)
            ]
        else:
            # rows without a candidate only copy the row above in the DP and its backtracking
            keep = np.unique(rows)
            matched = _dp(sim[keep].tolist(), li[keep])
            matched = [(a, int(ri[c]), s) for a, c, s in matched]
        # One pair per edge: the matched pieces of one column with pieces of one column in the
        # other image are one edge, and the association must not give two landmarks two
        # pieces of it.
        pairs: list[SegmentPair] = []
        edges: set[tuple[int, int]] = set()
        for a, b, s in matched:
            if self._alone_left[a] and self._alone_right[b]:
                pairs.append(
                    SegmentPair(self.left[a], self.right[b], float(s), float(self.v_mid[a, b]))
                )
                continue
            key = (int(self._column_left[a]), int(self._column_right[b]))
            if key in edges:
                continue
            edges.add(key)
            left, right, s_edge = self._edge(key)
            if left is self.left[a] and right is self.right[b]:
                pairs.append(SegmentPair(left, right, float(s), float(self.v_mid[a, b])))
            else:
                v = 0.5 * (max(left.top, right.top) + min(left.bottom, right.bottom))
                pairs.append(SegmentPair(left, right, s_edge, v))
        return pairs

    def _edge(self, key: tuple[int, int]) -> tuple[Segment, Segment, float]:
        """The edge of a left and a right column: the pieces of each that match a piece of the
        other (similarity above the threshold, any disparity), joined (:func:`join_pieces`);
        the same objects for every call (the detector tells pairs apart by identity)."""
        edge = self._edges.get(key)
        if edge is None:
            li = np.flatnonzero(self._column_left == key[0])
            ri = np.flatnonzero(self._column_right == key[1])
            sim = self.sim[np.ix_(li, ri)]
            li, ri = li[(sim > 0.0).any(axis=1)], ri[(sim > 0.0).any(axis=0)]
            edge = (
                join_pieces([self.left[k] for k in li]),
                join_pieces([self.right[k] for k in ri]),
                float(sim.max()),
            )
            self._edges[key] = edge
        return edge


def _dp(sl: list[list[float]], li: NDArray[np.intp]) -> list[tuple[int, int, float]]:
    """The order-preserving set of pairs with the largest total similarity over the table
    ``sl`` (rows: left segments ``li``; columns: right segments, their positions returned):
    ``(left index, column, similarity)`` in order."""
    n, m = len(sl), len(sl[0])
    # score[i][j]: best total over the first i left and j right segments; a pair adds its
    # similarity. Plain lists: the tables are small and numpy element access is slower.
    score = [[0.0] * (m + 1) for _ in range(n + 1)]
    for i in range(1, n + 1):
        row, prev, sim_row = score[i], score[i - 1], sl[i - 1]
        for j in range(1, m + 1):
            best = prev[j] if prev[j] > row[j - 1] else row[j - 1]
            s = sim_row[j - 1]
            if s > 0.0 and prev[j - 1] + s > best:
                best = prev[j - 1] + s
            row[j] = best
    matched: list[tuple[int, int, float]] = []
    i, j = n, m
    while i > 0 and j > 0:
        s = sl[i - 1][j - 1]
        if s > 0.0 and score[i][j] == score[i - 1][j - 1] + s:
            matched.append((int(li[i - 1]), j - 1, s))
            i, j = i - 1, j - 1
        elif score[i][j] == score[i - 1][j]:
            i -= 1
        else:
            j -= 1
    matched.reverse()
    return matched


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
    tables = MatchTables(left, right, params)
    return tables.match(np.arange(len(left)), np.arange(len(right)), disparity_range)


def dp_order(segments: list[Segment], collinear_px: float) -> list[int]:
    """The order of ``segments`` (indices) along the image row for the dynamic programming.

    Column order, except that the pieces of one column (:func:`columns`) go from top to bottom.
    The ordering constraint holds along each image row (an epipolar line): segments that share
    no row do not constrain each other. Pieces of one edge share no row, and their sub-pixel
    columns scatter by a few tenths of a pixel; ordered by those, the upper piece of an edge can
    come first in one image and second in the other, and the DP could then match only one.
    """
    u = np.array([s.u for s in segments], dtype=float)
    top = np.array([s.top for s in segments], dtype=float)
    order: list[int] = columns(u, top, collinear_px)[0].tolist()
    return order


def columns(
    u: FloatArray, top: FloatArray, collinear_px: float
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The DP's order (:func:`dp_order`) of segments at columns ``u`` with first rows ``top``,
    and per segment the index of its *column*: from the leftmost segment not yet in a column,
    the segments whose ``u`` is within ``collinear_px`` of it."""
    by_column = np.lexsort((top, u))
    us = u[by_column].tolist()
    label = np.empty(len(us), dtype=np.intp)
    first, k = -np.inf, -1
    for i, ui in enumerate(us):
        if ui - first > collinear_px:
            first, k = ui, k + 1
        label[i] = k
    column = np.empty(len(us), dtype=np.intp)
    column[by_column] = label
    return np.lexsort((u, top, column)), column


def _column_extent(
    top: FloatArray, bottom: FloatArray, column: NDArray[np.intp]
) -> tuple[FloatArray, FloatArray]:
    """Per segment, the first and last row of all the segments of its column (:func:`columns`)."""
    n = int(column.max()) + 1 if len(column) else 0
    c_top = np.full(n, np.inf)
    c_bottom = np.full(n, -np.inf)
    np.minimum.at(c_top, column, top)
    np.maximum.at(c_bottom, column, bottom)
    return c_top[column], c_bottom[column]


def _ranks(order: NDArray[np.intp]) -> NDArray[np.intp]:
    """``rank[i]``: the position of index ``i`` in ``order``."""
    rank = np.empty(len(order), dtype=np.intp)
    rank[order] = np.arange(len(order))
    return rank


def _attributes(segs: list[Segment]) -> FloatArray:
    """Rows: u, v_mid, slope, top, bottom, polarity, strength, grey left, grey right."""
    return np.array(
        [
            [s.u, s.v_mid, s.slope, s.top, s.bottom, s.polarity, s.strength]
            + [s.grey_left, s.grey_right]
            for s in segs
        ],
        dtype=float,
    ).T.reshape(9, len(segs))


def _similarity_matrix(
    ls: list[Segment],
    rs: list[Segment],
    params: MatchParams,
    a: FloatArray | None = None,
    b: FloatArray | None = None,
    lines: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None = None,
) -> FloatArray:
    """:func:`similarity` of every left/right pair at once, shape (len(ls), len(rs)); ``a``,
    ``b``: the :func:`_attributes` of ``ls`` and ``rs`` as ``(9, n, 1)`` and ``(9, 1, m)``, if
    already at hand.

    ``lines``: the first and last rows of each segment's column, left ``(n, 1)`` and right
    ``(1, m)`` (:func:`columns`). The overlap and length terms are then the better of the
    segments' and their columns' (the segments themselves must still share a row): the pieces of
    one edge end where the background behind it changes, and the two cameras see it change at
    other rows, so the pieces differ between the images where the edge does not.
    """
    if a is None:
        a = _attributes(ls)[:, :, None]
    if b is None:
        b = _attributes(rs)[:, None, :]
    inter = np.minimum(a[4], b[4]) - np.maximum(a[3], b[3]) + 1.0
    extent = _extent_terms(params, a[3], a[4], b[3], b[4])
    if lines is not None:
        extent = np.maximum(extent, _extent_terms(params, *lines))
    dangle = np.abs(np.arctan(a[2]) - np.arctan(b[2]))
    orient = np.maximum(0.0, 1.0 - dangle / params.max_angle_diff)
    sim = extent + params.w_orientation * orient
    lo, hi = np.minimum(a[6], b[6]), np.maximum(a[6], b[6])
    with np.errstate(divide='ignore', invalid='ignore'):
        contrast_ok = (hi > 0.0) & (lo >= params.min_contrast_ratio * hi)
    # the surface on at least one side of the edge looks the same in both images (the other
    # side may differ at an occluding boundary); NaN (unknown) passes
    side = np.minimum(np.abs(a[7] - b[7]), np.abs(a[8] - b[8]))
    grey_ok = ~(side > params.max_grey_diff)
    ok = (a[5] == b[5]) & (inter > 0.0) & contrast_ok & grey_ok
    return np.where(ok, sim, 0.0)


def _extent_terms(
    params: MatchParams, ta: FloatArray, ba: FloatArray, tb: FloatArray, bb: FloatArray
) -> FloatArray:
    """The weighted overlap and length terms of row spans ``ta..ba`` and ``tb..bb``."""
    overlap = np.maximum(np.minimum(ba, bb) - np.maximum(ta, tb) + 1.0, 0.0)
    union = np.maximum(ba, bb) - np.minimum(ta, tb) + 1.0
    la, lb = ba - ta + 1.0, bb - tb + 1.0
    length = np.minimum(la, lb) / np.maximum(la, lb)
    terms: FloatArray = params.w_overlap * overlap / union + params.w_length * length
    return terms


def _overlap_mid(a: Segment, b: Segment) -> float | None:
    """Middle row of the two row spans' overlap, or None if they do not overlap."""
    top = max(a.top, b.top)
    bottom = min(a.bottom, b.bottom)
    if bottom < top:
        return None
    return 0.5 * (top + bottom)
