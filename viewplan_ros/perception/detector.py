"""The landmark detector of section 4: search, match, triangulate, associate.

For one rectified stereo pair, the predicted pose ``X = [x, y, theta, phi]`` with its 4x4
covariance and the map, :meth:`SegmentDetector.detect`

1. computes the search region of every landmark that can be in both images and is not hidden
   behind an obstacle at the predicted pose (Eq. 13, 14; :func:`segments.search_region`);
2. applies the horizontal differential operator to both images and extracts vertical segments
   inside each region (:func:`segments.extract_segments`);
3. matches left and right segments by dynamic programming over the similarity of section 4
   (:func:`matching.match_segments`), inside the region's 3-sigma disparity interval,
   taken in depth (:func:`segments.disparity_interval`);
4. triangulates each pair, Eq. (5), with covariance Eq. (8);
5. keeps as *candidates* of a landmark the pairs whose position is within the landmark's
   predicted position (chi-square gate on ``O - O_hat`` with covariance
   ``dO/dX Sigma_X dO/dX^T + Sigma_O``) and whose top and bottom rows agree with the landmark's
   ``z_max`` and ``z_min`` at the measured depth (the landmark's length is a known attribute);
6. associates (section 4, last paragraphs): every pair of candidates of two different landmarks
   implies a robot pose; the implied poses must lie inside the predicted uncertainty. The paper
   checks the implied *position* against the 3-sigma ellipse and takes the closest; we check
   position and camera heading jointly (a wrong pair can imply the right position with the
   wrong heading) against the predicted covariance plus the implied pose's own covariance, and
   rank the survivors by how many other landmarks they explain before the paper's distance
   (see :meth:`SegmentDetector._associate`): with evenly spaced landmarks in view the closest
   pair is not always the right one. The other visible landmarks then take their nearest
   candidate as predicted from the chosen pose. If only one landmark is predicted in view (the
   paper's "single landmark given"), or only one landmark is left with candidates after the
   checks above, it takes the segment nearest (Mahalanobis, in the image) to its predicted
   position. With several in view and no pair passing, nothing is associated
   (``single_fallback`` changes that);
7. reports the associations of landmarks that step 1's visibility rules (section 3.3: whole
   window in both images, no occluder within the lateral uncertainty, corners, range) held back
   at the predicted pose, when the same rules pass from the pose the chosen pair implies fused
   with the prediction (``report_from_pair``): with a large predicted uncertainty the windows
   leave the image although the landmarks are in plain view. Not for corners, and only when a
   third landmark supports the pair or one of the pair passed step 1.

8. searches again, wider (``wide_sigma``, beyond the paper), when steps 1-7 associated
   nothing, or one landmark while several were searched: the truth lies beyond the 3-sigma
   windows more often than 1 in 370 (the executed input is Gaussian to the truncated box of
   ``noise.truncate_sigma`` in each of its three components, so the prior's 3-sigma ellipsoid
   holds only 97 % of it), and the windows then miss the landmarks or catch the wrong edge. The
   wide search associates a landmark pair that a third landmark confirms, or nothing
   (``mode == 'wide'``).

Every triangulated pair is returned, associated (``landmark_id``) or not (``-1``).

This module imports no rclpy and no message types.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon

from viewplan_ros.core import stereo
from viewplan_ros.core.chi2 import CHI2_3SIGMA_2DOF, CHI2_3SIGMA_3DOF
from viewplan_ros.core.corners import CORNER_TOLERANCE, cameras, corner_faces, corner_unreliable
from viewplan_ros.core.stereo import FloatArray, StereoRig
from viewplan_ros.perception.matching import MatchParams, MatchTables, SegmentPair
from viewplan_ros.perception.segments import (
    ExtractionParams,
    ImageGeometry,
    SearchRegion,
    Segment,
    extract_segments,
    row_of,
    search_regions,
)


@dataclass(frozen=True)
class MapLandmark:
    """A landmark of the map: id, position [m] and vertical extent [m].

    ``corner``: the landmark sits on a vertex of an obstacle polygon, where the physical edge
    (the corner itself) may run beyond ``z_min..z_max``; its segment must cover the landmark's
    extent but may overshoot it.
    """

    id: int
    xy: FloatArray
    z_min: float
    z_max: float
    corner: bool = False


@dataclass(frozen=True)
class Detection:
    """One triangulated segment pair.

    ``o`` is the position in the paper's camera coordinates ``[c_x (right), c_y (forward)]`` [m]
    (Eq. 5), ``cov`` its covariance (Eq. 8) [m^2], ``xl``/``xr`` the image offsets from the
    principal points [px], ``top``/``bottom`` the rows of the left segment [px],
    ``landmark_id`` the associated map landmark or -1.
    """

    landmark_id: int
    o: FloatArray
    cov: FloatArray
    xl: float
    xr: float
    top: float
    bottom: float
    polarity: int
    similarity: float


@dataclass(frozen=True)
class DetectorConfig:
    """Everything :class:`SegmentDetector` can be tuned with.

    ``region_sigma``: half width of the search interval in standard deviations (3, the paper's);
    ``sigma_pixel``: the pixel error of Eq. (6) [px]; ``gate_chi2``: candidate gate on a
    landmark's 2-D position; ``pair_gate_chi2``: the implied-pose check (x, y, heading);
    ``extent_tolerance_px`` and ``extent_tolerance_ratio``: how far a segment's ends may be from
    the landmark's predicted top and bottom rows (px plus a fraction of the predicted length);
    ``min_coverage``: the fraction of the predicted length a segment must cover;
    ``min_coverage_clipped``: the same for a landmark taller than the image (both ends predicted
    outside it): a near edge in front of a background that changes brightness disappears where
    the background matches it, and its ends, the check's best evidence, are not in view anyway;
    ``check_occlusion``: skip landmarks hidden behind an obstacle at the predicted pose;
    ``min_pair_separation``: landmarks closer than this do not form a pair [m];
    ``pair_landmarks``: how many of the nearest landmarks with candidates form pairs;
    ``max_landmarks``: how many of the nearest landmarks predicted in view are searched;
    ``associate_border``: also report associations of landmarks whose search interval leaves an
    image (the paper calls only those wholly inside visible, section 3.3) or that an obstacle
    may hide somewhere in their uncertainty (:meth:`SegmentDetector.maybe_occluded`); those
    still help to choose the pose hypothesis, but are not reported by default;
    ``max_range``: landmarks predicted farther than this are searched but not reported [m]
    (at 8 m the depth standard deviation of Eq. 8 is already ~0.7 m with the paper's rig);
    ``corner_margin_deg``: a corner landmark is not reported when a face meeting there is seen
    within this angle of edge-on, or from one camera only (:meth:`corner_unreliable`);
    ``single_fallback``: with two or more landmarks in view and no pair passing the check, still
    take the best single candidate (off by default: that is where false associations come from);
    ``report_from_pair``: when a landmark pair was associated, judge the reporting rules of
    section 3.3 (window inside both images, occlusion within the lateral uncertainty, corners,
    range) again from the pose the pair implies, fused with the prediction, for the landmarks
    the predicted pose alone would not report;
    ``wide_sigma``: when the search at ``region_sigma`` associates nothing, or a single landmark
    while several were searched, search again with windows and gates this many standard
    deviations wide and take the result only if it associates a landmark pair that
    ``wide_support`` other landmarks confirm (step 8 of the module docstring; 0 switches it
    off; measured on the seeded set of test_segments_scenarios: without the support, 2 of the
    17 extra associations on doorway_turn were false, with it none); ``pairs_only``: never
    associate a single landmark (the wide search's own setting); ``report_when_empty``: when
    the reporting rules leave nothing, report the associations of landmarks that are not
    corners all the same (measured on gap_field, 15 rendered runs: 65 such associations right
    and 1 wrong, in batches that would have been empty; the localizer's gates and joint check
    judge them); ``outside_px``: a landmark whose predicted column lies this far outside an
    image [px] is still searched, in the part of its window inside the image (0: only those
    predicted inside, see :meth:`SegmentDetector.regions`); ``wide_outside_px``: the wide
    search's ``outside_px`` (measured: doorway_turn, rendered perception, seed 0, run 26 was
    0.5 m and 17 deg off after a sharp turn; five of the seven landmarks in view were predicted
    outside the image and never searched, and the robot stood until declared stuck).
    """

    extraction: ExtractionParams = field(default_factory=ExtractionParams)
    matching: MatchParams = field(default_factory=MatchParams)
    region_sigma: float = 3.0
    sigma_pixel: float = 1.0
    gate_chi2: float = CHI2_3SIGMA_2DOF
    pair_gate_chi2: float = CHI2_3SIGMA_3DOF
    extent_tolerance_px: float = 4.0
    extent_tolerance_ratio: float = 0.1
    min_coverage: float = 0.6
    min_coverage_clipped: float = 0.35
    check_occlusion: bool = True
    min_pair_separation: float = 0.2
    pair_landmarks: int = 5
    max_landmarks: int = 20
    associate_border: bool = False
    max_range: float = 8.0
    corner_margin_deg: float = 8.0
    single_fallback: bool = False
    report_from_pair: bool = True
    wide_sigma: float = 5.0
    pairs_only: bool = False
    wide_support: int = 1
    report_when_empty: bool = True
    outside_px: float = 0.0
    wide_outside_px: float = 160.0


@dataclass
class DetectionResult:
    """Detections of one stereo pair and what it took to find them.

    With ``mode == 'pair'``: ``implied_pose`` ``[x, y, rho]`` and ``implied_cov`` are the pose
    the chosen landmark pair implies, fused with the prediction, ``pair_landmarks`` the pair and
    ``support`` how many other landmarks it explains. ``reported``: the landmark ids whose
    associations the reporting rules let through (step 1, and step 7 from the pair's pose).
    """

    detections: list[Detection]
    regions: list[SearchRegion]
    segments_left: int = 0
    segments_right: int = 0
    pairs: int = 0
    candidates: int = 0
    rejected_gate: int = 0
    rejected_extent: int = 0
    rejected_pairs: int = 0
    ambiguous: int = 0
    ambiguous_pairs: int = 0
    mode: str = 'none'
    implied_pose: FloatArray | None = None
    implied_cov: FloatArray | None = None
    pair_landmarks: tuple[int, int] | None = None
    support: int = 0
    reported: list[int] = field(default_factory=list)

    @property
    def associated(self) -> list[Detection]:
        """The detections associated with a map landmark."""
        return [d for d in self.detections if d.landmark_id >= 0]


# --- geometry helpers ---------------------------------------------------------------------------


def heading_state(x: FloatArray, cov: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``[x, y, rho]`` with ``rho = theta + phi - pi/2`` (Eq. 9) and its 3x3 covariance."""
    t = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 1.0]])
    return np.array([x[0], x[1], stereo.camera_angle(x)]), t @ cov @ t.T


