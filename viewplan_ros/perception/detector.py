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
   (see :func:`viewplan_ros.perception.association.associate`): with evenly spaced landmarks
   in view the closest pair is not always the right one. The other visible landmarks then take
   their nearest candidate as predicted from the chosen pose. If only one landmark is predicted
   in view (the paper's "single landmark given"), or only one landmark is left with candidates
   after the checks above, it takes the segment nearest (Mahalanobis, in the image) to its
   predicted position. With several in view and no pair passing, nothing is associated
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

:meth:`SegmentDetector._detect` is steps 1-7, one method each (:meth:`~SegmentDetector.regions`,
``_extract``, ``_match``, ``_candidates``, ``_associate``, ``_report``);
:meth:`SegmentDetector.detect` adds step 8. The association of step 6 lives in
:mod:`viewplan_ros.perception.association`, the occlusion geometry of step 1 in
:mod:`viewplan_ros.core.visibility`; the names they export that callers imported from here
before (``implied_pose``, ``implied_poses``, ``camera_jacobian``, ``heading_state``) still are.

This module imports no rclpy and no message types.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core import stereo
from viewplan_ros.core.chi2 import CHI2_3SIGMA_2DOF, CHI2_3SIGMA_3DOF
from viewplan_ros.core.corners import CORNER_TOLERANCE, cameras, corner_faces, corner_unreliable
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray
from viewplan_ros.core.visibility import Occluders
from viewplan_ros.perception.association import (
    AssociationParams,
    Triangulated,
    associate,
    camera_jacobian,
    heading_state,
    implied_cov,
    implied_pose,
    implied_poses,
)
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

# Importable from here as before the association and the occlusion geometry moved out.
__all__ = [
    'CHI2_3SIGMA_2DOF',
    'CHI2_3SIGMA_3DOF',
    'PIECE_PX',
    'Detection',
    'DetectionResult',
    'DetectorConfig',
    'MapLandmark',
    'SegmentDetector',
    'camera_jacobian',
    'heading_state',
    'implied_cov',
    'implied_pose',
    'implied_poses',
]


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


# --- helpers ---------------------------------------------------------------------------------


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
        # unit directions of the faces that meet at each corner landmark (from the vertex)
        self._corner_faces = corner_faces({lm.id: lm.xy for lm in self.landmarks}, obstacles)
        # the occlusion tests of section 3.3 (viewplan_ros.core.visibility), prepared once
        self._occluders = Occluders(obstacles)
        self._lm_index = {lm.id: i for i, lm in enumerate(self.landmarks)}
        # every vertical edge the map shows: landmarks and obstacle corners (see aliased)
        corners_xy = np.array([v for poly in obstacles for v in poly], dtype=float).reshape(-1, 2)
        self._edges = np.concatenate([self._xy, corners_xy]) if len(corners_xy) else self._xy
        # the obstacles each landmark lies on (their own faces never "occlude" them sideways)
        self._own_mask = self._occluders.own_faces(self._xy)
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
        cls, scenario: Scenario, config: DetectorConfig | None = None
    ) -> SegmentDetector:
        """A detector for a :class:`viewplan_ros.core.scenario.Scenario`."""
        vertices = np.array(
            [v for poly in scenario.obstacles for v in poly],
            dtype=float,
        ).reshape(-1, 2)
        lms = []
        for lm in scenario.landmarks:
            xy = np.array([lm.x, lm.y])
            corner = (
                bool(len(vertices))
                and float(np.min(np.hypot(*(vertices - xy).T))) <= CORNER_TOLERANCE
            )
            lms.append(MapLandmark(lm.id, xy, lm.z_min, lm.z_max, corner))
        cam = scenario.camera
        return cls(lms, scenario.obstacles, cam.rig, cam.height, config)

    # -- the visibility rules of step 1 (section 3.3; the geometry: core.visibility) --

    def occluded(self, x: FloatArray, landmark: MapLandmark) -> bool:
        """Whether an obstacle hides ``landmark`` from the camera at ``x`` (line of sight,
        :meth:`viewplan_ros.core.visibility.Occluders.sight_blocked`)."""
        return bool(self._occluders.sight_blocked(x, landmark.xy.reshape(1, 2))[0])

    def maybe_occluded(self, x: FloatArray, landmark: MapLandmark, region: SearchRegion) -> bool:
        """Whether an obstacle may hide ``landmark`` anywhere in its predicted uncertainty.

        The line of sight from the predicted camera position is widened into a thin triangle
        whose half width at the landmark is its 3-sigma lateral uncertainty (the search
        interval's half width, back-projected to the landmark's depth,
        :meth:`_lateral_half`); the obstacles the landmark lies on are left out of this test
        (:meth:`occluded`, the central line of sight, checks them; call it first;
        :meth:`viewplan_ros.core.visibility.Occluders.wedge_blocked`). At the predicted pose
        alone a landmark next to an occluding edge looks visible, yet at the true pose an
        occluder's edge can stand in its search region -- the most common false association
        otherwise.
        """
        idx = np.array([self._lm_index[landmark.id]])
        return bool(self._wedge_blocked(x, idx, np.array([self._lateral_half(region)]))[0])

    def _lateral_half(self, region: SearchRegion) -> float:
        """The search interval's half width back-projected to the landmark's depth [m]."""
        sigma_px = math.sqrt(max(float(region.cov[0, 0]), float(region.cov[1, 1])))
        return self.config.region_sigma * sigma_px * region.depth / self.rig.focal_length

    def _wedge_blocked(
        self, x: FloatArray, idx: NDArray[np.int_], half: FloatArray
    ) -> NDArray[np.bool_]:
        """:meth:`maybe_occluded` for the landmarks ``idx`` with lateral half widths ``half``."""
        return self._occluders.wedge_blocked(x, self._xy[idx], half, self._own_mask[idx])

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
        return bool((~self._occluders.sight_blocked(x, pts[near])).any())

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
            ok &= ~self._occluders.sight_blocked(x4, self._xy[idx])
            half = np.array([self._lateral_half(r) if r is not None else 0.0 for r in found])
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
        """Step 1: search regions of the landmarks that can be seen from the predicted pose,
        nearest first, with ``inside`` telling which the reporting rules let through."""
        cfg = self.config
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
            blocked = self._occluders.sight_blocked(x, self._xy[live])
            live = [i for i, b in zip(live, blocked, strict=True) if not b]
            inside = np.array([i for i in live if regs[i].inside], dtype=int)
            if len(inside):
                half = np.array([self._lateral_half(regs[i]) for i in inside])
                for i in inside[self._wedge_blocked(x, inside, half)]:
                    regs[int(i)] = dataclasses.replace(regs[int(i)], inside=False)
        out: list[tuple[MapLandmark, SearchRegion]] = []
        for i in live:
            lm = self.landmarks[i]
            region = self._searched(lm, regs[i], x, geometry)
            if region is not None:
                out.append((lm, region))
        # The nearest ones only: far landmarks cost as much to search and say little (their
        # triangulation covariance grows with depth^2, Eq. 8).
        out.sort(key=lambda item: item[1].depth)
        return out[: cfg.max_landmarks]

    def _searched(
        self, lm: MapLandmark, region: SearchRegion, x: FloatArray, geometry: ImageGeometry
    ) -> SearchRegion | None:
        """``region`` as :meth:`regions` searches it (rows widened, ``inside`` with the range
        and corner rules), or None if it is not searched at all."""
        cfg = self.config
        f = self.rig.focal_length
        # Searched but not reported: an obstacle within the lateral uncertainty (regions), a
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
            return None
        return region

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
        """Detections in one rectified pair, given the predicted pose ``x`` and its ``cov``:
        steps 1-7 (:meth:`_detect`), then step 8, the wide search, when they associated nothing
        or one landmark while several were searched."""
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
        """Steps 1-7 of the module docstring at this detector's configuration."""
        if left.shape != right.shape or left.ndim != 2:
            raise ValueError(f'expected two equal 2-D images, got {left.shape} and {right.shape}')
        x = np.asarray(x, dtype=float)
        cov = np.asarray(cov, dtype=float)
        if geometry is None:
            geometry = ImageGeometry.centred(left.shape[1], left.shape[0], self.camera_height)
        regions = self.regions(x, cov, geometry)  # 1
        result = DetectionResult(detections=[], regions=[r for _, r in regions])
        if not regions:
            return result
        segs_l, segs_r = self._extract(left, right, regions, result)  # 2
        pairs, cands = self._match(segs_l, segs_r, regions, geometry)  # 3, 4
        result.pairs = len(pairs)
        gated, windowed = self._candidates(pairs, cands, regions, geometry, result)  # 5
        assignment = self._associate(x, cov, pairs, gated, windowed, regions, result)  # 6
        assignment = self._report(assignment, x, regions, geometry, result)  # 7
        result.detections = [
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
            for idx, pr in enumerate(pairs)
        ]
        return result

    def _extract(
        self,
        left: NDArray[np.uint8],
        right: NDArray[np.uint8],
        regions: list[tuple[MapLandmark, SearchRegion]],
        result: DetectionResult,
    ) -> tuple[list[Segment], list[Segment]]:
        """Step 2: one extraction per image over the union of the windows; each region then
        takes the segments inside its columns that overlap its rows (:meth:`_match`)."""
        cfg = self.config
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
        return all_l, all_r

    def _match(
        self,
        all_l: list[Segment],
        all_r: list[Segment],
        regions: list[tuple[MapLandmark, SearchRegion]],
        geometry: ImageGeometry,
    ) -> tuple[list[Triangulated], dict[int, list[int]]]:
        """Steps 3 and 4: match the segments of each window inside its disparity interval and
        triangulate every pair once. Returns the pairs and, per landmark id, the indices of the
        pairs matched in its window."""
        cfg = self.config
        pairs: list[Triangulated] = []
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
        return pairs, cands

    def _candidates(
        self,
        pairs: list[Triangulated],
        cands: dict[int, list[int]],
        regions: list[tuple[MapLandmark, SearchRegion]],
        geometry: ImageGeometry,
        result: DetectionResult,
    ) -> tuple[dict[int, list[tuple[int, float]]], dict[int, list[int]]]:
        """Step 5: candidates per landmark, gated in the image against Eq. (13), (14), and
        checked against the landmark's extent. Returns, per landmark id with candidates, the
        gated ones ``(pair index, squared image distance)`` and every extent-checked pair of
        its window (the support of step 6: the right hypothesis moves the others' predicted
        columns, often out of the gates drawn around the wrong prediction)."""
        cfg = self.config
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
        windowed = {
            lid: [
                idx
                for idx in cands.get(lid, [])
                if any(idx == g for g, _ in gated[lid])
                or self._extent_ok(pairs[idx], by_id[lid], geometry, pairs)
            ]
            for lid in gated
        }
        return gated, windowed

    def _associate(
        self,
        x: FloatArray,
        cov: FloatArray,
        pairs: list[Triangulated],
        gated: dict[int, list[tuple[int, float]]],
        windowed: dict[int, list[int]],
        regions: list[tuple[MapLandmark, SearchRegion]],
        result: DetectionResult,
    ) -> dict[int, int]:
        """Step 6 (:func:`viewplan_ros.perception.association.associate`); pair index ->
        landmark id. A single landmark another edge of the map could be (:meth:`aliased`) is
        not associated."""
        cfg = self.config
        # The paper's single-landmark rule applies when one landmark is left with candidates,
        # not only when one was searched: near a wall end the other landmark of the pair is
        # often a corner the two cameras see differently, or out of the image, and the landmark
        # still in view must not be thrown away with it.
        single_given = (len(regions) == 1 or len(gated) == 1) and not cfg.pairs_only
        p_hat, cov3 = heading_state(x, cov)
        params = AssociationParams(
            gate_chi2=cfg.gate_chi2,
            pair_gate_chi2=cfg.pair_gate_chi2,
            sigma_pixel=cfg.sigma_pixel,
            pair_landmarks=cfg.pair_landmarks,
            min_pair_separation=cfg.min_pair_separation,
            single_fallback=cfg.single_fallback,
        )
        positions = {lm.id: lm.xy for lm, _ in regions}
        found = associate(
            pairs, gated, positions, p_hat, cov3, self.rig, params, single_given, windowed
        )
        result.mode = found.mode
        result.pair_landmarks = found.pair_landmarks
        result.implied_pose = found.implied_pose
        result.implied_cov = found.implied_cov
        result.support = found.support
        result.rejected_pairs += found.rejected_pairs
        result.ambiguous += found.ambiguous
        result.ambiguous_pairs += found.ambiguous_pairs
        assignment = found.assignment
        if result.mode == 'single':
            (lid,) = set(assignment.values())
            lm, region = {lm.id: (lm, r) for lm, r in regions}[lid]
            if self.aliased(x, lm, region):
                result.ambiguous += 1
                result.mode = 'none'
                assignment = {}
        return assignment

    def _report(
        self,
        assignment: dict[int, int],
        x: FloatArray,
        regions: list[tuple[MapLandmark, SearchRegion]],
        geometry: ImageGeometry,
        result: DetectionResult,
    ) -> dict[int, int]:
        """Step 7: the associations the reporting rules let through (``result.reported``)."""
        cfg = self.config
        if cfg.associate_border:
            result.reported = sorted(r.landmark_id for _, r in regions)
            return assignment
        by_id = {lm.id: lm for lm, _ in regions}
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
        return kept

    def _triangulated(self, sp: SegmentPair, xl: float, xr: float) -> Triangulated | None:
        image = np.array([xl, xr])
        if not xl - xr > 0.0:
            return None
        o = stereo.triangulate(image, self.rig)  # Eq. (5)
        cov = stereo.triangulation_covariance(image, self.rig, self.config.sigma_pixel)  # Eq. (8)
        return Triangulated(sp, o, cov, xl, xr)

    def _extent_ok(
        self,
        pr: Triangulated,
        lm: MapLandmark,
        geometry: ImageGeometry,
        pairs: list[Triangulated] | None = None,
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
