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
9. re-localises along the heading (``relocalise``, beyond the paper) when every search so far
   associated nothing: the prior split into heading slices, each searched as a prior of its
   own, and the pose they agree on searched once more (:mod:`viewplan_ros.perception.relocalise`;
   ``mode == 'relocalised'``).

Every triangulated pair is returned, associated (``landmark_id``) or not (``-1``).

The detector is this module's :class:`SegmentDetector`, a short orchestration of modules of one
step or two each: step 1, and the visibility rules step 7 applies again, in
:mod:`viewplan_ros.perception.windows` (:class:`~viewplan_ros.perception.windows.SearchWindows`,
on the line-of-sight geometry of :mod:`viewplan_ros.core.visibility`, the landmark planner's
too); steps 2-4 in :mod:`viewplan_ros.perception.pairs`; step 5 in
:mod:`viewplan_ros.perception.candidates`; step 6 in :mod:`viewplan_ros.perception.association`
(called from :meth:`SegmentDetector._associate`); step 7 in
:mod:`viewplan_ros.perception.report`. :meth:`SegmentDetector._detect` is steps 1-7;
:meth:`SegmentDetector.detect` adds steps 8 and 9 (step 9 in
:mod:`viewplan_ros.perception.relocalise`). The names callers imported from here before the
steps moved out (``implied_pose``, ``implied_poses``, ``camera_jacobian``, ``heading_state``,
``implied_cov``, ``PIECE_PX``) still are.

This module imports no rclpy and no message types.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core.chi2 import CHI2_3SIGMA_2DOF, CHI2_3SIGMA_3DOF
from viewplan_ros.core.corners import CORNER_TOLERANCE
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray
from viewplan_ros.perception.association import (
    AssociationParams,
    Triangulated,
    associate,
    camera_jacobian,
    implied_cov,
    implied_pose,
    implied_poses,
)
from viewplan_ros.perception.candidates import PIECE_PX, candidates
from viewplan_ros.perception.matching import MatchParams
from viewplan_ros.perception.pairs import extract_in_windows, window_pairs
from viewplan_ros.perception.relocalise import RelocaliseParams, relocalise
from viewplan_ros.perception.report import reported
from viewplan_ros.perception.segments import (
    ExtractionParams,
    ImageGeometry,
    SearchRegion,
    heading_state,
)
from viewplan_ros.perception.windows import SearchWindows

# Importable from here as before the steps moved out.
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
    outside the image and never searched, and the robot stood until declared stuck);
    ``relocalise``: step 9's slices and rules (``relocalise.RelocaliseParams``; None switches
    it off; see docs/detector.md, step 10).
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
    relocalise: RelocaliseParams | None = field(default_factory=RelocaliseParams)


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


