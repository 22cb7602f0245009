"""Obstacle regions, enlarged obstacle regions and narrow spaces of a known map (section 3.1).

* An *obstacle region* is an obstacle grown by the robot's half width: the robot's reference
  point (the front wheel, the pan axis) touching it means a collision.
* The *safety margin* is the largest lateral deviation from the trajectory that the robot can
  reach while it moves ``s_max`` between two viewpoints (see :func:`safety_margin`).
* An *enlarged obstacle region* is an obstacle region grown further by the safety margin.
* A *narrow space* is where two enlarged obstacle regions overlap; everything else is *open*.

"Two regions" means the regions of two obstacles *as drawn in the scenario* that do not touch
each other: every polygon is one obstacle, and the overlap of the enlarged regions of two
touching polygons (two wall pieces meeting at a corner, a fence standing on a wall) is not a
narrow space, or every joint of a wall drawn as several rectangles would be one. Separate
polygons that merely come close (a door between two wall pieces, a gap in a fence) do make a
narrow space. A single concave polygon folded back on itself (a U drawn as one polygon) yields
no narrow space inside the U; draw its arms as separate polygons when that matters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union
from shapely.strtree import STRtree

from viewplan_ros.core.motion import MotionNoise, predict, worst_positions
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.types import FloatArray

# Points per quarter circle when shapely rounds a buffered corner: 8 keeps the chord error of a
# 0.6 m corner radius under 6 mm while keeping the polygons small for the visibility graph.
BUFFER_QUAD_SEGS = 8


def safety_margin(noise: MotionNoise, wheelbase: float, k: float = 3.0) -> float:
    """The safety margin of section 3.1: the k-sigma lateral deviation after one step of s_max.

    Derivation. The robot starts on the trajectory with no uncertainty (``Sigma_0 = 0``) and
    executes the longest step the planner allows, ``U = [s_max, 0, 0]`` (straight ahead). Eq. (3)
    gives ``Sigma_1 = F_U Sigma_U F_U^T`` with Eq. (4) evaluated at ``s = s_max``:
    ``Sigma_U = diag(sigma_s^2, sigma_lambda^2, sigma_psi^2)``. At ``lambda = 0`` the chord form
    of Eq. (1) gives ``dx/ds = 1`` (along the trajectory) and
    ``dy/dlambda = s_max (1 + s_max / (2 d))`` (the steering error turns both the chord and the
    body), so the lateral standard deviation is ``s_max (1 + s_max / (2 d)) sigma_lambda``. The
    maximum deviation from the trajectory is the extreme point of the k-sigma ellipse
    (``X^T Sigma^-1 X = k^2``) along the trajectory's normal, i.e. the worst position of
    section 3.2.1 (:func:`~viewplan_ros.core.motion.worst_positions`); its lateral offset is
    ``k sqrt(n^T Sigma n)``. We compute it numerically through
    :func:`~viewplan_ros.core.motion.predict` so that the margin stays consistent with the motion
    model the planner uses.

    For the paper's setting (s_max = 1 m, d = 0.5 m, sigma_lambda = 3 deg, k = 3) this is
    ``3 * 2 * 0.0524 = 0.314 m``; sigma_s only stretches the ellipse along the trajectory.
    """
    x0 = np.zeros(4)
    cov0 = np.zeros((4, 4))
    u = np.array([noise.s_max, 0.0, 0.0])
    mean, cov = predict(x0, cov0, u, wheelbase, noise)  # Eq. (3), (4) at s = s_max
    left, _ = worst_positions(mean[:2], cov[:2, :2], float(mean[2]), k)
    normal = np.array([-math.sin(mean[2]), math.cos(mean[2])])
    return float(abs((left - mean[:2]) @ normal))


def turning_radius(wheelbase: float, max_steering: float) -> float:
    """Smallest radius of the front wheel's path, ``d / sin(lambda_max)`` [m] (Eq. 1)."""
    return wheelbase / math.sin(max_steering)


