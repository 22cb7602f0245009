"""Step 1 of the detector: the search windows and the visibility rules of section 3.3.

:class:`SearchWindows` holds one map as the detector's first step sees it (landmark positions
and extents, the obstacles' occlusion geometry, every vertical edge of the map) and answers,
at one :class:`~viewplan_ros.perception.detector.DetectorConfig`:

* :meth:`SearchWindows.regions`: the search window of every landmark that can be in both
  images and is not hidden at the predicted pose (Eq. 13, 14; :func:`segments.search_regions`),
  nearest first, with ``inside`` telling which the reporting rules let through (whole window in
  both images, no occluder within the lateral uncertainty, the corner rule, ``max_range``);
* :meth:`SearchWindows.visible_from`: the same reporting rules from another camera pose (step
  7: the pose a landmark pair implies);
* :meth:`SearchWindows.aliased`: whether another edge of the map falls in a window (step 6's
  single-landmark rule).

The line-of-sight and wedge geometry is :class:`viewplan_ros.core.visibility.Occluders`, shared
with the landmark planner; the corner geometry :mod:`viewplan_ros.core.corners`. Used by
:class:`viewplan_ros.perception.detector.SegmentDetector`; imports no rclpy.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core import stereo
from viewplan_ros.core.corners import CORNER_TOLERANCE, cameras, corner_faces, corner_unreliable
from viewplan_ros.core.stereo import StereoRig
from viewplan_ros.core.types import FloatArray
from viewplan_ros.core.visibility import Occluders
from viewplan_ros.perception.candidates import extent_tolerance
from viewplan_ros.perception.segments import ImageGeometry, SearchRegion, search_regions

if TYPE_CHECKING:  # the detector module imports this one
    from viewplan_ros.perception.detector import DetectorConfig, MapLandmark


class SearchWindows:
    """The map as step 1 of the detector sees it, at one detector configuration."""

    def __init__(
        self,
        landmarks: Sequence[MapLandmark],
        obstacles: Sequence[Sequence[tuple[float, float]]],
        rig: StereoRig,
        config: DetectorConfig,
    ) -> None:
        self.landmarks = list(landmarks)
        self.rig = rig
        self.config = config
        self._xy = np.array([lm.xy for lm in self.landmarks], dtype=float).reshape(-1, 2)
        self._z = np.array([(lm.z_min, lm.z_max) for lm in self.landmarks]).reshape(-1, 2)
        self._ids = [lm.id for lm in self.landmarks]
        # unit directions of the faces that meet at each corner landmark (from the vertex)
        self.corner_faces = corner_faces(
            {lm.id: [float(v) for v in lm.xy] for lm in self.landmarks}, obstacles
        )
        # the occlusion tests of section 3.3 (viewplan_ros.core.visibility), prepared once
        self._occluders = Occluders(obstacles)
        self._lm_index = {lm.id: i for i, lm in enumerate(self.landmarks)}
        # every vertical edge the map shows: landmarks and obstacle corners (see aliased)
        corners_xy = np.array([v for poly in obstacles for v in poly], dtype=float).reshape(-1, 2)
        self._edges = np.concatenate([self._xy, corners_xy]) if len(corners_xy) else self._xy
        # the obstacles each landmark lies on (their own faces never "occlude" them sideways)
        self._own_mask = self._occluders.own_faces(self._xy)

    def with_config(self, config: DetectorConfig) -> SearchWindows:
        """The same map (its arrays shared, not copied) at another configuration."""
        other = copy.copy(self)
        other.config = config
        return other

    # -- line of sight and occlusion --

    def occluded(self, x: FloatArray, landmark: MapLandmark) -> bool:
        """Whether an obstacle hides ``landmark`` from the camera at ``x`` (line of sight,
        :meth:`viewplan_ros.core.visibility.Occluders.sight_blocked`)."""
        return bool(self._occluders.sight_blocked(x, landmark.xy.reshape(1, 2))[0])

    def maybe_occluded(self, x: FloatArray, landmark: MapLandmark, region: SearchRegion) -> bool:
        """Whether an obstacle may hide ``landmark`` anywhere in its predicted uncertainty.

        The line of sight from the predicted camera position is widened into a thin triangle
        whose half width at the landmark is its 3-sigma lateral uncertainty (the search
        interval's half width, back-projected to the landmark's depth,
        :meth:`lateral_half`); the obstacles the landmark lies on are left out of this test
        (:meth:`occluded`, the central line of sight, checks them; call it first;
        :meth:`viewplan_ros.core.visibility.Occluders.wedge_blocked`). At the predicted pose
        alone a landmark next to an occluding edge looks visible, yet at the true pose an
        occluder's edge can stand in its search region -- the most common false association
        otherwise.
        """
        idx = np.array([self._lm_index[landmark.id]])
        return bool(self._wedge_blocked(x, idx, np.array([self.lateral_half(region)]))[0])

    def lateral_half(self, region: SearchRegion) -> float:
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
        faces = self.corner_faces.get(landmark.id)
        if not faces:
            return False
        view = float(x[2] + x[3])
        cams = cameras([float(v) for v in x[:2]], view, self.rig.half_baseline)
        return corner_unreliable(
            cams, [float(v) for v in landmark.xy], faces, self.config.corner_margin_deg
        )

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

    # -- the windows --

    def visible_from(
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
            half = np.array([self.lateral_half(r) if r is not None else 0.0 for r in found])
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
                half = np.array([self.lateral_half(regs[i]) for i in inside])
                for i in inside[self._wedge_blocked(x, inside, half)]:
                    regs[int(i)] = dataclasses.replace(regs[int(i)], inside=False)
        out: list[tuple[MapLandmark, SearchRegion]] = []
        for i in live:
            lm = self.landmarks[i]
            region = self.searched(lm, regs[i], x, geometry)
            if region is not None:
                out.append((lm, region))
        # The nearest ones only: far landmarks cost as much to search and say little (their
        # triangulation covariance grows with depth^2, Eq. 8).
        out.sort(key=lambda item: item[1].depth)
        return out[: cfg.max_landmarks]

    def searched(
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
        margin = int(math.ceil(2.0 * extent_tolerance(cfg, length))) + 2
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
