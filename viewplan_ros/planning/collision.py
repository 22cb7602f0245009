"""Collision queries against the obstacle regions of a planning map.

The regions are those of :class:`viewplan_ros.core.regions.PlanningMap`.

Every check of the planner (worst positions, swept region, end ring, recovery arcs, the re-join
manoeuvre's path) asks whether points or polylines touch an obstacle region, and the swept region
and end ring also whether one lies wholly inside them (:meth:`ObstacleIndex.areas_hold`). On maps
of a few components the prepared union of the regions answers (a quarter of the STRtree's time on
the shipped maps), on large ones the map's STRtree (measured: 4x faster for lines with 700
components); both answer the same predicate.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely import STRtree
from shapely.geometry import LineString

from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.types import FloatArray

# largest number of obstacle-region components queried as one prepared union (more: STRtree)
PREPARED_UNION_MAX = 64


class ObstacleIndex:
    """The obstacle regions of ``planning_map`` as a collision index (prepares them in place
    when they are queried as one union)."""

    def __init__(self, planning_map: PlanningMap) -> None:
        self.map = planning_map
        self._tree = planning_map.tree
        self.regions = planning_map.obstacle_regions
        self._prepared_union = 0 < len(planning_map.components) <= PREPARED_UNION_MAX
        if self._prepared_union:
            shapely.prepare(self.regions)
        # a point inside each component: a component that no boundary of an area touches lies
        # wholly inside the area or wholly outside it, and this point says which
        marks = [shapely.point_on_surface(c) for c in planning_map.components]
        self._marks = shapely.get_coordinates(marks).reshape(-1, 2)
        self._mark_tree = None if self._prepared_union or not marks else STRtree(marks)

    def points_collide(self, pts: FloatArray) -> NDArray[np.bool_]:
        """Which of the points (m, 2) lie in (or on) an obstacle region."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        out = np.zeros(len(pts), dtype=bool)
        if not len(self.map.components):
            return out
        if self._prepared_union:
            return shapely.intersects_xy(self.regions, pts[:, 0], pts[:, 1])
        hit = self._tree.query(shapely.points(pts), predicate='intersects')
        out[hit[0]] = True
        return out

    def lines_collide(self, *polylines: FloatArray) -> NDArray[np.bool_]:
        """Which polylines touch an obstacle region; each argument is an (m, n, 2) batch, the
        result is their concatenation."""
        batches = [p for p in polylines if len(p)]
        total = sum(len(p) for p in polylines)
        out = np.zeros(total, dtype=bool)
        if not batches or not len(self.map.components):
            return out
        geoms = np.concatenate([shapely.linestrings(p) for p in batches])
        if self._prepared_union:
            return shapely.intersects(self.regions, geoms)
        hit = self._tree.query(geoms, predicate='intersects')
        out[hit[0]] = True
        return out

    def areas_hold(self, *outlines: FloatArray) -> NDArray[np.bool_]:
        """Which closed outlines enclose the point kept inside some obstacle-region component;
        each argument is an (m, n, 2) batch of outlines (closed by joining the last point to the
        first), the result is their concatenation. With :meth:`lines_collide` on the same
        outlines it says which areas touch a region: a component that an outline does not touch
        lies wholly inside the area or wholly outside it, and its point says which."""
        batches = [p for p in outlines if len(p)]
        total = sum(len(p) for p in outlines)
        out = np.zeros(total, dtype=bool)
        if not batches or not len(self._marks):
            return out
        areas = np.concatenate([shapely.polygons(p) for p in batches])
        if self._mark_tree is None:
            inside = shapely.contains_xy(
                areas[:, None], self._marks[None, :, 0], self._marks[None, :, 1]
            )
            return np.asarray(inside.any(axis=1), dtype=bool)
        hit = self._mark_tree.query(areas, predicate='contains')
        out[hit[0]] = True
        return out

    def distance(self, polyline: FloatArray) -> float:
        """Smallest distance [m] of the polyline (m, 2) from the obstacle regions (0 if it
        touches one, ``inf`` on a map without regions)."""
        if not len(self.map.components):
            return math.inf
        return float(shapely.distance(self.regions, LineString(polyline)))