def _polygons(geom: BaseGeometry) -> list[Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    if isinstance(geom, MultiPolygon):
        return list(geom.geoms)
    return [g for g in getattr(geom, 'geoms', []) if isinstance(g, Polygon) and not g.is_empty]


@dataclass
class PlanningMap:
    """The region geometry of section 3.1 for one scenario, with fast collision queries.

    Attributes:
        obstacle_regions: union of all obstacle regions (shapely geometry).
        pieces: the obstacle region of each scenario obstacle, in file order.
        touching: index pairs (i < j) of obstacles whose polygons touch or overlap.
        components: the connected parts of ``obstacle_regions``.
        enlarged: one enlarged obstacle region per component.
        enlarged_regions: union of the enlarged obstacle regions.
        narrow_space: union of the pairwise overlaps of the enlarged regions of obstacles that do
            not touch, minus the obstacle regions.
        forbidden: enlarged regions outside narrow space: where an open-space trajectory must
            not go.
        safety_margin: [m], see :func:`safety_margin`.
        turning_radius: [m], see :func:`turning_radius`.
        tree: STRtree over ``components`` (query it with shapely geometries).
    """

    scenario: Scenario
    safety_margin: float
    turning_radius: float
    obstacle_regions: BaseGeometry
    pieces: tuple[Polygon, ...]
    touching: frozenset[tuple[int, int]]
    components: tuple[Polygon, ...]
    enlarged: tuple[Polygon, ...]
    enlarged_regions: BaseGeometry
    narrow_space: BaseGeometry
    forbidden: BaseGeometry
    tree: STRtree = field(repr=False)

    @classmethod
    def from_scenario(cls, scenario: Scenario, margin: float | None = None) -> PlanningMap:
        """Build the regions; ``margin`` overrides the derived safety margin (for tests)."""
        robot = scenario.robot
        if margin is None:
            margin = safety_margin(scenario.motion_noise, robot.wheelbase)
        raw = scenario.obstacle_polygons()
        regions = [p.buffer(robot.half_width, quad_segs=BUFFER_QUAD_SEGS) for p in raw]
        union = unary_union(regions) if regions else Polygon()
        components = tuple(_polygons(union))
        enlarged = tuple(c.buffer(margin, quad_segs=BUFFER_QUAD_SEGS) for c in components)
        enlarged_union = unary_union(enlarged) if enlarged else Polygon()
        piece_enlarged = [r.buffer(margin, quad_segs=BUFFER_QUAD_SEGS) for r in regions]
        touching: set[tuple[int, int]] = set()
        overlaps: list[BaseGeometry] = []
        if len(raw) > 1:
            rtree = STRtree(raw)
            for i, j in zip(*rtree.query(raw, predicate='intersects'), strict=True):
                if i < j:
                    touching.add((int(i), int(j)))
            etree = STRtree(piece_enlarged)
            for i, e in enumerate(piece_enlarged):
                for j in etree.query(e, predicate='intersects'):
                    j = int(j)
                    if j > i and (i, j) not in touching:
                        inter = e.intersection(piece_enlarged[j])
                        if inter.area > 1e-9:
                            overlaps.append(inter)
        narrow = unary_union(overlaps) if overlaps else Polygon()
        if not narrow.is_empty:
            # overlaps of enlarged regions include parts of the obstacle regions themselves;
            # narrow space is free space only
            narrow = unary_union(_polygons(narrow.difference(union)))
        forbidden = enlarged_union.difference(narrow) if not narrow.is_empty else enlarged_union
        for g in (union, enlarged_union, narrow, forbidden):
            shapely.prepare(g)
        return cls(
            scenario=scenario,
            safety_margin=float(margin),
            turning_radius=turning_radius(robot.wheelbase, robot.max_steering),
            obstacle_regions=union,
            pieces=tuple(regions),
            touching=frozenset(touching),
            components=components,
            enlarged=enlarged,
            enlarged_regions=enlarged_union,
            narrow_space=narrow,
            forbidden=forbidden,
            tree=STRtree(list(components)),
        )

    def collides(self, geom: BaseGeometry) -> bool:
        """True if ``geom`` (a point, a line, a polygon) touches any obstacle region."""
        return bool(self.obstacle_regions.intersects(geom))

    def collides_xy(self, p: FloatArray | tuple[float, float]) -> bool:
        """True if the point ``p`` lies in (or on) an obstacle region."""
        if self.obstacle_regions.is_empty:
            return False
        return bool(shapely.intersects_xy(self.obstacle_regions, float(p[0]), float(p[1])))

    def collides_xy_many(self, pts: FloatArray) -> NDArray[np.bool_]:
        """Vectorised :meth:`collides_xy` for an (n, 2) array of points."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        if self.obstacle_regions.is_empty:
            return np.zeros(len(pts), dtype=bool)
        return shapely.intersects_xy(self.obstacle_regions, pts[:, 0], pts[:, 1])

    def clearance(self, p: FloatArray | tuple[float, float]) -> float:
        """Distance [m] from point ``p`` to the nearest obstacle region; 0 inside one."""
        if self.obstacle_regions.is_empty:
            return math.inf
        return float(self.obstacle_regions.distance(Point(float(p[0]), float(p[1]))))

    def clearance_many(self, pts: FloatArray) -> FloatArray:
        """Vectorised :meth:`clearance` for an (n, 2) array of points."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        if self.obstacle_regions.is_empty:
            return np.full(len(pts), math.inf)
        return np.asarray(shapely.distance(self.obstacle_regions, shapely.points(pts)), np.float64)

    def in_narrow(self, pts: FloatArray) -> NDArray[np.bool_]:
        """Which of the (n, 2) points lie in narrow space."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        if self.narrow_space.is_empty:
            return np.zeros(len(pts), dtype=bool)
        return shapely.contains_xy(self.narrow_space, pts[:, 0], pts[:, 1])

    def piece_distances(self, pts: FloatArray) -> FloatArray:
        """(n, m) distances from each of n points to each of the m obstacles' regions."""
        xy = np.asarray(pts, dtype=float).reshape(-1, 2)
        if not self.pieces:
            return np.zeros((len(xy), 0))
        points = shapely.points(xy)
        return np.stack([shapely.distance(c, points) for c in self.pieces], axis=1)

    def sides(self, pts: FloatArray) -> FloatArray:
        """(n, 2) distances to the nearest obstacle region and to the nearest one that does not
        touch it: the two sides of a narrow space (equal on its medial axis)."""
        d = self.piece_distances(pts)
        out = np.full((len(d), 2), math.inf)
        for k, row in enumerate(d):
            if len(row) == 0:
                continue
            i = int(np.argmin(row))
            out[k, 0] = row[i]
            others = [
                row[j]
                for j in range(len(row))
                if j != i and (min(i, j), max(i, j)) not in self.touching
            ]
            if others:
                out[k, 1] = min(others)
        return out