def camera_jacobian(p: FloatArray, landmark: FloatArray) -> FloatArray:
    """``dO/d[x, y, rho]`` of Eq. (12), ``O = R^T[rho] (L - p)``::

    dO/dp = -R^T[rho],   dO/drho = dR^T[rho]/drho (L - p)    [1, m/rad]
    """
    c, s = math.cos(p[2]), math.sin(p[2])
    rel = np.asarray(landmark) - p[:2]
    out = np.empty((2, 3))
    out[:, :2] = -np.array([[c, s], [-s, c]])
    out[:, 2] = np.array([[-s, c], [-c, -s]]) @ rel
    return out


def implied_pose(
    o_a: FloatArray, o_b: FloatArray, l_a: FloatArray, l_b: FloatArray
) -> FloatArray | None:
    """The camera pose ``[x, y, rho]`` that maps observations ``O_a, O_b`` onto ``L_a, L_b``.

    From Eq. (9), ``L_b - L_a = R[rho] (O_b - O_a)`` fixes ``rho``; the position is the mean of
    ``L - R[rho] O`` over the two landmarks. None if the observations coincide.
    """
    do = o_b - o_a
    dl = l_b - l_a
    if float(do @ do) < 1e-12:
        return None
    rho = math.atan2(dl[1], dl[0]) - math.atan2(do[1], do[0])
    r = stereo.rotation(rho)
    p = 0.5 * ((l_a - r @ o_a) + (l_b - r @ o_b))
    return np.array([p[0], p[1], rho])


def _implied_cov(
    o_a: FloatArray,
    o_b: FloatArray,
    cov_a: FloatArray,
    cov_b: FloatArray,
    pose: FloatArray,
) -> FloatArray:
    """Covariance of :func:`implied_pose` from the observations' (first order, analytic).

    With ``D = O_b - O_a`` and ``r^2 = |D|^2``: ``drho/dO_b = [D_y, -D_x] / r^2 = -drho/dO_a``;
    ``p = (L_a + L_b)/2 - R[rho] (O_a + O_b)/2`` gives
    ``dp/dO_a = -R/2 - R'[rho] (O_a + O_b)/2 drho/dO_a`` and the same with ``b``.
    """
    d = o_b - o_a
    r2 = float(d @ d)
    g_b = np.array([d[1], -d[0]]) / r2
    rho = float(pose[2])
    r = stereo.rotation(rho)
    c, s_ = math.cos(rho), math.sin(rho)
    dr_m = np.array([-s_, -c, c, -s_]).reshape(2, 2) @ (0.5 * (o_a + o_b))
    jac = np.empty((3, 4))
    jac[2, :2] = -g_b
    jac[2, 2:] = g_b
    jac[:2, :2] = -0.5 * r - np.outer(dr_m, -g_b)
    jac[:2, 2:] = -0.5 * r - np.outer(dr_m, g_b)
    cz = np.zeros((4, 4))
    cz[:2, :2] = cov_a
    cz[2:, 2:] = cov_b
    return jac @ cz @ jac.T


