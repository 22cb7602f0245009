"""Where to look and what is there: search regions (Eq. 13, 14) and vertical segments (section 4).

Image convention (the renderer follows it too): the principal point ``(cx, cy)`` is
``(width/2, height/2)`` unless the camera info says otherwise, pixel *centres* sit at integer
coordinates, the column of a point is ``u = cx + x_l`` with ``x_l`` Eq. (11)'s horizontal offset
(positive to the right), and a point at height ``z`` [m] and depth ``c_y`` [m] is on row
``v = cy - f (z - h) / c_y`` for a camera ``h`` [m] above the floor. The camera has no roll or
tilt, so a vertical edge of the world is a vertical line of the image: the segments extracted
here are near-vertical chains of horizontal-gradient maxima.

This module imports no rclpy and no message types.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core import stereo
from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray

# Sobel's 3x3 x-kernel answers 4 * (step height) to an ideal step edge; dividing by this makes the
# gradient read in grey levels of contrast, so ``edge_threshold`` means what it says.
_SOBEL_GAIN = 4.0
# edge points farther than this from a chain's first line fit are left out of the second [px]
_REFIT_PX = 0.75


@dataclass(frozen=True)
class ImageGeometry:
    """Principal points of the rectified pair and the camera height above the floor."""

    cx_left: float
    cx_right: float
    cy: float
    width: int
    height: int
    camera_height: float

    @classmethod
    def centred(cls, width: int, height: int, camera_height: float) -> ImageGeometry:
        """The default convention: principal point at ``(width/2, height/2)`` in both images."""
        return cls(0.5 * width, 0.5 * width, 0.5 * height, width, height, camera_height)


@dataclass(frozen=True)
class SearchRegion:
    """The predicted 3-sigma window of one landmark in both images (Eq. 13, 14).

    ``image`` is the predicted ``I = [x_l, x_r]`` [px], ``cov`` its covariance ``Sigma_I`` [px^2]
    (pose uncertainty through Eq. 14 plus the pixel noise of Eq. 6), columns ``u_*`` and rows
    ``v_*`` are integer pixel bounds (inclusive, clipped to the image), ``depth`` the predicted
    ``c_y`` [m] and ``depth_range`` its k-sigma interval (:func:`disparity_interval`; the
    detector's disparity search range too); ``inside`` says whether the whole interval lies in
    both images (the paper's visibility, section 3.3).
    """

    landmark_id: int
    image: FloatArray
    cov: FloatArray
    u_left: tuple[int, int]
    u_right: tuple[int, int]
    rows: tuple[int, int]
    depth: float
    depth_range: tuple[float, float]
    inside: bool = True

    def contains(self, xl: float, xr: float, geometry: ImageGeometry, k: float = 3.0) -> bool:
        """Whether ``(x_l, x_r)`` lies inside the ``k``-sigma interval of each image."""
        sl, sr = np.sqrt(np.diag(self.cov))
        return bool(abs(xl - self.image[0]) <= k * sl and abs(xr - self.image[1]) <= k * sr)


@dataclass(frozen=True)
class Segment:
    """A near-vertical line segment in one image.

    ``u`` is the sub-pixel column at row ``v_mid`` [px]; ``slope`` is ``du/dv`` so the column at
    row ``v`` is ``u + slope (v - v_mid)``; ``top`` < ``bottom`` are rows [px]; ``orientation`` is
    the angle from the image vertical [rad]; ``polarity`` is +1 for dark-to-bright left to right,
    -1 for bright-to-dark; ``strength`` the mean gradient magnitude [grey levels];
    ``grey_left``/``grey_right`` the mean grey level two pixels left/right of the edge.
    """

    u: float
    v_mid: float
    slope: float
    top: float
    bottom: float
    polarity: int
    strength: float
    grey_left: float = float('nan')
    grey_right: float = float('nan')

    @property
    def length(self) -> float:
        """Length along the image column [px] (rows covered)."""
        return self.bottom - self.top + 1.0

    @property
    def orientation(self) -> float:
        """Angle from the image vertical [rad], positive when the top leans left."""
        return float(np.arctan(self.slope))

    def column_at(self, v: float) -> float:
        """Sub-pixel column of the segment's line at row ``v`` [px]."""
        return self.u + self.slope * (v - self.v_mid)


# --- depth and rows -------------------------------------------------------------------------


# The nearest a landmark's depth interval reaches [m] (its rows are then the whole image).
MIN_DEPTH = 0.05


def disparity_interval(
    disparity: FloatArray | float, sd: FloatArray | float, k: float
) -> tuple[FloatArray, FloatArray]:
    """The k-sigma interval of a predicted disparity ``D`` with standard deviation ``sd``, taken
    in depth: the pose's Gaussian maps to a depth ``c_y = 2 a f / D`` (Eq. 5) that is close to
    Gaussian, with sigma ``c_y sd / D``, and its interval ``c_y (1 -+ r)``, ``r = k sd / D``, to
    the disparities ``D / (1 + r)`` .. ``D / (1 - r)`` (unbounded once ``r >= 1``: the near end
    reaches the camera). The interval ``D -+ k sd`` of the linearised disparity is too short on
    the near side: measured, doorway_turn rendered run 373 (seed 0) after a turn predicted
    landmark 2 at 69.3 px, sd 3.2 px, searched 59.6-78.9 px and missed its edge at 80.0 px, and
    every later stop found nothing (stuck); 60.8-80.5 px finds it and the run reaches the goal."""
    d = np.asarray(disparity, dtype=float)
    r = k * np.asarray(sd, dtype=float) / np.maximum(d, 1e-9)
    with np.errstate(divide='ignore'):
        hi = np.where(r < 1.0, d / np.maximum(1.0 - r, 1e-12), np.inf)
    return d / (1.0 + r), hi


def row_of(z: float, depth: float, geometry: ImageGeometry, focal_length: float) -> float:
    """Image row of height ``z`` [m] at depth ``c_y`` [m]: ``v = cy - f (z - h) / c_y``."""
    return geometry.cy - focal_length * (z - geometry.camera_height) / depth


def search_region(
    x: FloatArray,
    cov: FloatArray,
    landmark_xy: FloatArray,
    z_range: tuple[float, float],
    landmark_id: int,
    rig: StereoRig,
    geometry: ImageGeometry,
    sigma_pixel: float,
    k: float = 3.0,
    row_margin: int = 0,
    min_depth: float = 0.2,
    inside_only: bool = False,
) -> SearchRegion | None:
    """The ``k``-sigma search window of one landmark, or None if it cannot be in both images.

    Eq. (13) gives the predicted columns, Eq. (14) their covariance from the pose covariance
    ``cov`` (4x4, ``[x, y, theta, phi]``); the pixel noise of Eq. (6) is added because the
    measured column scatters around the true one by that much. The rows span ``z_min..z_max``
    projected over the ``k``-sigma depth interval (:func:`disparity_interval`), widened by
    ``row_margin``.
    With ``inside_only`` a landmark whose ``k``-sigma column interval leaves either image gets no
    region: the paper's visibility rule (section 3.3).
    """
    return search_regions(
        x,
        cov,
        np.asarray(landmark_xy, dtype=float).reshape(1, 2),
        np.asarray(z_range, dtype=float).reshape(1, 2),
        [landmark_id],
        rig,
        geometry,
        sigma_pixel,
        k,
        row_margin,
        min_depth,
        inside_only,
    )[0]


def heading_state(x: FloatArray, cov: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``[x, y, rho]`` with ``rho = theta + phi - pi/2`` (Eq. 9) and its 3x3 covariance: the
    state as the image sees it (the columns of Eq. 13 depend on theta and phi only through
    their sum)."""
    t = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 1.0]])
    return np.array([x[0], x[1], stereo.camera_angle(x)]), t @ cov @ t.T


def project_many(
    q: FloatArray, landmarks_xy: FloatArray, rig: StereoRig, min_depth: float = 0.2
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eq. (11)-(13) and the Jacobian of Eq. (14) for ``n`` landmarks: ``(image, jac, depth)``
    with ``image`` ``(n, 2)`` the columns ``[x_l, x_r]`` [px], ``jac`` ``(n, 2, 3)`` their
    derivatives by ``q = [x, y, rho]`` (:func:`heading_state`) and ``depth`` ``(n,)`` the
    ``c_y`` [m]. ``q`` is one state ``(3,)`` or one per landmark ``(n, 3)``. A landmark not
    more than ``min_depth`` in front gets the image and Jacobian of depth 1 m (its depth tells
    it apart). With ``O = R^T[rho] (L - p)`` (Eq. 12)::

        dO/dp = -R^T[rho],   dO/drho = [c_y, -c_x],   dI/dO = f / c_y^2 [[c_y, -(c_x + a)], ...]
    """
    qs = np.asarray(q, dtype=float).reshape(-1, 3)
    c, s_ = np.cos(qs[:, 2]), np.sin(qs[:, 2])
    lm = np.asarray(landmarks_xy, dtype=float).reshape(-1, 2)
    dx, dy = lm[:, 0] - qs[:, 0], lm[:, 1] - qs[:, 1]
    ox = c * dx + s_ * dy  # Eq. (12)
    oy = -s_ * dx + c * dy
    a, f = rig.half_baseline, rig.focal_length
    inv_y = 1.0 / np.where(oy > min_depth, oy, 1.0)
    hl, hr = f * (ox + a) * inv_y, f * (ox - a) * inv_y  # Eq. (11), (13)
    jac = np.empty((len(ox), 2, 3))
    jac[:, 0, 0] = (-f * c - hl * s_) * inv_y
    jac[:, 0, 1] = (-f * s_ + hl * c) * inv_y
    jac[:, 0, 2] = (f * oy + hl * ox) * inv_y
    jac[:, 1, 0] = (-f * c - hr * s_) * inv_y
    jac[:, 1, 1] = (-f * s_ + hr * c) * inv_y
    jac[:, 1, 2] = (f * oy + hr * ox) * inv_y
    return np.stack([hl, hr], axis=1), jac, oy


def iterated_gate_d2(
    x: FloatArray,
    cov: FloatArray,
    landmarks_xy: FloatArray,
    measured: FloatArray,
    rig: StereoRig,
    sigma_pixel: float,
    iterations: int = 3,
) -> FloatArray:
    """The chi-square distance of measured columns ``measured`` ``(n, 2)`` [px] from landmarks
    ``landmarks_xy`` ``(n, 2)`` under the prior ``(x, cov)``, at the *final* linearisation of
    an iterated update (Gauss-Newton on the prior plus pixel cost, as the localizer's
    ``ekf.update`` iterates): ``v^T S^-1 v`` with ``v = z - J(X_i) - H_i (x - X_i)`` and
    ``S = H_i cov H_i^T + sigma_pixel^2 I`` at the last iterate ``X_i``, which at the fixed
    point is the cost of the best pose. With ``iterations = 0`` it is the Mahalanobis distance
    at the prior (Eq. 13, 14). Why iterate: a landmark 1 m away whose depth the prior knows to
    40 % moves its columns far from linearly across the prior (doorway_turn, rendered
    perception, run 474: the true edge inside both windows, 127 px of disparity against 82 px
    predicted, refused at the prior's linearisation, and the robot stood there until declared
    stuck). An iterate that puts the landmark less than ``MIN_DEPTH`` in front keeps the one
    before it. The iteration runs on :func:`heading_state`'s ``q``, and stops early once an
    iteration changes no distance by more than 0.1 %."""
    q0, cq = heading_state(np.asarray(x, dtype=float), np.asarray(cov, dtype=float))
    z = np.asarray(measured, dtype=float).reshape(-1, 2)
    n = len(z)
    r2 = sigma_pixel**2
    q = np.broadcast_to(q0, (n, 3)).copy()
    d2 = np.full(n, np.inf)
    for it in range(iterations + 1):
        image, h, depth = project_many(q, landmarks_xy, rig, MIN_DEPTH)
        ahead = depth > MIN_DEPTH
        dq = q0 - q
        vl = z[:, 0] - image[:, 0] - (h[:, 0] * dq).sum(axis=1)
        vr = z[:, 1] - image[:, 1] - (h[:, 1] * dq).sum(axis=1)
        hc = h @ cq  # (n, 2, 3)
        s00 = (hc[:, 0] * h[:, 0]).sum(axis=1) + r2
        s01 = (hc[:, 0] * h[:, 1]).sum(axis=1)
        s11 = (hc[:, 1] * h[:, 1]).sum(axis=1) + r2
        det = s00 * s11 - s01 * s01
        wl = (s11 * vl - s01 * vr) / det  # S^-1 v
        wr = (s00 * vr - s01 * vl) / det
        new = np.where(ahead, vl * wl + vr * wr, d2)
        # converged: the linearisation no longer moves the distance (the linear case at once)
        done = it == iterations or (
            it > 0 and bool(np.all(np.abs(new - d2) <= 1e-3 * (1.0 + new)))
        )
        d2 = new
        if done:
            break
        step = q0 + hc[:, 0] * wl[:, None] + hc[:, 1] * wr[:, None]  # q0 + C H^T S^-1 v
        q = np.where(ahead[:, None], step, q)
    return d2


def search_regions(
    x: FloatArray,
    cov: FloatArray,
    landmarks_xy: FloatArray,
    z_ranges: FloatArray,
    landmark_ids: list[int],
    rig: StereoRig,
    geometry: ImageGeometry,
    sigma_pixel: float,
    k: float = 3.0,
    row_margin: int = 0,
    min_depth: float = 0.2,
    inside_only: bool = False,
) -> list[SearchRegion | None]:
    """:func:`search_region` for ``n`` landmarks at once (``(n, 2)`` positions and z ranges).

    Eq. (12)-(14) vectorised: :func:`project_many` on :func:`heading_state`'s ``q``, the
    Jacobian of :func:`stereo.projection_jacobian` with theta and phi taken together."""
    q, cq = heading_state(np.asarray(x, dtype=float), np.asarray(cov, dtype=float))
    image, jac, oy = project_many(q, landmarks_xy, rig, min_depth)
    n = len(oy)
    ok = oy > min_depth
    a, f = rig.half_baseline, rig.focal_length
    cov_i = jac @ cq @ jac.transpose(0, 2, 1)  # Eq. (14)
    cov_i[:, 0, 0] += sigma_pixel**2  # Eq. (6)
    cov_i[:, 1, 1] += sigma_pixel**2
    w, h = geometry.width, geometry.height
    two_af = 2.0 * a * f
    # Everything below per landmark at once; SearchRegion objects only for the ones kept.
    sl = np.sqrt(np.maximum(cov_i[:, 0, 0], 0.0))
    sr = np.sqrt(np.maximum(cov_i[:, 1, 1], 0.0))
    xl, xr = image[:, 0], image[:, 1]
    ul_lo, ul_hi = geometry.cx_left + xl - k * sl, geometry.cx_left + xl + k * sl
    ur_lo, ur_hi = geometry.cx_right + xr - k * sr, geometry.cx_right + xr + k * sr
    # section 3.3: visible only if the whole uncertainty area is in the image
    inside = (np.minimum(ul_lo, ur_lo) >= -0.5) & (np.maximum(ul_hi, ur_hi) <= w - 0.5)
    with np.errstate(invalid='ignore'):
        ul0 = np.maximum(0, np.floor(ul_lo))
        ul1 = np.minimum(w - 1, np.ceil(ul_hi))
        ur0 = np.maximum(0, np.floor(ur_lo))
        ur1 = np.minimum(w - 1, np.ceil(ur_hi))
    keep = ok & (ul0 <= ul1) & (ur0 <= ur1)
    if inside_only:
        keep &= inside
    # Depth interval from the disparity D = x_l - x_r (Eq. 5: c_y = 2 a f / D).
    disparity = xl - xr
    sd = np.sqrt(np.maximum(cov_i[:, 0, 0] + cov_i[:, 1, 1] - 2.0 * cov_i[:, 0, 1], 0.0))
    d_lo, d_hi = disparity_interval(disparity, sd, k)
    d_lo = np.maximum(d_lo, two_af / 1e3)  # at most 1 km away
    d_hi = np.minimum(d_hi, two_af / MIN_DEPTH)
    with np.errstate(divide='ignore', invalid='ignore'):
        near, far = two_af / d_hi, two_af / d_lo
        # rows of z_min, z_max at both ends of the depth interval (row_of, vectorised)
        z = np.asarray(z_ranges, dtype=float).reshape(n, 2)
        hgt = z - geometry.camera_height
        vs = np.concatenate(
            [geometry.cy - f * hgt / near[:, None], geometry.cy - f * hgt / far[:, None]], axis=1
        )
        r0 = np.maximum(0, np.floor(vs.min(axis=1)) - row_margin)
        r1 = np.minimum(h - 1, np.ceil(vs.max(axis=1)) + row_margin)
    keep &= r0 < r1
    out: list[SearchRegion | None] = [None] * n
    for i in np.flatnonzero(keep).tolist():
        out[i] = SearchRegion(
            landmark_id=int(landmark_ids[i]),
            image=image[i].copy(),
            cov=cov_i[i].copy(),
            u_left=(int(ul0[i]), int(ul1[i])),
            u_right=(int(ur0[i]), int(ur1[i])),
            rows=(int(r0[i]), int(r1[i])),
            depth=float(oy[i]),
            depth_range=(float(near[i]), float(far[i])),
            inside=bool(inside[i]),
        )
    return out


# --- the horizontal differential operator -----------------------------------------------------


def horizontal_gradient(image: NDArray[np.uint8]) -> NDArray[np.float32]:
    """``dI/du`` by the 3x3 Sobel operator, in grey levels of step contrast (float32)."""
    g = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    return g * np.float32(1.0 / _SOBEL_GAIN)


# --- segment extraction --------------------------------------------------------------------


@dataclass(frozen=True)
class ExtractionParams:
    """Thresholds of :func:`extract_segments`.

    ``edge_threshold``: smallest gradient magnitude of an edge point [grey levels];
    ``min_length``: shortest segment kept [px]; ``max_gap``: rows a segment may miss and still be
    one segment [px]; ``max_column_jump``: largest column change between consecutive rows [px];
    ``max_vertical_ratio``: largest ``|dI/dv| / |dI/du|`` of an edge point; ``max_slope``: largest
    ``|du/dv|`` of a segment (the camera has no roll: a vertical edge is a vertical line);
    ``row_step``: examine every ``row_step``-th row only (the derivatives are still computed at
    full resolution); 2 halves the work, and a segment's ends are then known to +-2 rows.
    """

    edge_threshold: float = 20.0
    min_length: int = 12
    max_gap: int = 8
    max_column_jump: float = 1.0
    max_vertical_ratio: float = 0.5
    max_slope: float = 0.1
    row_step: int = 2


def extract_segments(
    image: NDArray[np.uint8],
    columns: tuple[int, int],
    rows: tuple[int, int],
    params: ExtractionParams,
) -> list[Segment]:
    """Vertical segments inside ``columns`` x ``rows`` (inclusive bounds) of a mono8 image.

    1. The horizontal differential operator (3x3 Sobel in x, in grey levels of step contrast)
       over the window plus one pixel of context.
    2. Edge points: per row, local maxima of ``|dI/du|`` along the row (not smaller than either
       neighbour) of at least ``edge_threshold``. Points whose vertical derivative (3x3 Sobel in
       y) exceeds ``max_vertical_ratio`` times the horizontal one are dropped: they belong to
       slanted edges (the floor line, the wall tops), which would otherwise join a vertical edge
       where they meet it.
    3. Chains: 8-connected components of the edge points (a vertical edge gives one maximum per
       row; in the next row it is at most one column away), split by polarity. Chains shorter
       than half of ``min_length`` rows are dropped.
    4. Each remaining chain becomes a line ``u = u_mid + slope (v - v_mid)`` by least squares over
       its points, each at the sub-pixel column of the parabola through the maximum and its two
       neighbours; collinear chains of the same polarity separated by at most ``max_gap`` rows
       are merged; chains shorter than ``min_length`` rows or steeper than ``max_slope`` are
       dropped.

    The per-pixel work (the x derivative, the threshold, the labelling) runs in OpenCV on
    8/16-bit images; everything else -- the maxima test, the y derivative, the slant test, the
    line fits -- only at the few percent of pixels above the threshold, in numpy.
    """
    h, w = image.shape
    u0, u1 = max(columns[0], 0), min(columns[1], w - 1)
    v0, v1 = max(rows[0], 0), min(rows[1], h - 1)
    if u1 - u0 < 2 or v1 < v0:
        return []
    # Context: one column each side (maxima test, parabola), one row each side (Sobel).
    a0, a1 = max(u0 - 1, 0), min(u1 + 1, w - 1)
    b0, b1 = max(v0 - 1, 0), min(v1 + 1, h - 1)
    patch = image[b0 : b1 + 1, a0 : a1 + 1]
    step = max(int(params.row_step), 1)
    gx = np.ascontiguousarray(
        cv2.Sobel(patch, cv2.CV_16S, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)[
            v0 - b0 : v1 - b0 + 1 : step
        ],
        dtype=np.int16,  # CV_16S already: typing only, no conversion
    )
    n_rows, n_cols = gx.shape
    # Candidates: |Sobel x| >= threshold (exact integer tests, no rounding) in the requested
    # columns only; the context columns (and the patch's outer ones) serve the tests.
    c_lo = max(u0 - a0 + (1 if u0 == a0 else 0), 1)
    c_hi = min(u1 - a0 + (0 if u1 == a1 else 1), n_cols - 1)
    if c_hi <= c_lo:
        return []
    mag = np.abs(gx)
    threshold = float(params.edge_threshold * _SOBEL_GAIN)
    cand = cv2.compare(mag[:, c_lo:c_hi], threshold, cv2.CMP_GE)  # type: ignore[call-overload]  # cv2 takes a scalar src2; its stubs do not
    points = cv2.findNonZero(cand)
    if points is None:
        return []
    points = points.reshape(-1, 2)  # (column, row), row-major order
    flat = points[:, 1].astype(np.intp) * n_cols + (points[:, 0] + c_lo)
    magf = mag.ravel()
    m = magf[flat]
    # local maxima along the row
    keep = (m >= magf[flat - 1]) & (m >= magf[flat + 1])
    flat = flat[keep]
    if not len(flat):
        return []
    # |dI/dv| <= ratio |dI/du|: Sobel y at the remaining points only (rows replicated at the
    # image border, as cv2.Sobel's BORDER_REPLICATE)
    rr, cc = np.divmod(flat, n_cols)
    prow = rr * step + v0
    below = np.minimum(prow + 1, b1) * w + (cc + a0)
    above = np.maximum(prow - 1, b0) * w + (cc + a0)
    pf = (image if image.flags.c_contiguous else np.ascontiguousarray(image)).ravel()
    diff = pf[below].astype(np.int32) - pf[above]
    diff = 2 * diff + (pf[below - 1].astype(np.int32) - pf[above - 1])
    diff += pf[below + 1].astype(np.int32) - pf[above + 1]
    ratio = max(params.max_vertical_ratio, 1e-6)
    gy_scaled = np.minimum(np.rint(np.abs(diff) * (1.0 / ratio)), 32767.0)
    steep = gy_scaled <= magf[flat]
    flat = flat[steep]
    if not len(flat):
        return []
    grey = patch[v0 - b0 : v1 - b0 + 1 : step]
    return _merge(_chains(flat, (n_rows, n_cols), gx, grey, a0, v0, step, params), params)


def _chains(
    flat: NDArray[np.intp],
    shape: tuple[int, int],
    gx: NDArray[np.int16],
    grey: NDArray[np.uint8],
    u_offset: int,
    v_offset: int,
    step: int,
    params: ExtractionParams,
) -> list[Segment]:
    """Line fits of the connected components of the edge points ``flat`` (row-major indices
    into ``gx``, ascending), one chain per polarity.

    One labelling for both polarities (a component that holds both, two edges of opposite sign
    side by side, is split by sign into two chains).
    """
    n_rows, n_cols = shape
    mask = np.zeros(n_rows * n_cols, np.uint8)
    mask[flat] = 1
    n, labels = cv2.connectedComponents(
        mask.reshape(n_rows, n_cols), connectivity=8, ltype=cv2.CV_32S
    )
    if n <= 1:
        return []
    gxf = gx.ravel()
    label_of: NDArray[np.int32] = np.asarray(labels, dtype=np.int32).ravel()  # CV_32S already
    lab = 2 * label_of[flat] + (gxf[flat] > 0)
    rr = flat // n_cols
    # Row span of every (component, sign) first, so that the short ones -- most of them: texture
    # and noise -- are dropped before any sorting or fitting.
    top = np.full(2 * n + 2, n_rows, dtype=np.intp)
    bottom = np.full(2 * n + 2, -1, dtype=np.intp)
    np.minimum.at(top, lab, rr)
    np.maximum.at(bottom, lab, rr)
    tall = (bottom - top) * step + 1 >= max(2, params.min_length // 2)
    keep = tall[lab]
    if not keep.any():
        return []
    flat, lab = flat[keep], lab[keep]
    order = np.argsort(lab, kind='stable')
    flat, lab = flat[order], lab[order]
    rr, cc = np.divmod(flat, n_cols)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(lab)) + 1])
    sizes = np.diff(np.append(starts, len(lab)))
    top, bottom = top[lab[starts]], bottom[lab[starts]]
    mag = np.abs(gxf[flat[:, None] + np.arange(-1, 2)[None, :]].astype(np.float32))
    mag *= np.float32(1.0 / _SOBEL_GAIN)
    # Sub-pixel column: vertex of the parabola through (c-1, c, c+1) of |g|.
    gl, gc, gr = mag[:, 0], mag[:, 1], mag[:, 2]
    den = gl - 2.0 * gc + gr
    with np.errstate(divide='ignore', invalid='ignore'):
        delta = np.where(den < 0.0, 0.5 * (gl - gr) / den, 0.0)
    u = cc + u_offset + np.clip(delta, -0.5, 0.5)
    v = (rr * step + v_offset).astype(np.float64)
    # Least squares u = u_mean + slope (v - v_mean) per component, from reduced sums; then once
    # more without the points farther than ``_REFIT_PX`` from the first line (where a chain
    # touches a slanted edge at its ends, those points would tilt and shift it).
    group = np.repeat(np.arange(len(starts)), sizes)
    weight = np.ones_like(u)
    for _ in range(2):
        count = np.add.reduceat(weight, starts)
        safe = np.maximum(count, 1.0)
        u_mean = np.add.reduceat(weight * u, starts) / safe
        v_mean = np.add.reduceat(weight * v, starts) / safe
        var_v = np.add.reduceat(weight * v * v, starts) / safe - v_mean * v_mean
        cov_uv = np.add.reduceat(weight * u * v, starts) / safe - u_mean * v_mean
        with np.errstate(divide='ignore', invalid='ignore'):
            slope = np.where(var_v > 1e-9, cov_uv / var_v, 0.0)
        resid = u - (u_mean[group] + slope[group] * (v - v_mean[group]))
        weight = (np.abs(resid) <= _REFIT_PX).astype(np.float64)
    sg = np.add.reduceat(gc.astype(np.float64), starts)
    n_all = sizes.astype(np.float64)
    wmax = grey.shape[1] - 1
    side_l = np.add.reduceat(grey[rr, np.maximum(cc - 2, 0)].astype(np.float64), starts)
    side_r = np.add.reduceat(grey[rr, np.minimum(cc + 2, wmax)].astype(np.float64), starts)
    chain_sign = (lab[starts] % 2) == 1
    out: list[Segment] = []
    for k in np.flatnonzero(count >= 2).tolist():
        out.append(
            Segment(
                u=float(u_mean[k]),
                v_mid=float(v_mean[k]),
                slope=float(slope[k]),
                top=float(top[k] * step + v_offset),
                bottom=float(bottom[k] * step + v_offset),
                polarity=1 if chain_sign[k] else -1,
                strength=float(sg[k] / n_all[k]),
                grey_left=float(side_l[k] / n_all[k]),
                grey_right=float(side_r[k] / n_all[k]),
            )
        )
    return out


def _merge(segments: list[Segment], params: ExtractionParams) -> list[Segment]:
    """Join collinear same-polarity pieces split by a short gap; drop the short ones."""
    # Only near-vertical pieces join: the staircase of a slanted edge next to a vertical one
    # would otherwise shift and tilt it.
    segments = sorted(
        (s for s in segments if abs(s.slope) <= params.max_slope),
        key=lambda s: (s.polarity, s.top),
    )
    merged: list[Segment] = []
    first = 0  # merged[first:] have the polarity of the current piece (sorted by polarity)
    max_gap = params.max_gap + 1.0
    for s in segments:
        if merged and merged[-1].polarity != s.polarity:
            first = len(merged)
        for i in range(first, len(merged)):
            m = merged[i]
            gap = s.top - m.bottom
            if -1.0 <= gap <= max_gap:
                v_join = 0.5 * (m.bottom + s.top)
                if abs(m.column_at(v_join) - s.column_at(v_join)) <= params.max_column_jump:
                    merged[i] = _join(m, s)
                    break
        else:
            merged.append(s)
    keep = [
        s for s in merged if s.length >= params.min_length and abs(s.slope) <= params.max_slope
    ]
    return sorted(keep, key=lambda s: (s.u, s.top))


def _join(a: Segment, b: Segment) -> Segment:
    """One segment through two collinear pieces, weighted by their lengths."""
    la, lb = a.length, b.length
    top, bottom = min(a.top, b.top), max(a.bottom, b.bottom)
    v_mid = 0.5 * (top + bottom)
    ua, ub = a.column_at(v_mid), b.column_at(v_mid)
    slope = (a.slope * la + b.slope * lb) / (la + lb)
    return Segment(
        u=(ua * la + ub * lb) / (la + lb),
        v_mid=v_mid,
        slope=slope,
        top=top,
        bottom=bottom,
        polarity=a.polarity,
        strength=(a.strength * la + b.strength * lb) / (la + lb),
        grey_left=(a.grey_left * la + b.grey_left * lb) / (la + lb),
        grey_right=(a.grey_right * la + b.grey_right * lb) / (la + lb),
    )


def join_pieces(pieces: list[Segment]) -> Segment:
    """One segment through collinear pieces of one edge, of either polarity (an occluding edge
    flips its polarity where the background behind it changes): from the first piece's top to
    the last one's bottom, column, slope, strength and grey levels weighted by the pieces'
    lengths, the polarity of the longest piece."""
    if len(pieces) == 1:
        return pieces[0]
    top = min(p.top for p in pieces)
    bottom = max(p.bottom for p in pieces)
    v_mid = 0.5 * (top + bottom)
    weight = np.array([p.length for p in pieces])
    weight = weight / weight.sum()

    def mean(values: list[float]) -> float:
        return float(np.dot(weight, values))

    return Segment(
        u=mean([p.column_at(v_mid) for p in pieces]),
        v_mid=v_mid,
        slope=mean([p.slope for p in pieces]),
        top=top,
        bottom=bottom,
        polarity=max(pieces, key=lambda p: p.length).polarity,
        strength=mean([p.strength for p in pieces]),
        grey_left=mean([p.grey_left for p in pieces]),
        grey_right=mean([p.grey_right for p in pieces]),
    )
