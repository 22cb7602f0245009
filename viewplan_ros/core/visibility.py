"""Line of sight and occlusion in a known map of obstacle polygons (section 3.3, beyond it).

The paper calls a landmark visible when its whole predicted k-sigma image area lies inside both
images; it does not say what an obstacle between the camera and the landmark does. Two rules
here, on the polygons of the map (shapely 2, vectorised over every sight line at once):

* :meth:`Occluders.sight_blocked` (:meth:`Occluders.sight_blocked_from` for many origins): the
  *line of sight* from the camera to the landmark crosses an obstacle. The one rule of what an
  obstacle hides, for the landmark planner (``viewplan_ros.planning.landmarks``: which landmarks
  to look at) and for the detector (``viewplan_ros.perception.windows``: which to search and
  report, and which map edges can be mistaken for a landmark), so that the two agree on what is
  in sight by construction, not by convention.
* :meth:`Occluders.wedge_blocked` (the detector's reporting rule): an obstacle may hide the
  landmark *anywhere in its lateral uncertainty*: the sight line widened into a thin triangle
  whose half width at the landmark is given, the obstacles the landmark lies on left out
  (:meth:`Occluders.own_faces`).

The margins, and why each exists:

* :data:`SIGHT_STOP_SHORT`: a landmark lies *on* an obstacle's face (in the five evaluation maps
  every landmark is on a polygon boundary to 1e-9 m), so a sight line drawn to the landmark
  itself touches the face it lies on and would always be blocked. It stops this short: the face
  the landmark lies on does not hide it, an obstacle seen from behind does. Any margin well above
  rounding would do for that; the value also decides whether an obstacle that reaches the sight
  line within that distance of the landmark (a neighbouring polygon at a joint, a vertex grazed)
  hides it. Measured on a 0.1 m grid of free positions, sight lines under 8 m: 1 mm and 2 cm
  disagree on at most 14 of 107 382 lines (gap_field; 0 of 17 811 on corridor_8m), all lines
  grazing a vertex. The detector had 2 cm and the planner 1 mm before they shared this rule.
* :data:`SIGHT_MIN_RANGE`: the stop-short would reverse or empty a line shorter than itself; a
  landmark this close is never called hidden. The pan axis cannot come this close to a face in
  a legal state (the robot's half width, 0.25 m in every scenario, is a collision first), so
  this only keeps degenerate input harmless.
* :data:`WEDGE_STOP_FRACTION`: the wedge stops this fraction of the way to the landmark, so that
  at the landmark's end, where the triangle is widest, the surroundings the landmark stands in
  (the wall it is on and the pieces it meets, beyond the own-face test's
  :data:`OWN_FACE_TOLERANCE`) do not count as occluders in front of it. The detector's value
  from the start, not measured again here.
* :data:`OWN_FACE_TOLERANCE`: a landmark this close to an obstacle's boundary lies on that
  obstacle (left out of the wedge; the central sight line still tests it).

This module imports no other viewplan_ros layer.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon

from viewplan_ros.core.types import FloatArray

# [m] the sight line stops this short of the landmark: the face it lies on must not hide it
SIGHT_STOP_SHORT = 0.02
# [m] a landmark nearer than this to the camera is never hidden (the stop-short would reverse
# the sight line)
SIGHT_MIN_RANGE = 0.05
# the occlusion wedge reaches this fraction of the way to the landmark: its surroundings, at its
# own depth, do not hide it
WEDGE_STOP_FRACTION = 0.95
# [m] a landmark this close to an obstacle's boundary lies on that obstacle
OWN_FACE_TOLERANCE = 0.01


class Occluders:
    """The obstacles of a map, prepared once for the occlusion tests of the module docstring."""

    def __init__(self, obstacles: Sequence[Sequence[tuple[float, float]]]) -> None:
        self.polygons = [Polygon(p) for p in obstacles]
        self._array: NDArray[np.object_] = np.array(self.polygons, dtype=object)
        for poly in self._array:
            shapely.prepare(poly)
        self._union = shapely.union_all(self._array) if len(self.polygons) else None
        if self._union is not None:
            shapely.prepare(self._union)

    def own_faces(self, targets: FloatArray) -> NDArray[np.bool_]:
        """``(n, k)``: which of the ``k`` obstacles each of the ``n`` targets lies on (within
        :data:`OWN_FACE_TOLERANCE` of its boundary)."""
        pts = np.asarray(targets, dtype=float).reshape(-1, 2)
        out = np.zeros((len(pts), len(self.polygons)), dtype=bool)
        for i, p in enumerate(pts):
            for k, poly in enumerate(self.polygons):
                out[i, k] = poly.exterior.distance(Point(*p)) < OWN_FACE_TOLERANCE
        return out

    def sight_blocked(self, origin: FloatArray, targets: FloatArray) -> NDArray[np.bool_]:
        """``(n,)``: whether the line of sight from ``origin`` (its first two entries) to each
        of the ``(n, 2)`` targets, stopped :data:`SIGHT_STOP_SHORT` short, crosses an
        obstacle; never for a target nearer than :data:`SIGHT_MIN_RANGE`."""
        p = np.asarray(origin[:2], dtype=float).reshape(1, 2)
        row: NDArray[np.bool_] = self.sight_blocked_from(p, targets)[0]
        return row

    def sight_blocked_from(self, origins: FloatArray, targets: FloatArray) -> NDArray[np.bool_]:
        """``(m, n)``: :meth:`sight_blocked` from each of the ``(m, 2)`` origins to each of the
        ``(n, 2)`` targets, in one vectorised predicate."""
        org = np.asarray(origins, dtype=float).reshape(-1, 2)
        tgt = np.asarray(targets, dtype=float).reshape(-1, 2)
        if self._union is None or not len(org) or not len(tgt):
            return np.zeros((len(org), len(tgt)), dtype=bool)
        rel = tgt[None, :, :] - org[:, None, :]
        dist = np.hypot(rel[..., 0], rel[..., 1])
        far = dist >= SIGHT_MIN_RANGE
        safe = np.where(far, dist, 1.0)
        ends = tgt[None, :, :] - rel * (SIGHT_STOP_SHORT / safe)[..., None]
        starts = np.broadcast_to(org[:, None, :], ends.shape)
        lines = shapely.linestrings(np.stack([starts, ends], axis=2).reshape(-1, 2, 2))
        crossed = shapely.intersects(lines, self._union).reshape(far.shape)
        blocked: NDArray[np.bool_] = far & crossed
        return blocked

    def wedge_blocked(
        self,
        origin: FloatArray,
        targets: FloatArray,
        half: FloatArray,
        own: NDArray[np.bool_],
    ) -> NDArray[np.bool_]:
        """``(n,)``: whether an obstacle other than the target's own (``own``, ``(n, k)`` from
        :meth:`own_faces`) meets the triangle from ``origin`` to each target with half width
        ``half`` [m] at the target, both shrunk to :data:`WEDGE_STOP_FRACTION`."""
        targets = np.asarray(targets, dtype=float).reshape(-1, 2)
        n = len(targets)
        if self._union is None or n == 0:
            return np.zeros(n, dtype=bool)
        p = np.asarray(origin[:2], dtype=float)
        rel = targets - p
        dist = np.hypot(rel[:, 0], rel[:, 1])
        far = dist >= SIGHT_MIN_RANGE
        normal = np.stack([-rel[:, 1], rel[:, 0]], axis=1) / np.where(far, dist, 1.0)[:, None]
        tip = p + WEDGE_STOP_FRACTION * rel
        w = (WEDGE_STOP_FRACTION * np.maximum(half, 1e-6))[:, None] * normal
        tri = np.stack(
            [np.broadcast_to(p, tip.shape), tip + w, tip - w, np.broadcast_to(p, tip.shape)],
            axis=1,
        )
        triangles: NDArray[np.object_] = np.asarray(shapely.polygons(tri))
        hit = shapely.intersects(triangles[:, None], self._array[None, :])
        hit &= ~own
        blocked: NDArray[np.bool_] = far & hit.any(axis=1)
        return blocked