def _unseen_in_view(
    lid: int,
    regions: list[tuple[MapLandmark, SearchRegion]],
    gated: dict[int, list[tuple[int, float]]],
) -> bool:
    """Whether a landmark other than ``lid`` that the reporting rules let through at the
    prediction (``inside``: whole window in both images, no occluder near its line of sight)
    and that is not a corner has no candidate at all: the prediction says it is plainly in
    view, and the image does not show it. A lone landmark is then not associated (step 8):
    the prediction that put both in view is wrong, and the edge found in the one window may
    be another landmark's. (open_hall, rendered perception, seed 0, run 505: 21 deg off after
    a turn, 3.5 sigma; landmarks 3 and 4 predicted wholly in view, the truth seeing 2 and 3;
    landmark 2's edge in 3's window was associated as 3 and fused, and the robot hit the
    wall.) In 450 rendered runs on open_hall, lab_13m and doorway_turn, 2 of 1040 lone
    landmarks associated met this rule."""
    return any(
        r.inside and not lm.corner and lm.id != lid and not gated.get(lm.id) for lm, r in regions
    )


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
        self.rig = rig
        self.camera_height = camera_height
        self.config = config or DetectorConfig()
        # step 1's windows and the visibility rules of section 3.3, at this configuration
        self._windows = SearchWindows(self.landmarks, obstacles, rig, self.config)
        # unit directions of the faces that meet at each corner landmark (from the vertex)
        self._corner_faces = self._windows.corner_faces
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
            self._wide._windows = self._windows.with_config(self._wide.config)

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

    # -- the visibility rules of step 1 (perception.windows; the geometry: core.visibility) --

    def occluded(self, x: FloatArray, landmark: MapLandmark) -> bool:
        """Whether an obstacle hides ``landmark`` at ``x`` (:meth:`SearchWindows.occluded`)."""
        return self._windows.occluded(x, landmark)

    def maybe_occluded(self, x: FloatArray, landmark: MapLandmark, region: SearchRegion) -> bool:
        """Whether an obstacle may hide ``landmark`` anywhere in its predicted uncertainty
        (:meth:`SearchWindows.maybe_occluded`)."""
        return self._windows.maybe_occluded(x, landmark, region)

    def corner_unreliable(self, x: FloatArray, landmark: MapLandmark) -> bool:
        """Whether the two cameras may see a corner landmark differently
        (:meth:`SearchWindows.corner_unreliable`)."""
        return self._windows.corner_unreliable(x, landmark)

    def aliased(self, x: FloatArray, landmark: MapLandmark, region: SearchRegion) -> bool:
        """Whether another vertical edge of the map is predicted inside ``landmark``'s search
        window (:meth:`SearchWindows.aliased`)."""
        return self._windows.aliased(x, landmark, region)

    def regions(
        self, x: FloatArray, cov: FloatArray, geometry: ImageGeometry
    ) -> list[tuple[MapLandmark, SearchRegion]]:
        """Step 1: search regions of the landmarks that can be seen from the predicted pose,
        nearest first, with ``inside`` telling which the reporting rules let through
        (:meth:`SearchWindows.regions`)."""
        return self._windows.regions(x, cov, geometry)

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
        or one landmark while several were searched, then step 9, the re-localisation, when
        nothing is associated still."""
        result = self._detect(left, right, x, cov, geometry)
        wide = self._wide
        if wide is not None and (
            result.mode == 'none' or (result.mode == 'single' and len(result.regions) > 1)
        ):
            again = wide._detect(left, right, x, cov, geometry)
            if again.mode == 'pair' and again.support >= self.config.wide_support:
                again.mode = 'wide'
                return again
        reloc = self.config.relocalise
        if reloc is not None and wide is not None and not result.associated:
            found, disagreed = relocalise(
                lambda xs, cs: self._detect(left, right, xs, cs, geometry),
                np.asarray(x, dtype=float),
                np.asarray(cov, dtype=float),
                reloc,
            )
            result.ambiguous += disagreed
            if found is not None and found.associated:
                found.mode = 'relocalised'
                return found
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
        cfg = self.config
        x = np.asarray(x, dtype=float)
        cov = np.asarray(cov, dtype=float)
        if geometry is None:
            geometry = ImageGeometry.centred(left.shape[1], left.shape[0], self.camera_height)
        regions = self.regions(x, cov, geometry)  # 1
        result = DetectionResult(detections=[], regions=[r for _, r in regions])
        if not regions:
            return result
        segs_l, segs_r = extract_in_windows(left, right, regions, cfg.extraction)  # 2
        result.segments_left, result.segments_right = len(segs_l), len(segs_r)
        pairs, cands = window_pairs(
            segs_l, segs_r, regions, geometry, self.rig, cfg.matching, cfg.sigma_pixel
        )  # 3, 4
        result.pairs = len(pairs)
        found = candidates(x, cov, pairs, cands, regions, geometry, self.rig, cfg)  # 5
        result.candidates = found.count
        result.rejected_gate = found.rejected_gate
        result.rejected_extent = found.rejected_extent
        gated, windowed = found.gated, found.windowed
        assignment = self._associate(x, cov, pairs, gated, windowed, regions, result)  # 6
        assignment, result.reported = reported(
            assignment, x, regions, geometry, result, self._windows
        )  # 7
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
            if self.aliased(x, lm, region) or _unseen_in_view(lid, regions, gated):
                result.ambiguous += 1
                result.mode = 'none'
                assignment = {}
        return assignment