def implied_poses(
    o_a: FloatArray,
    o_b: FloatArray,
    l_a: FloatArray,
    l_b: FloatArray,
    cov_a: FloatArray,
    cov_b: FloatArray,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """:func:`implied_pose` and its covariance for stacks of ``n`` observation pairs at once.

    Returns the poses ``(n, 3)``, their covariances ``(n, 3, 3)`` (first order, as
    ``_implied_cov``) and which are defined (the observations do not coincide); the others hold
    finite garbage.
    """
    do = o_b - o_a
    dl = l_b - l_a
    r2 = np.einsum('ni,ni->n', do, do)
    valid = r2 >= 1e-12
    rho = np.arctan2(dl[:, 1], dl[:, 0]) - np.arctan2(do[:, 1], do[:, 0])
    c, s_ = np.cos(rho), np.sin(rho)
    rot = np.stack([np.stack([c, -s_], 1), np.stack([s_, c], 1)], 1)
    p = 0.5 * (
        (l_a - np.einsum('nij,nj->ni', rot, o_a)) + (l_b - np.einsum('nij,nj->ni', rot, o_b))
    )
    pose = np.concatenate([p, rho[:, None]], axis=1)
    g_b = np.stack([do[:, 1], -do[:, 0]], 1) / np.where(valid, r2, 1.0)[:, None]
    drot = np.stack([np.stack([-s_, -c], 1), np.stack([c, -s_], 1)], 1)
    dr_m = np.einsum('nij,nj->ni', drot, 0.5 * (o_a + o_b))
    jac = np.empty((len(do), 3, 4))
    jac[:, 2, :2] = -g_b
    jac[:, 2, 2:] = g_b
    jac[:, :2, :2] = -0.5 * rot + dr_m[:, :, None] * g_b[:, None, :]
    jac[:, :2, 2:] = -0.5 * rot - dr_m[:, :, None] * g_b[:, None, :]
    cov = np.einsum('nij,njk,nlk->nil', jac[:, :, :2], cov_a, jac[:, :, :2])
    cov += np.einsum('nij,njk,nlk->nil', jac[:, :, 2:], cov_b, jac[:, :, 2:])
    return pose, cov, valid


def _mahalanobis2(innov: FloatArray, cov: FloatArray) -> FloatArray:
    """``e^T S^-1 e`` for stacks of 2-vectors ``(n, 2)`` and 2x2 covariances ``(n, 2, 2)``."""
    a, b, d = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    det = a * d - b * b
    ex, ey = innov[:, 0], innov[:, 1]
    with np.errstate(divide='ignore', invalid='ignore'):
        out = (d * ex * ex - 2.0 * b * ex * ey + a * ey * ey) / det
    return np.where(det > 0.0, out, np.inf)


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
    return (bottom >= top) & (u >= columns[:, 0:1]) & (u <= columns[:, 1:2])


# --- the detector -------------------------------------------------------------------------------


@dataclass
class _Pair:
    pair: SegmentPair
    o: FloatArray
    cov: FloatArray
    xl: float
    xr: float


PIECE_PX = 1.5  # pieces of one edge lie this close in both images [px]


class SegmentDetector:
    """Section 4's landmark detector for one map and one stereo rig (see the module docstring)."""

    def __init__(
        self,
        landmarks: Sequence[MapLandmark],
        obstacles: Sequence[Sequence[tuple[float, float]]],
        rig: StereoRig,
        camera_height: float,
        config: DetectorConfig | None = None,
    ) -> None:
        self.landmarks = list(landmarks)
        self._xy = np.array([lm.xy for lm in self.landmarks], dtype=float).reshape(-1, 2)
        self._z = np.array([(lm.z_min, lm.z_max) for lm in self.landmarks]).reshape(-1, 2)
        self._ids = [lm.id for lm in self.landmarks]
        self.rig = rig
        self.camera_height = camera_height
        self.config = config or DetectorConfig()
        polys = [Polygon(p) for p in obstacles]
        # unit directions of the faces that meet at each corner landmark (from the vertex)
        self._corner_faces = corner_faces({lm.id: lm.xy for lm in self.landmarks}, obstacles)
        # vectorised predicates (shapely 2): all obstacles at once, prepared once
        self._poly_array = np.array(polys, dtype=object)
        for poly in self._poly_array:
            shapely.prepare(poly)
        self._union = shapely.union_all(self._poly_array) if len(polys) else None
        if self._union is not None:
            shapely.prepare(self._union)
        self._lm_index = {lm.id: i for i, lm in enumerate(self.landmarks)}
        # every vertical edge the map shows: landmarks and obstacle corners (see aliased)
        corners_xy = np.array([v for poly in obstacles for v in poly], dtype=float).reshape(-1, 2)
        self._edges = np.concatenate([self._xy, corners_xy]) if len(corners_xy) else self._xy
        # the obstacles each landmark lies on (their own faces never "occlude" them sideways)
        self._own = {
            lm.id: {
                i for i, poly in enumerate(polys) if poly.exterior.distance(Point(*lm.xy)) < 0.01
            }
            for lm in self.landmarks
        }
        self._own_mask = np.zeros((len(self.landmarks), len(polys)), dtype=bool)
        for i, lm in enumerate(self.landmarks):
            for k in self._own[lm.id]:
                self._own_mask[i, k] = True
        # the wide search of step 8: the same detector with windows and gates wide_sigma wide
        self._wide: SegmentDetector | None = None
        cfg = self.config
        if cfg.wide_sigma > cfg.region_sigma and not cfg.pairs_only:
            scale = (cfg.wide_sigma / cfg.region_sigma) ** 2
            self._wide = copy.copy(self)
            self._wide._wide = None
            self._wide.config = dataclasses.replace(
                cfg,
                region_sigma=cfg.wide_sigma,
                gate_chi2=cfg.gate_chi2 * scale,
                pair_gate_chi2=cfg.pair_gate_chi2 * scale,
                pairs_only=True,
                outside_px=max(cfg.outside_px, cfg.wide_outside_px),
            )

    @classmethod
    def from_scenario(
        cls, scenario: object, config: DetectorConfig | None = None
    ) -> SegmentDetector:
        """A detector for a :class:`viewplan_ros.core.scenario.Scenario`."""
        vertices = np.array(
            [v for poly in scenario.obstacles for v in poly],  # type: ignore[attr-defined]
            dtype=float,
        ).reshape(-1, 2)
        lms = []
        for lm in scenario.landmarks:  # type: ignore[attr-defined]
            xy = np.array([lm.x, lm.y])
            corner = (
                bool(len(vertices))
                and float(np.min(np.hypot(*(vertices - xy).T))) <= CORNER_TOLERANCE
            )
            lms.append(MapLandmark(lm.id, xy, lm.z_min, lm.z_max, corner))
        cam = scenario.camera  # type: ignore[attr-defined]
        return cls(lms, scenario.obstacles, cam.rig, cam.height, config)  # type: ignore[attr-defined]

    # -- regions --

    def aliased(self, x: FloatArray, landmark: MapLandmark, region: SearchRegion) -> bool:
        """Whether another vertical edge of the map, seen from the predicted pose ``x``, is
        predicted inside ``landmark``'s search window (both images): an obstacle corner or
        another landmark in plain sight from the mean. (A corner spans the whole wall height,
        and the extent check would reject it for a landmark on a face; but a window that holds
        one is wide for its surroundings, and the truth then lies beyond it often enough: with
        corners counted for every landmark, doorway_turn reached the goal in 99 of 100 rendered
        runs with 1 false goal, against 96 and 3 without the rule; gap_field 89 against 94,
        every failure a stop without a false goal or a collision.)

        One landmark alone cannot be told from such an edge (beyond the paper; measured:
        doorway_turn and gap_field, rendered, the single landmark associated with the
        neighbouring edge under a 6-7 deg heading sigma, the estimate then 0.5 m off with a
        0.1 m 3-sigma and a false goal)."""
        pts = self._edges
        keep = np.hypot(*(pts - landmark.xy).T) > CORNER_TOLERANCE
        pts = pts[keep]
        if not len(pts):
            return False
        r = stereo.rotation(stereo.camera_angle(x))
        o = (pts - np.asarray(x[:2], dtype=float)) @ r  # Eq. (12), R^T (P - X) per row
        front = o[:, 1] > 0.1
        if not front.any():
            return False
        o = o[front]
        pts = pts[front]
        a, f = self.rig.half_baseline, self.rig.focal_length
        xl = f * (o[:, 0] + a) / o[:, 1]  # Eq. (11)
        xr = f * (o[:, 0] - a) / o[:, 1]
        k = self.config.region_sigma
        hl = k * math.sqrt(float(region.cov[0, 0]))
        hr = k * math.sqrt(float(region.cov[1, 1]))
        near = (np.abs(xl - region.image[0]) <= hl) & (np.abs(xr - region.image[1]) <= hr)
        if not near.any():
            return False
        return bool((~self._sight_blocked(x, pts[near])).any())

    def occluded(self, x: FloatArray, landmark: MapLandmark) -> bool:
        """Whether an obstacle hides ``landmark`` from the camera at ``x`` (line of sight)."""
        return bool(self._sight_blocked(x, landmark.xy.reshape(1, 2))[0])

    def _sight_blocked(self, x: FloatArray, targets: FloatArray) -> NDArray[np.bool_]:
        """Line of sight from ``x`` to each target, stopped 2 cm short, crosses an obstacle."""
        n = len(targets)
        if self._union is None or n == 0:
            return np.zeros(n, dtype=bool)
        p = np.asarray(x[:2], dtype=float)
        rel = targets - p
        dist = np.hypot(rel[:, 0], rel[:, 1])
        far = dist >= 0.05
        safe = np.where(far, dist, 1.0)
        ends = targets - rel * (0.02 / safe)[:, None]  # the landmark is on a face: stop short
        lines = shapely.linestrings(np.stack([np.broadcast_to(p, ends.shape), ends], axis=1))
        return far & shapely.intersects(lines, self._union)

    def corner_unreliable(self, x: FloatArray, landmark: MapLandmark) -> bool:
        """Whether the two cameras may see a corner landmark differently.

        At a convex corner one camera of the pair can see a face meeting there that the other
        camera does not (its plane passes between them), or see it nearly edge-on: the corner is
        then a face boundary in one image and a silhouette against the background in the other,
        with another polarity, and the stereo match goes to a neighbouring edge. True if, for a
        face at the corner, the cameras lie on different sides of its plane or within
        ``corner_margin_deg`` of it.
        """
        faces = self._corner_faces.get(landmark.id)
        if not faces:
            return False
        view = float(x[2] + x[3])
        cams = cameras(x[:2], view, self.rig.half_baseline)
        return corner_unreliable(cams, landmark.xy, faces, self.config.corner_margin_deg)

    def maybe_occluded(self, x: FloatArray, landmark: MapLandmark, region: SearchRegion) -> bool:
        """Whether an obstacle may hide ``landmark`` anywhere in its predicted uncertainty.

        The line of sight from the predicted camera position is widened into a thin triangle
        whose half width at the landmark is its 3-sigma lateral uncertainty (the search
        interval's half width, back-projected to the landmark's depth); the triangle stops 5 %
        short of the landmark, and the obstacles the landmark lies on are left out of this test
        (:meth:`occluded`, the central line of sight, checks them; call it first). At the
        predicted pose alone a landmark next to an occluding edge looks visible, yet at the true
        pose an occluder's edge can stand in its search region -- the most common false
        association otherwise.
        """
        sigma_px = math.sqrt(max(float(region.cov[0, 0]), float(region.cov[1, 1])))
        half = self.config.region_sigma * sigma_px * region.depth / self.rig.focal_length
        idx = np.array([self._lm_index[landmark.id]])
        return bool(self._wedge_blocked(x, idx, np.array([half]))[0])

    def _wedge_blocked(
        self, x: FloatArray, idx: NDArray[np.int_], half: FloatArray
    ) -> NDArray[np.bool_]:
        """:meth:`maybe_occluded` for the landmarks ``idx`` with lateral half widths ``half``."""
        n = len(idx)
        if self._union is None or n == 0:
            return np.zeros(n, dtype=bool)
        p = np.asarray(x[:2], dtype=float)
        rel = self._xy[idx] - p
        dist = np.hypot(rel[:, 0], rel[:, 1])
        far = dist >= 0.05
        normal = np.stack([-rel[:, 1], rel[:, 0]], axis=1) / np.where(far, dist, 1.0)[:, None]
        tip = p + 0.95 * rel
        w = (0.95 * np.maximum(half, 1e-6))[:, None] * normal
        tri = np.stack(
            [np.broadcast_to(p, tip.shape), tip + w, tip - w, np.broadcast_to(p, tip.shape)],
            axis=1,
        )
        triangles = shapely.polygons(tri)
        hit = shapely.intersects(triangles[:, None], self._poly_array[None, :])
        hit &= ~self._own_mask[idx]
        return far & hit.any(axis=1)

    def _visible_from(
        self,
        pose: FloatArray,
        cov3: FloatArray,
        phi: float,
        landmark_ids: list[int],
        geometry: ImageGeometry,
    ) -> set[int]:
        """Which of ``landmark_ids`` the reporting rules of :meth:`regions` pass from the camera
        pose ``[x, y, rho]`` with covariance ``cov3`` (the pose a landmark pair implies, fused
        with the prediction): whole window in both images, no obstacle on the line of sight or
        within the lateral uncertainty, corner rule, ``max_range``."""
        if not landmark_ids:
            return set()
        cfg = self.config
        x4 = np.array([pose[0], pose[1], pose[2] + 0.5 * math.pi - phi, phi])
        cov4 = np.zeros((4, 4))
        cov4[:3, :3] = cov3
        idx = np.array([self._lm_index[i] for i in landmark_ids], dtype=int)
        found = search_regions(
            x4,
            cov4,
            self._xy[idx],
            self._z[idx],
            [self._ids[i] for i in idx],
            self.rig,
            geometry,
            cfg.sigma_pixel,
            k=cfg.region_sigma,
        )
        ok = np.array([r is not None and r.inside and r.depth <= cfg.max_range for r in found])
        if cfg.check_occlusion and ok.any():
            ok &= ~self._sight_blocked(x4, self._xy[idx])
            half = np.array(
                [
                    cfg.region_sigma
                    * math.sqrt(max(float(r.cov[0, 0]), float(r.cov[1, 1])))
                    * r.depth
                    / self.rig.focal_length
                    if r is not None
                    else 0.0
                    for r in found
                ]
            )
            live = np.flatnonzero(ok)
            ok[live[self._wedge_blocked(x4, idx[live], half[live])]] = False
        out = set()
        for k in np.flatnonzero(ok).tolist():
            lm = self.landmarks[int(idx[k])]
            if not self.corner_unreliable(x4, lm):
                out.add(lm.id)
        return out

    def regions(
        self, x: FloatArray, cov: FloatArray, geometry: ImageGeometry
    ) -> list[tuple[MapLandmark, SearchRegion]]:
        """Search regions of the landmarks that can be seen from the predicted pose."""
        cfg = self.config
        out: list[tuple[MapLandmark, SearchRegion]] = []
        found = search_regions(
            x,
            cov,
            self._xy,
            self._z,
            self._ids,
            self.rig,
            geometry,
            cfg.sigma_pixel,
            k=cfg.region_sigma,
        )
        live = [i for i, r in enumerate(found) if r is not None]
        regs: dict[int, SearchRegion] = {i: r for i, r in enumerate(found) if r is not None}
        if cfg.check_occlusion and live:
            blocked = self._sight_blocked(x, self._xy[live])
            live = [i for i, b in zip(live, blocked, strict=True) if not b]
            inside = np.array([i for i in live if regs[i].inside], dtype=int)
            if len(inside):
                f = self.rig.focal_length
                half = np.array(
                    [
                        cfg.region_sigma
                        * math.sqrt(max(float(regs[i].cov[0, 0]), float(regs[i].cov[1, 1])))
                        * regs[i].depth
                        / f
                        for i in inside
                    ]
                )
                for i in inside[self._wedge_blocked(x, inside, half)]:
                    regs[int(i)] = dataclasses.replace(regs[int(i)], inside=False)
        f = self.rig.focal_length
        for i in live:
            lm, region = self.landmarks[i], regs[i]
            # Searched but not reported: an obstacle within the lateral uncertainty (above), a
            # corner the two cameras may see differently, a landmark beyond max_range.
            inside = region.inside
            if inside and region.depth > cfg.max_range:
                inside = False
            if inside and self.corner_unreliable(x, lm):
                inside = False
            # Extra rows above and below, so that an edge longer than the landmark (a corner of
            # the room) shows that it overshoots the landmark's ends.
            length = (lm.z_max - lm.z_min) * f / region.depth_range[0]
            margin = int(math.ceil(2.0 * self._extent_tolerance(length))) + 2
            rows = (
                max(0, region.rows[0] - margin),
                min(geometry.height - 1, region.rows[1] + margin),
            )
            # (the constructor directly: dataclasses.replace costs several times as much)
            region = SearchRegion(
                region.landmark_id,
                region.image,
                region.cov,
                region.u_left,
                region.u_right,
                rows,
                region.depth,
                region.depth_range,
                inside,
            )
            # Searched only when the predicted column lies inside both images. Beyond the image
            # edge the bearing is far off the optical axis (near 90 deg for a landmark beside
            # the robot), where Eq. (14)'s linearisation means nothing: such a window, clipped
            # to the image, covers it whole with a sigma of hundreds of pixels, takes any edge
            # as a candidate and spoils the pair hypotheses of the landmarks really in view.
            # (Measured on lab_13m over DDS, seed 1: landmark 8 in mid-image was in its gate,
            # but paired with a segment in the window of landmark 11, predicted 780 px left of
            # the image with a 512 px sigma; the pair failed, nothing was reported, and six
            # stops repeated that view until no_safe_step. test_detector_wide_prior.)
            # (Up to outside_px beyond the edge in the wide search: a heading several sigma off
            # after a sharp turn moves every landmark in view by a hundred pixels or more.)
            u_l = float(region.image[0]) + geometry.cx_left
            u_r = float(region.image[1]) + geometry.cx_right
            lo, hi = -cfg.outside_px, geometry.width - 1 + cfg.outside_px
            if not (lo <= u_l <= hi and lo <= u_r <= hi):
                continue
            out.append((lm, region))
        # The nearest ones only: far landmarks cost as much to search and say little (their
        # triangulation covariance grows with depth^2, Eq. 8).
        out.sort(key=lambda item: item[1].depth)
        return out[: cfg.max_landmarks]

    def _extent_tolerance(self, length_px: float) -> float:
        cfg = self.config
        return cfg.extent_tolerance_px + cfg.extent_tolerance_ratio * length_px

    # -- the whole pipeline --

    def detect(
        self,
        left: NDArray[np.uint8],
        right: NDArray[np.uint8],
        x: FloatArray,
        cov: FloatArray,
        geometry: ImageGeometry | None = None,
    ) -> DetectionResult:
        """Detections in one rectified pair, given the predicted pose ``x`` and its ``cov``."""
        result = self._detect(left, right, x, cov, geometry)
        wide = self._wide
        if wide is not None and (
            result.mode == 'none' or (result.mode == 'single' and len(result.regions) > 1)
        ):
            again = wide._detect(left, right, x, cov, geometry)
            if again.mode == 'pair' and again.support >= self.config.wide_support:
                again.mode = 'wide'
                return again
        return result

    def _detect(
        self,
        left: NDArray[np.uint8],
        right: NDArray[np.uint8],
        x: FloatArray,
        cov: FloatArray,
        geometry: ImageGeometry | None = None,
    ) -> DetectionResult:
        """Steps 1-7 at this detector's configuration."""
        if left.shape != right.shape or left.ndim != 2:
            raise ValueError(f'expected two equal 2-D images, got {left.shape} and {right.shape}')
        x = np.asarray(x, dtype=float)
        cov = np.asarray(cov, dtype=float)
        if geometry is None:
            geometry = ImageGeometry.centred(left.shape[1], left.shape[0], self.camera_height)
        cfg = self.config
        regions = self.regions(x, cov, geometry)
        result = DetectionResult(detections=[], regions=[r for _, r in regions])
        if not regions:
            return result
        # One extraction per image over the union of the windows; each region then takes the
        # segments inside its columns that overlap its rows.
        rows = (min(r.rows[0] for _, r in regions), max(r.rows[1] for _, r in regions))
        all_l = extract_segments(
            left,
            (min(r.u_left[0] for _, r in regions), max(r.u_left[1] for _, r in regions)),
            rows,
            cfg.extraction,
        )
        all_r = extract_segments(
            right,
            (min(r.u_right[0] for _, r in regions), max(r.u_right[1] for _, r in regions)),
            rows,
            cfg.extraction,
        )
        result.segments_left = len(all_l)
        result.segments_right = len(all_r)

        pairs: list[_Pair] = []
        seen: dict[tuple[int, int], int] = {}
        cands: dict[int, list[int]] = {}
        tables = MatchTables(all_l, all_r, cfg.matching)
        rows_arr = np.array([r.rows for _, r in regions], dtype=float)
        in_l = _inside_many(
            _rows_and_columns(all_l), np.array([r.u_left for _, r in regions], float), rows_arr
        )
        in_r = _inside_many(
            _rows_and_columns(all_r), np.array([r.u_right for _, r in regions], float), rows_arr
        )
        two_af = 2.0 * self.rig.half_baseline * self.rig.focal_length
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
                    new_pair = self._triangulated(
                        sp, sp.u_left - geometry.cx_left, sp.u_right - geometry.cx_right
                    )
                    if new_pair is None:
                        continue
                    pairs.append(new_pair)
                    idx = seen[key] = len(pairs) - 1
                if idx not in ids:
                    ids.append(idx)
            cands[lm.id] = ids
        result.pairs = len(pairs)

        # Step 5: candidates per landmark, gated in the image against Eq. (13), (14).
        p_hat, cov3 = heading_state(x, cov)
        gated: dict[int, list[tuple[int, float]]] = {}
        by_id = {lm.id: lm for lm, _ in regions}
        # All (region, candidate) combinations at once for the gate; the extent check (a few
        # rows of arithmetic) only for the ones that pass it.
        flat = [(k, idx) for k, (lm, _) in enumerate(regions) for idx in cands[lm.id]]
        if flat:
            rk = np.array([k for k, _ in flat], dtype=np.intp)
            pk = np.array([idx for _, idx in flat], dtype=np.intp)
            inv = np.linalg.inv(np.array([r.cov for _, r in regions]))[rk]
            image = np.array([r.image for _, r in regions])[rk]
            meas = np.array([[pr.xl, pr.xr] for pr in pairs])[pk]
            e = meas - image
            t0 = e[:, 0] * inv[:, 0, 0] + e[:, 1] * inv[:, 1, 0]
            t1 = e[:, 0] * inv[:, 0, 1] + e[:, 1] * inv[:, 1, 1]
            d2_all = t0 * e[:, 0] + t1 * e[:, 1]
            passed = d2_all <= cfg.gate_chi2
            result.rejected_gate += int(np.count_nonzero(~passed))
            for j in np.flatnonzero(passed).tolist():
                lm = regions[int(rk[j])][0]
                idx = int(pk[j])
                if not self._extent_ok(pairs[idx], lm, geometry, pairs):
                    result.rejected_extent += 1
                    continue
                gated.setdefault(lm.id, []).append((idx, float(d2_all[j])))
        result.candidates = sum(len(v) for v in gated.values())

        # The paper's single-landmark rule applies when one landmark is left with candidates,
        # not only when one was searched: near a wall end the other landmark of the pair is
        # often a corner the two cameras see differently, or out of the image, and the landmark
        # still in view must not be thrown away with it.
        # Support (step 6) counts every candidate in a landmark's window that passes the extent
        # check, not only those gated at the predicted pose: the right hypothesis moves the
        # others' predicted columns, often out of the gates drawn around the wrong prediction.
        windowed = {
            lid: [
                idx
                for idx in cands.get(lid, [])
                if any(idx == g for g, _ in gated[lid])
                or self._extent_ok(pairs[idx], by_id[lid], geometry, pairs)
            ]
            for lid in gated
        }
        assignment = self._associate(
            pairs,
            gated,
            by_id,
            p_hat,
            cov3,
            result,
            single_given=(len(regions) == 1 or len(gated) == 1) and not cfg.pairs_only,
            windowed=windowed,
        )
        window_of = {lm.id: r for lm, r in regions}
        if result.mode == 'single':
            (lid,) = set(assignment.values())
            if self.aliased(x, by_id[lid], window_of[lid]):
                result.ambiguous += 1
                result.mode = 'none'
                assignment = {}
        if not cfg.associate_border:
            inside = {r.landmark_id for _, r in regions if r.inside}
            if (
                cfg.report_from_pair
                and result.mode == 'pair'
                and result.implied_cov is not None
                and result.pair_landmarks is not None
                and (result.support >= 1 or inside.intersection(result.pair_landmarks))
            ):
                # Section 3.3's visibility again, from the pose the pair established: with a
                # large predicted uncertainty the predicted windows leave the image or reach an
                # occluding edge, although the landmark is plainly in view. Only when a third
                # landmark supports the pair or one of the pair is reported anyway, and not for
                # corners (measured: those are where the false associations came from).
                extra = sorted(v for v in set(assignment.values()) - inside if not by_id[v].corner)
                inside |= self._visible_from(
                    result.implied_pose, result.implied_cov, float(x[3]), extra, geometry
                )
            result.reported = sorted(inside)
            kept = {k: v for k, v in assignment.items() if v in inside}
            if not kept and cfg.report_when_empty:
                # nothing passed the reporting rules: report the associations of landmarks on
                # faces anyway (not corners), and let the filter's gates judge them
                kept = {k: v for k, v in assignment.items() if not by_id[v].corner}
                result.reported = sorted(set(kept.values()))
            assignment = kept
        else:
            result.reported = sorted(r.landmark_id for _, r in regions)
        for idx, pr in enumerate(pairs):
            result.detections.append(
                Detection(
                    landmark_id=assignment.get(idx, -1),
                    o=pr.o,
                    cov=pr.cov,
                    xl=pr.xl,
                    xr=pr.xr,
                    top=pr.pair.left.top,
                    bottom=pr.pair.left.bottom,
                    polarity=pr.pair.left.polarity,
                    similarity=pr.pair.similarity,
                )
            )
        return result

    def _triangulated(self, sp: SegmentPair, xl: float, xr: float) -> _Pair | None:
        image = np.array([xl, xr])
        if not xl - xr > 0.0:
            return None
        o = stereo.triangulate(image, self.rig)  # Eq. (5)
        cov = stereo.triangulation_covariance(image, self.rig, self.config.sigma_pixel)  # Eq. (8)
        return _Pair(sp, o, cov, xl, xr)

    def _extent_ok(
        self,
        pr: _Pair,
        lm: MapLandmark,
        geometry: ImageGeometry,
        pairs: list[_Pair] | None = None,
    ) -> bool:
        """Do the segment's ends agree with ``z_max`` / ``z_min`` at the measured depth?

        With ``pairs``, the pieces of one edge count together: every pair within ``PIECE_PX``
        of this one in both images. An occluding edge in front of a background that changes
        brightness (a wall, then a window, then the floor) flips its polarity along its
        length, and the extraction gives one segment per polarity.
        """
        depth = float(pr.o[1])
        f = self.rig.focal_length
        v_top = row_of(lm.z_max, depth, geometry, f)
        v_bot = row_of(lm.z_min, depth, geometry, f)
        lo, hi = 0.0, float(geometry.height - 1)
        p_top, p_bot = min(max(v_top, lo), hi), min(max(v_bot, lo), hi)
        predicted = p_bot - p_top + 1.0
        if predicted < 2.0:
            return False
        tol = self._extent_tolerance(v_bot - v_top + 1.0)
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
        need = self.config.min_coverage_clipped if clipped else self.config.min_coverage
        return covered >= need * predicted

    def _associate(
        self,
        pairs: list[_Pair],
        gated: dict[int, list[tuple[int, float]]],
        by_id: dict[int, MapLandmark],
        p_hat: FloatArray,
        cov3: FloatArray,
        result: DetectionResult,
        single_given: bool = False,
        windowed: dict[int, list[int]] | None = None,
    ) -> dict[int, int]:
        """Step 6: the pair of landmarks that explains the image best, then the others.

        Every two candidates of two different landmarks imply a pose (:func:`implied_pose`);
        those outside the predicted uncertainty (chi-square on ``[x, y, rho]`` with the
        predicted plus the implied covariance) are rejected. The paper then takes the implied
        pose closest to the prediction; with more than two landmarks in view (a corridor of
        evenly spaced landmarks) a wrong pair can be closer, so we add what the other landmarks
        say. Each hypothesis is fused with the prediction (information form); its *support* is
        the number of other landmarks with a candidate inside the gate where the fused pose
        puts them (in the image, Eq. 11 and 14). Hypotheses are ranked by support, then by
        cost = the paper's distance (Mahalanobis, implied vs predicted) plus each other
        landmark's best squared image distance capped at the gate. All hypotheses are
        evaluated at once (numpy over the stack of candidate pairs).
        """
        cfg = self.config
        ids = sorted(gated, key=lambda lid: float(np.hypot(*(by_id[lid].xy - p_hat[:2]))))
        if not ids:
            return {}
        # Flat arrays of every candidate for the vectorised support count.
        c_lid = np.array([lid for lid in ids for _ in gated[lid]])
        c_idx = np.array([idx for lid in ids for idx, _ in gated[lid]])
        c_i = np.array([[pairs[i].xl, pairs[i].xr] for i in c_idx])
        c_l = np.array([by_id[int(lid)].xy for lid in c_lid])
        ids_arr = np.array(ids)
        sizes = [len(gated[lid]) for lid in ids]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)
        # Every hypothesis (landmark a, landmark b, candidate of a, candidate of b), in the
        # order of the nested loops over the nearest ``pair_landmarks`` landmarks.
        n_pair = min(cfg.pair_landmarks, len(ids))
        hyp: list[tuple[int, int, int, int]] = []
        for ai in range(n_pair):
            for bi in range(ai + 1, n_pair):
                l_a, l_b = by_id[ids[ai]].xy, by_id[ids[bi]].xy
                if float(np.hypot(*(l_b - l_a))) < cfg.min_pair_separation:
                    continue
                for ka in range(starts[ai], starts[ai] + sizes[ai]):
                    for kb in range(starts[bi], starts[bi] + sizes[bi]):
                        if c_idx[ka] != c_idx[kb]:
                            hyp.append((ai, bi, ka, kb))
        # the candidates that count as support: every extent-checked one in each window
        win = windowed or {lid: [idx for idx, _ in gated[lid]] for lid in ids}
        s_sizes = [len(win[lid]) for lid in ids]
        s_idx = np.array([idx for lid in ids for idx in win[lid]], dtype=np.intp)
        s_i = np.array([[pairs[i].xl, pairs[i].xr] for i in s_idx])
        s_l = np.array([by_id[lid].xy for lid in ids for _ in win[lid]])
        s_starts = np.concatenate([[0], np.cumsum(s_sizes)[:-1]]).astype(np.intp)
        assignment: dict[int, int] = {}
        best = self._best_hypothesis(
            hyp, pairs, c_idx, (s_idx, s_i, s_l, s_starts), c_l, ids_arr, p_hat, cov3, result
        )
        if best is not None:
            ai, bi, ka, kb, pose, c_imp = best
            la, lb = ids[ai], ids[bi]
            result.pair_landmarks = (la, lb)
            ia, ib = int(c_idx[ka]), int(c_idx[kb])
            assignment[ia] = la
            assignment[ib] = lb
            result.mode = 'pair'
            result.implied_pose = pose
            result.implied_cov = c_imp
            # The other landmarks, as seen from the chosen pose: a landmark and a candidate are
            # associated when each is the other's nearest (mutual nearest neighbours inside the
            # gate), so two far landmarks a few pixels apart are not swapped by a greedy order.
            d2 = self._support(pose, c_imp, c_i, c_l, return_d2=True)
            inside = (d2 <= cfg.gate_chi2) & (c_idx != ia) & (c_idx != ib)
            inside &= (c_lid != la) & (c_lid != lb)
            rows = np.flatnonzero(inside)
            best_of_lm: dict[int, tuple[float, int]] = {}
            best_of_pair: dict[int, tuple[float, int]] = {}
            for k in rows.tolist():
                lid, idx, dk = int(c_lid[k]), int(c_idx[k]), float(d2[k])
                if lid not in best_of_lm or dk < best_of_lm[lid][0]:
                    best_of_lm[lid] = (dk, idx)
                if idx not in best_of_pair or dk < best_of_pair[idx][0]:
                    best_of_pair[idx] = (dk, lid)
            for lid, (_, idx) in best_of_lm.items():
                if best_of_pair[idx][1] == lid:
                    assignment[idx] = lid
                else:
                    result.ambiguous += 1
            return assignment
        # A single landmark (or no pair passes): the candidate nearest its prediction.
        singles = [(d2, lid, idx) for lid in ids for idx, d2 in gated[lid]]
        if singles and (single_given or cfg.single_fallback):
            _, lid, idx = min(singles)
            if single_given and len(gated[lid]) > 1:
                # beyond the paper: two edges in the window of the one landmark given, and
                # nothing else to tell them apart; the nearer is no more likely the landmark
                # (measured: doorway_turn run 78 of 200, rendered, a 7 deg heading sigma)
                result.ambiguous += 1
                return assignment
            assignment[idx] = lid
            result.mode = 'single'
        return assignment

    def _best_hypothesis(
        self,
        hyp: list[tuple[int, int, int, int]],
        pairs: list[_Pair],
        c_idx: NDArray[np.int_],
        support_set: tuple[NDArray[np.intp], FloatArray, FloatArray, NDArray[np.intp]],
        c_l: FloatArray,
        ids_arr: NDArray[np.int_],
        p_hat: FloatArray,
        cov3: FloatArray,
        result: DetectionResult,
    ) -> tuple[int, int, int, int, FloatArray, FloatArray] | None:
        """The best pose hypothesis of :meth:`_associate`: ``(a, b, ka, kb, pose, cov)`` with
        ``a, b`` indices into the landmark list, ``ka, kb`` into the candidate arrays and the
        pose fused with the prediction; None if every hypothesis fails the implied-pose check.
        """
        cfg = self.config
        if not hyp:
            return None
        h = np.array(hyp, dtype=np.intp)
        ka, kb = h[:, 2], h[:, 3]
        pa = [pairs[int(i)] for i in c_idx[ka]]
        pb = [pairs[int(i)] for i in c_idx[kb]]
        o_a = np.array([p.o for p in pa])
        o_b = np.array([p.o for p in pb])
        cov_a = np.array([p.cov for p in pa])
        cov_b = np.array([p.cov for p in pb])
        pose, c_imp, valid = implied_poses(o_a, o_b, c_l[ka], c_l[kb], cov_a, cov_b)
        diff = pose - p_hat
        diff[:, 2] = (diff[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
        d2 = np.einsum('ni,ni->n', diff, np.linalg.solve(cov3 + c_imp, diff[:, :, None])[:, :, 0])
        ok = valid & (d2 <= cfg.pair_gate_chi2)
        result.rejected_pairs += int(np.count_nonzero(valid & ~ok))
        keep = np.flatnonzero(ok)
        if not len(keep):
            return None
        # Fuse with the prediction: the support check then uses the pose both agree on, so a
        # loose far pair cannot explain everything.
        eps = 1e-12 * np.eye(3)
        info = np.linalg.inv(cov3 + eps)
        ci = c_imp[keep] + eps
        c_f = np.linalg.inv(info + np.linalg.inv(ci))
        pose_f = p_hat + np.einsum(
            'nij,nj->ni', c_f, np.linalg.solve(ci, diff[keep][:, :, None])[:, :, 0]
        )
        s_idx, s_i, s_l, starts = support_set
        d2_all = self._support_many(pose_f, c_f, s_i, s_l)
        hk = h[keep]
        own = (s_idx[None, :] == c_idx[hk[:, 2]][:, None]) | (
            s_idx[None, :] == c_idx[hk[:, 3]][:, None]
        )
        d2_all[own] = np.inf
        per_lm = np.minimum.reduceat(d2_all, starts, axis=1)
        lm_idx = np.arange(len(ids_arr))
        mask = (lm_idx[None, :] != hk[:, 0:1]) & (lm_idx[None, :] != hk[:, 1:2])
        support = np.count_nonzero(mask & (per_lm <= cfg.gate_chi2), axis=1)
        cost = d2[keep] + np.where(mask, np.minimum(per_lm, cfg.gate_chi2), 0.0).sum(axis=1)
        k = int(np.lexsort((np.arange(len(keep)), cost, -support))[0])
        # Ambiguity, beyond the paper: another hypothesis with as much support whose pose
        # disagrees with this one (chi-square beyond the pair gate) is as good an explanation,
        # and closeness to the prediction cannot choose between them: the truth may be the
        # farther one. (Measured on lab_13m over DDS, seed 6: the truth's pair, 4.65 from the
        # prediction, lost to a wrong one at 3.26 with no support for either; the wrong fusion
        # put the estimate 0.37 m off with a 0.14 m 3-sigma, and the robot hit the wall.)
        rivals = np.flatnonzero(support >= support[k])
        rivals = rivals[rivals != k]
        if len(rivals):
            dp = pose_f[rivals] - pose_f[k]
            dp[:, 2] = (dp[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
            c_sum = c_f[rivals] + c_f[k]
            d2_r = np.einsum('ni,ni->n', dp, np.linalg.solve(c_sum, dp[:, :, None])[:, :, 0])
            if np.any(d2_r > cfg.pair_gate_chi2):
                result.ambiguous += 1
                result.ambiguous_pairs += 1
                return None
        a, b, kka, kkb = (int(v) for v in hk[k])
        result.support = int(support[k])
        return a, b, kka, kkb, pose_f[k], c_f[k]

    def _support_many(
        self, pose: FloatArray, c_imp: FloatArray, c_i: FloatArray, c_l: FloatArray
    ) -> FloatArray:
        """:meth:`_support` distances for a stack of poses ``(h, 3)`` and covariances
        ``(h, 3, 3)`` against every candidate at once: ``(h, m)``."""
        c, s_ = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
        rel_x = c_l[None, :, 0] - pose[:, 0:1]
        rel_y = c_l[None, :, 1] - pose[:, 1:2]
        ox = c * rel_x + s_ * rel_y  # Eq. (12)
        oy = -s_ * rel_x + c * rel_y
        a, f = self.rig.half_baseline, self.rig.focal_length
        front = oy > 0.0
        oy_s = np.where(front, oy, 1.0)
        xl_p, xr_p = f * (ox + a) / oy_s, f * (ox - a) / oy_s  # Eq. (11)
        shape = ox.shape
        hj = np.empty((*shape, 2, 3))
        hj[..., 0, 0] = -np.broadcast_to(c, shape)
        hj[..., 0, 1] = -np.broadcast_to(s_, shape)
        hj[..., 1, 0] = np.broadcast_to(s_, shape)
        hj[..., 1, 1] = -np.broadcast_to(c, shape)
        hj[..., 0, 2] = oy
        hj[..., 1, 2] = -ox
        di = np.empty((*shape, 2, 2))
        di[..., 0, 0] = di[..., 1, 0] = f / oy_s
        di[..., 0, 1] = -xl_p / oy_s
        di[..., 1, 1] = -xr_p / oy_s
        j = np.einsum('hmij,hmjk->hmik', di, hj)
        s_mat = np.einsum('hmij,hjk,hmlk->hmil', j, c_imp, j)
        s_mat[..., 0, 0] += self.config.sigma_pixel**2
        s_mat[..., 1, 1] += self.config.sigma_pixel**2
        ex = c_i[None, :, 0] - xl_p
        ey = c_i[None, :, 1] - xr_p
        sa, sb, sd = s_mat[..., 0, 0], s_mat[..., 0, 1], s_mat[..., 1, 1]
        det = sa * sd - sb * sb
        with np.errstate(divide='ignore', invalid='ignore'):
            d2 = (sd * ex * ex - 2.0 * sb * ex * ey + sa * ey * ey) / det
        return np.where(front & (det > 0.0), d2, np.inf)

    def _support(
        self,
        pose: FloatArray,
        c_imp: FloatArray,
        c_i: FloatArray,
        c_l: FloatArray,
        return_d2: bool = False,
    ) -> FloatArray:
        """Which candidates are seen where ``pose`` puts their landmark (or the distances).

        In the image: the measured ``[x_l, x_r]`` against Eq. (11) from ``pose``, with the
        implied pose's covariance through Eq. (14) plus the pixel noise of Eq. (6).
        """
        c, s_ = math.cos(pose[2]), math.sin(pose[2])
        rel = c_l - pose[:2]
        ox = c * rel[:, 0] + s_ * rel[:, 1]  # Eq. (12)
        oy = -s_ * rel[:, 0] + c * rel[:, 1]
        a, f = self.rig.half_baseline, self.rig.focal_length
        with np.errstate(divide='ignore', invalid='ignore'):
            i_pred = np.stack([f * (ox + a) / oy, f * (ox - a) / oy], 1)  # Eq. (11)
        # dO/d[x, y, rho] (see camera_jacobian) and dI/dO, per candidate.
        h = np.empty((len(c_l), 2, 3))
        h[:, 0, 0], h[:, 0, 1] = -c, -s_
        h[:, 1, 0], h[:, 1, 1] = s_, -c
        h[:, 0, 2] = oy
        h[:, 1, 2] = -ox
        di = np.empty((len(c_l), 2, 2))
        di[:, 0, 0] = di[:, 1, 0] = f / oy
        di[:, 0, 1] = -f * (ox + a) / oy**2
        di[:, 1, 1] = -f * (ox - a) / oy**2
        j = np.einsum('nij,njk->nik', di, h)
        s_mat = np.einsum('nij,jk,nlk->nil', j, c_imp, j)
        s_mat[:, 0, 0] += self.config.sigma_pixel**2
        s_mat[:, 1, 1] += self.config.sigma_pixel**2
        d2 = _mahalanobis2(c_i - i_pred, s_mat)
        d2 = np.where(oy > 0.0, d2, np.inf)
        if return_d2:
            return d2
        return d2 <= self.config.gate_chi2
