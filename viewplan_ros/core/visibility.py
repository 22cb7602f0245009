"""Line of sight and occlusion in a known map of obstacle polygons (section 3.3, beyond it).

The paper calls a landmark visible when its whole predicted k-sigma image area lies inside both
images; it does not say what an obstacle between the camera and the landmark does. Two rules
here, on the polygons of the map (shapely 2, vectorised over every sight line at once):

* :meth:`Occluders.sight_blocked`: the *line of sight* from the camera to the landmark crosses
  an obstacle. A landmark lies *on* an obstacle's face, so the sight line stops
  :data:`SIGHT_STOP_SHORT` before it: the face it lies on does not hide it, while an obstacle
  seen from behind does. Landmarks nearer than :data:`SIGHT_MIN_RANGE` are never hidden (the
  stop-short would reverse the line).
* :meth:`Occluders.wedge_blocked`: an obstacle may hide the landmark *anywhere in its lateral
  uncertainty*: the sight line widened into a thin triangle whose half width at the landmark is
  given, stopped :data:`WEDGE_STOP_FRACTION` of the way, the obstacles the landmark lies on left
  out (:meth:`Occluders.own_faces`).

This module imports no other viewplan_ros layer.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon

FloatArray = NDArray[np.float64]

# [m] the sight line stops this short of the landmark: the landmark lies on a face, and the
# face must not hide its own landmark
SIGHT_STOP_SHORT = 0.02
# [m] a landmark nearer than this to the camera is never hidden
SIGHT_MIN_RANGE = 0.05
# the occlusion wedge reaches this fraction of the way to the landmark
WEDGE_STOP_FRACTION = 0.95
# [m] a landmark this close to an obstacle's boundary lies on that obstacle
OWN_FACE_TOLERANCE = 0.01


class Occluders:
    """The obstacles of a map, prepared once for the occlusion tests of the module docstring."""

    def __init__(self, obstacles: Sequence[Sequence[tuple[float, float]]]) -> None:
        self.polygons = [Polygon(p) for p in obstacles]
        self._array = np.array(self.polygons, dtype=object)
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
        obstacle."""
        targets = np.asarray(targets, dtype=float).reshape(-1, 2)
        n = len(targets)
        if self._union is None or n == 0:
            return np.zeros(n, dtype=bool)
        p = np.asarray(origin[:2], dtype=float)
        rel = targets - p
        dist = np.hypot(rel[:, 0], rel[:, 1])
        far = dist >= SIGHT_MIN_RANGE
        safe = np.where(far, dist, 1.0)
        ends = targets - rel * (SIGHT_STOP_SHORT / safe)[:, None]
        lines = shapely.linestrings(np.stack([np.broadcast_to(p, ends.shape), ends], axis=1))
        return far & shapely.intersects(lines, self._union)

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
        triangles = shapely.polygons(tri)
        hit = shapely.intersects(triangles[:, None], self._array[None, :])
        hit &= ~own
        return far & hit.any(axis=1)
