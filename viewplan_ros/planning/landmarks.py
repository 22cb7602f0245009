"""Landmark planning (section 3.3): which known landmarks to look at from the next viewpoint.

From the landmark candidates the planner selects the *nearest pair* that is *visible* from the
predicted viewpoint, else the *nearest single* landmark; the head is panned to the centre of the
pair (the mean of the two bearings) or to the landmark. Beyond the paper, with nothing visible in
that sense, the nearest landmark whose predicted image columns are in both images is looked at
(its k-sigma area only partly inside); with not even that, nothing is observed and the step is
planned with motion-only uncertainty (the viewpoint planner never relies on an observation).

Visible means, for the predicted state ``X`` with predicted covariance ``Sigma`` (e2 of Fig. 9):

* the pan that centres the landmark (or the pair) is clipped to ``+-pan_limit``;
* the landmark is in front of the camera (``c_y > 0``, Eq. 12) and both image columns of
  Eq. (11) lie inside both images *together with their whole 3-sigma projected uncertainty*:
  ``|x_l| + 3 sigma_xl <= W/2 - 1/2`` and likewise for ``x_r``, where ``sigma_xl^2`` and
  ``sigma_xr^2`` are the diagonal of Eq. (14), ``Sigma_I = dJ/dX Sigma dJ/dX^T``;
* beyond the paper, the line of sight from the pan axis to the landmark crosses no obstacle:
  the one rule the detector applies too,
  :meth:`viewplan_ros.core.visibility.Occluders.sight_blocked` (a landmark lies *on* an
  obstacle's face, so the sight line stops :data:`~viewplan_ros.core.visibility.SIGHT_STOP_SHORT`
  short of it: the face it lies on does not hide it, but an obstacle seen from behind does), so
  that the planner never aims at a landmark the detector takes for hidden;
* beyond the paper, that holds from the whole k-sigma position ellipse (the ends of its
  principal axes), not only from the mean, when any landmark passes that test: a landmark
  seen along the face it lies on is hidden from half of the ellipse
  (see :meth:`LandmarkPlanner.select`).

"Nearest pair" is the pair with the smallest sum of distances from the viewpoint; ties keep the
nearer first landmark. Only the ``max_candidates`` nearest landmarks are considered (a k-d tree
query), so the cost does not grow with the size of the map.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from viewplan_ros.core.angles import wrap_angles
from viewplan_ros.core.corners import CORNER_MARGIN_DEG, cameras, corner_faces, corner_unreliable
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray
from viewplan_ros.core.visibility import SIGHT_STOP_SHORT, Occluders

# [m] the sight line stops this short of the landmark (the shared rule's margin, kept under its
# old name)
OCCLUSION_EPS = SIGHT_STOP_SHORT

# maps of up to this many landmarks find the nearest ones without the tree (see
# LandmarkPlanner._nearest)
NEAREST_BRUTE = 512

# pairs tested for visibility before the others (LandmarkPlanner._choose_at): the choice is the
# first visible pair in order either way
PAIRS_FIRST = 12
# the reasons of a choice visible with its whole k-sigma area (section 3.3's rule)
VISIBLE_PAIR = 'nearest visible pair'
VISIBLE_SINGLE = 'nearest visible landmark'
WHOLLY_VISIBLE = (VISIBLE_PAIR, VISIBLE_SINGLE)


@dataclass(frozen=True)
class LandmarkChoice:
    """Landmarks to observe from a viewpoint and the pan that centres them.

    ``pan`` is the absolute viewing direction relative to the body (the state's ``phi``) [rad];
    ``ids`` and ``positions`` (n, 2) are empty when nothing is visible (then ``pan`` is None and
    the head keeps its direction).
    """

    ids: tuple[int, ...]
    positions: FloatArray
    pan: float | None
    reason: str


def image_columns_and_sigma(
    x: FloatArray,
    cov: FloatArray,
    landmarks: FloatArray,
    pans: FloatArray,
    rig: StereoRig,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Vectorised Eq. (11)-(14) for n landmarks, each seen with its own pan ``phi``.

    Returns ``(c_y, x_l, x_r, sigma_xl, sigma_xr)``: depth [m], image columns [px] and the
    standard deviations [px] of Eq. (14)'s ``Sigma_I`` diagonal, for the state ``x`` with the
    pan replaced by ``pans`` and covariance ``cov`` (4x4). Equal to
    :func:`viewplan_ros.core.stereo.project` and
    :func:`viewplan_ros.core.stereo.projection_covariance` (checked in the tests), but for many
    landmarks in one call.
    """
    lm = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    rho = x[2] + np.asarray(pans, dtype=float) - 0.5 * np.pi  # Eq. (9)
    c, s = np.cos(rho), np.sin(rho)
    rx = lm[:, 0] - x[0]
    ry = lm[:, 1] - x[1]
    cx = c * rx + s * ry  # Eq. (12): O = R^T[rho] (L - X)
    cy = c * ry - s * rx
    a, f = rig.half_baseline, rig.focal_length
    safe_cy = np.where(np.abs(cy) > 1e-9, cy, 1e-9)
    n = len(lm)
    shift = np.empty((2, n, 1))  # the cameras' x: O_x + a, O_x - a
    np.add(cx, a, out=shift[0, :, 0])
    np.subtract(cx, a, out=shift[1, :, 0])
    xl = f * shift[0, :, 0] / safe_cy  # Eq. (11)
    xr = f * shift[1, :, 0] / safe_cy
    # dO/dX: dO/dp = -R^T, dO/dtheta = dO/dphi = R'^T (L - p)
    neg_c = -c
    dcx = np.empty((n, 4))
    dcx[:, 0], dcx[:, 1] = neg_c, -s
    dcx[:, 2] = dcx[:, 3] = cy  # -s rx + c ry
    dcy = np.empty((n, 4))
    dcy[:, 0], dcy[:, 1] = s, neg_c
    dcy[:, 2] = dcy[:, 3] = -cx  # -c rx - s ry
    k = f / safe_cy**2
    # dI/dO dO/dX, the rows of x_l and x_r (2, n, 4)
    j = k[:, None] * (safe_cy[:, None] * dcx - shift * dcy)
    var = np.einsum('kni,kni->kn', j @ np.asarray(cov, dtype=float), j)  # Eq. (14), diagonal
    sig = np.sqrt(np.maximum(var, 0.0))
    return cy, xl, xr, sig[0], sig[1]


class LandmarkPlanner:
    """Section 3.3 for one scenario: nearest visible pair, else nearest visible landmark."""

    def __init__(
        self,
        scenario: Scenario,
        max_candidates: int = 12,
        k_sigma: float = 3.0,
        corner_margin_deg: float = CORNER_MARGIN_DEG,
    ) -> None:
        self.rig = scenario.camera.rig
        self.half_width_px = 0.5 * scenario.camera.image_width - 0.5
        self.pan_limit = float(scenario.camera.pan_limit)
        self.k_sigma = float(k_sigma)
        self.ids = np.array([lm.id for lm in scenario.landmarks], dtype=int)
        self.xy = np.array([[lm.x, lm.y] for lm in scenario.landmarks], dtype=float).reshape(-1, 2)
        self.max_candidates = int(max_candidates)
        self._kd = cKDTree(self.xy) if len(self.xy) else None
        self._lx, self._ly = self.xy[:, 0].copy(), self.xy[:, 1].copy()
        # beyond the paper: a corner the two cameras would see differently is not chosen, by the
        # detector's own rule (viewplan_ros.core.corners), so the planner never aims at a landmark
        # the detector will not report
        self.corner_margin_deg = float(corner_margin_deg)
        self._corner_faces = corner_faces(
            {int(i): xy for i, xy in zip(self.ids, self.xy.tolist(), strict=True)},
            scenario.obstacles,
        )
        # the line-of-sight rule the detector applies too (viewplan_ros.core.visibility)
        self._occluders = Occluders(scenario.obstacles)
        self._pair_cache: dict[int, tuple[NDArray[np.int_], NDArray[np.int_]]] = {}

    # --- geometry ---------------------------------------------------------------------------

    def occluded(self, p: FloatArray, landmarks: FloatArray) -> NDArray[np.bool_]:
        """Which of the (n, 2) landmarks an obstacle hides from the point ``p`` (the pan axis)."""
        hidden = self.occluded_from(np.asarray(p[:2], dtype=float)[None], landmarks)
        row: NDArray[np.bool_] = hidden[0]
        return row

    def occluded_from(self, origins: FloatArray, landmarks: FloatArray) -> NDArray[np.bool_]:
        """(m, n): which of the (n, 2) landmarks an obstacle hides from each of the (m, 2)
        ``origins`` (:meth:`viewplan_ros.core.visibility.Occluders.sight_blocked_from`)."""
        return self._occluders.sight_blocked_from(origins, landmarks)

    def _ellipse_points(self, x: FloatArray, cov: FloatArray) -> list[FloatArray]:
        """The ends of the principal axes of the k-sigma position ellipse of ``(x, cov)``
        (none when the ellipse is smaller than 1 mm)."""
        a, b, c = float(cov[0][0]), float(cov[0][1]), float(cov[1][1])
        mid, rad = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
        big = self.k_sigma * math.sqrt(max(mid + rad, 0.0))
        if not big > 1e-3:
            return []
        small = self.k_sigma * math.sqrt(max(mid - rad, 0.0))
        ang = 0.5 * math.atan2(2.0 * b, a - c)  # direction of the major axis
        u = np.array([math.cos(ang), math.sin(ang)])
        v = np.array([-u[1], u[0]])
        p = np.asarray(x[:2], dtype=float)
        return [p + big * u, p - big * u, p + small * v, p - small * v]

    def unreliable_corners(self, x: FloatArray, idx: NDArray[np.int_]) -> NDArray[np.bool_]:
        """Which landmarks ``self.xy[idx]`` are corners the cameras would see differently, with
        the head turned to centre each one
        (:func:`viewplan_ros.core.corners.corner_unreliable`)."""
        out = np.zeros(len(idx), dtype=bool)
        for j, i in enumerate(np.asarray(idx).tolist()):
            faces = self._corner_faces.get(int(self.ids[i]))
            if faces:
                p = self.xy[i]
                view = math.atan2(p[1] - x[1], p[0] - x[0])
                cams = cameras((float(x[0]), float(x[1])), view, self.rig.half_baseline)
                out[j] = corner_unreliable(cams, p, faces, self.corner_margin_deg)
        return out

    def visible(
        self, x: FloatArray, cov: FloatArray, landmarks: FloatArray, pans: FloatArray
    ) -> NDArray[np.bool_]:
        """In front, inside both images with the whole k-sigma interval (Eq. 14); no occlusion
        test (see :meth:`occluded`)."""
        cy, xl, xr, sl, sr = image_columns_and_sigma(x, cov, landmarks, pans, self.rig)
        k, w = self.k_sigma, self.half_width_px
        return (cy > 0.0) & (np.abs(xl) + k * sl <= w) & (np.abs(xr) + k * sr <= w)

    # --- selection --------------------------------------------------------------------------

    def select(
        self, x: FloatArray, cov: FloatArray, avoid: frozenset[int] = frozenset()
    ) -> LandmarkChoice:
        """Landmarks for an observation from the predicted state ``x`` (4,) with ``cov`` (4x4).

        Beyond the paper, a landmark must be in sight from the whole k-sigma position ellipse,
        not only from its mean: a landmark seen at a grazing angle along the face it lies on is
        hidden from half of the ellipse, and a robot that stops to observe it, picked from the
        mean, would see nothing, cycle after cycle (lab_13m at the corridor's exit). The choice
        from the mean is checked from the ends of the ellipse's principal axes; if one hides a
        chosen landmark, the choice is made again among the landmarks in sight from all of
        them (and from the mean alone only if there are none).

        ``avoid``: landmark ids not to choose (those that earlier stops looked at in vain, see
        :meth:`viewplan_ros.planning.viewpoint.ViewpointPlanner.plan`).

        Beyond the paper: when none of the ``max_candidates`` nearest is visible with its whole
        k-sigma area (or all of them were tried), every landmark of the map is considered. The
        nearest are most often behind the robot or beside it, and the landmarks ahead are the
        ones in view (measured: gap_field, rendered perception, run 6 of seed 0 stood between
        two crates choosing the crate corners 0.7 m away in turn, whose 3-sigma windows leave
        the image and which the detector never associated, until it was declared stuck; the
        wall landmark 3.1 m ahead, 13th nearest, was in view)."""
        if self._kd is None:
            return LandmarkChoice((), np.zeros((0, 2)), None, 'no landmarks in the map')
        k = min(self.max_candidates, len(self.xy))
        choice = self._select_among(x, cov, k, avoid)
        if k < len(self.xy) and choice.reason not in WHOLLY_VISIBLE:
            wider = self._select_among(x, cov, len(self.xy), avoid)
            if wider.reason in WHOLLY_VISIBLE:
                return dataclasses.replace(wider, reason=f'{wider.reason} (beyond the nearest)')
        return choice

    def _select_among(
        self, x: FloatArray, cov: FloatArray, k: int, avoid: frozenset[int]
    ) -> LandmarkChoice:
        """:meth:`select` among the ``k`` nearest landmarks."""
        empty = np.zeros((0, 2))
        assert self._kd is not None
        dist, idx = self._nearest(np.asarray(x[:2], dtype=float), k)
        if avoid:
            keep = ~np.isin(self.ids[idx], np.fromiter(avoid, dtype=int))
            idx, dist = idx[keep], dist[keep]
            if not len(idx):
                return LandmarkChoice((), empty, None, 'every nearby landmark was tried in vain')
        reliable = ~self.unreliable_corners(x, idx)
        ends = self._ellipse_points(x, cov)
        # the sight lines from the mean and from the ellipse's ends, in one query
        hidden = self.occluded_from(
            np.array([np.asarray(x[:2], dtype=float), *ends]), self.xy[idx]
        )
        clear = ~hidden[0] & reliable
        choice, local = self._choose_at(x, cov, idx[clear], dist[clear])
        if not ends or not choice.ids:
            return choice
        from_ends = hidden[1:, clear]  # (ends, clear candidates)
        if not from_ends[:, local].any():
            return choice
        robust = clear.copy()
        robust[clear] = ~from_ends.any(axis=0)
        if not robust.any():
            return choice
        return self._choose(x, cov, idx[robust], dist[robust])

    def _nearest(self, p: FloatArray, k: int) -> tuple[FloatArray, NDArray[np.int_]]:
        """The ``k`` landmarks nearest to ``p``: distances and indices, nearest first, exactly as
        the tree's query returns them. On maps of up to :data:`NEAREST_BRUTE` landmarks from all
        the squared distances, summed as the tree sums them (7 us against the query's 16 us on
        corridor_8m and lab_13m); the order of equal distances is the tree's own, so where the
        first ``k + 1`` hold a tie the tree answers."""
        assert self._kd is not None
        if len(self.xy) <= NEAREST_BRUTE:
            dx, dy = self._lx - p[0], self._ly - p[1]
            d2 = dx * dx + dy * dy
            order = np.argsort(d2, kind='stable')
            first = d2[order[: k + 1]]
            if not (first[1:] == first[:-1]).any():
                idx = order[:k]
                return np.sqrt(d2[idx]), idx
        tree_dist, tree_idx = self._kd.query(p, k=k)
        return np.atleast_1d(tree_dist), np.atleast_1d(tree_idx)

    def _choose(
        self, x: FloatArray, cov: FloatArray, idx: NDArray[np.int_], dist: FloatArray
    ) -> LandmarkChoice:
        """Nearest visible pair, else single, among the candidates ``idx`` (sorted by ``dist``)."""
        return self._choose_at(x, cov, idx, dist)[0]

    def _pairs(self, n: int) -> tuple[NDArray[np.int_], NDArray[np.int_]]:
        """``np.triu_indices(n, 1)``, kept per ``n``."""
        pairs = self._pair_cache.get(n)
        if pairs is None:
            pairs = self._pair_cache[n] = np.triu_indices(n, 1)
        return pairs

    def _choose_at(
        self, x: FloatArray, cov: FloatArray, idx: NDArray[np.int_], dist: FloatArray
    ) -> tuple[LandmarkChoice, list[int]]:
        """:meth:`_choose` and the positions in ``idx`` of the chosen landmarks."""
        empty = np.zeros((0, 2))
        if not len(idx):
            return LandmarkChoice((), empty, None, 'every nearby landmark is occluded'), []
        pts = self.xy[idx]
        bearing = np.arctan2(pts[:, 1] - x[1], pts[:, 0] - x[0])  # world bearing of each
        rel = wrap_angles(bearing - x[2])  # relative to the body
        # pairs, nearest (smallest distance sum) first
        n = len(idx)
        lim = self.pan_limit
        if n >= 2:
            ii, jj = self._pairs(n)
            order = np.lexsort((dist[ii], dist[ii] + dist[jj]))
            ii, jj = ii[order], jj[order]
            centre = rel[ii] + 0.5 * wrap_angles(rel[jj] - rel[ii])  # mean of the bearings
            pan = np.minimum(np.maximum(centre, -lim), lim)
            # the nearest pairs first (most often one of them is visible), then the rest
            first = min(PAIRS_FIRST, len(ii))
            for lo, hi in ((0, first), (first, len(ii))):
                if lo >= hi:
                    break
                both = np.concatenate([ii[lo:hi], jj[lo:hi]])
                vis = self.visible(x, cov, pts[both], np.concatenate([pan[lo:hi], pan[lo:hi]]))
                ok = vis[: hi - lo] & vis[hi - lo :]
                if ok.any():
                    m = lo + int(ok.argmax())
                    a, b = int(ii[m]), int(jj[m])
                    return LandmarkChoice(
                        (int(self.ids[idx[a]]), int(self.ids[idx[b]])),
                        pts[[a, b]],
                        float(pan[m]),
                        VISIBLE_PAIR,
                    ), [a, b]
        pan1 = np.minimum(np.maximum(rel, -lim), lim)
        vis1 = self.visible(x, cov, pts, pan1)
        if vis1.any():
            m = int(np.argmax(vis1))  # idx is sorted by distance
            return LandmarkChoice(
                (int(self.ids[idx[m]]),), pts[[m]], float(pan1[m]), VISIBLE_SINGLE
            ), [m]
        # beyond the paper: nothing is visible with its whole k-sigma area; look at the nearest
        # landmark whose predicted columns are in both images (the detector may still find it,
        # and standing still without any observation could never shrink the uncertainty)
        part = self._in_image(x, pts, pan1)
        if part.any():
            m = int(np.argmax(part))
            return LandmarkChoice(
                (int(self.ids[idx[m]]),),
                pts[[m]],
                float(pan1[m]),
                'nearest partly visible landmark',
            ), [m]
        return LandmarkChoice((), empty, None, 'no landmark visible with its 3-sigma area'), []

    def _in_image(
        self, x: FloatArray, landmarks: FloatArray, pans: FloatArray
    ) -> NDArray[np.bool_]:
        cy, xl, xr, _, _ = image_columns_and_sigma(x, np.zeros((4, 4)), landmarks, pans, self.rig)
        w = self.half_width_px
        return (cy > 0.0) & (np.abs(xl) <= w) & (np.abs(xr) <= w)

    def positions_of(self, ids: Sequence[int]) -> FloatArray:
        """Map positions (n, 2) of the landmarks with these ids."""
        lookup = {int(i): k for k, i in enumerate(self.ids)}
        return self.xy[[lookup[int(i)] for i in ids]].reshape(-1, 2)


def centre_pan(x: FloatArray, positions: FloatArray, pan_limit: float) -> float | None:
    """Pan (relative to the body) that centres these landmarks as seen from ``x``, clipped."""
    pts = np.asarray(positions, dtype=float).reshape(-1, 2)
    if not len(pts):
        return None
    rel = wrap_angles(np.arctan2(pts[:, 1] - x[1], pts[:, 0] - x[0]) - x[2])
    centre = (
        float(rel[0] + 0.5 * float(wrap_angles(np.asarray(rel[-1] - rel[0]))))
        if len(rel) > 1
        else float(rel[0])
    )
    return float(min(max(centre, -pan_limit), pan_limit))


__all__ = [
    'LandmarkChoice',
    'LandmarkPlanner',
    'OCCLUSION_EPS',
    'centre_pan',
    'image_columns_and_sigma',
]
