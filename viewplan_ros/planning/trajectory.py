"""The target trajectory of section 3.1: straight lines and circular arcs, tangent-continuous.

:class:`TargetTrajectory` is what the on-line viewpoint planner (section 3.2) queries: point,
tangent and curvature at arc length ``s``, projection of a point onto the trajectory, and whether a
span of it lies in narrow space. :func:`plan_target_trajectory` builds one from a scenario (see
its docstring for the construction). The region geometry lives in :mod:`viewplan_ros.core.regions`
(:class:`~viewplan_ros.core.regions.PlanningMap`, re-exported here).

Conventions: headings in radians, counter-clockwise from the map's x axis; curvature and lateral
offsets are positive to the left of the direction of travel.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
import shapely
import shapely.ops
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import QhullError, Voronoi
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from viewplan_ros.core.angles import wrap_angle
from viewplan_ros.core.errors import PlanningError, ScenarioError
from viewplan_ros.core.regions import PlanningMap, _polygons, safety_margin, turning_radius
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.types import FloatArray

__all__ = [
    'Arc',
    'Line',
    'PlanningMap',
    'TargetTrajectory',
    'plan_target_trajectory',
    'safety_margin',
    'turning_radius',
]


_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Line:
    """A straight segment from ``start`` [m] along ``heading`` [rad] for ``length`` [m]."""

    start: tuple[float, float]
    heading: float
    length: float

    @property
    def curvature(self) -> float:
        return 0.0

    def end(self) -> tuple[float, float]:
        p = self.point(self.length)
        return (p[0], p[1])

    def point(self, u: float) -> FloatArray:
        """Point at arc length ``u`` from the segment's start."""
        return np.array(
            [
                self.start[0] + u * math.cos(self.heading),
                self.start[1] + u * math.sin(self.heading),
            ]
        )

    def tangent(self, u: float) -> float:
        return self.heading

    def end_heading(self) -> float:
        return self.heading


@dataclass(frozen=True)
class Arc:
    """A circular arc from ``start`` [m] with initial ``heading`` [rad], ``radius`` > 0 [m],
    ``turn`` +1 (left, counter-clockwise) or -1 (right), and arc ``length`` [m]."""

    start: tuple[float, float]
    heading: float
    radius: float
    turn: int
    length: float

    @property
    def curvature(self) -> float:
        return self.turn / self.radius

    @property
    def center(self) -> FloatArray:
        r = self.turn * self.radius
        return np.array(
            [
                self.start[0] - r * math.sin(self.heading),
                self.start[1] + r * math.cos(self.heading),
            ]
        )

    def end(self) -> tuple[float, float]:
        p = self.point(self.length)
        return (p[0], p[1])

    def point(self, u: float) -> FloatArray:
        """Point at arc length ``u`` from the arc's start."""
        h = self.heading + self.turn * u / self.radius
        r = self.turn * self.radius
        c = self.center
        return np.array([c[0] + r * math.sin(h), c[1] - r * math.cos(h)])

    def tangent(self, u: float) -> float:
        return self.heading + self.turn * u / self.radius

    def end_heading(self) -> float:
        return self.tangent(self.length)


Segment = Line | Arc


class TargetTrajectory:
    """A tangent-continuous chain of :class:`Line` and :class:`Arc` segments.

    Queries take the arc length ``s`` [m] from the start, clamped to ``[0, length]``. Headings are
    continuous along the trajectory (not wrapped), so ``tangent`` can be differenced directly.
    """

    def __init__(
        self,
        segments: tuple[Segment, ...] | list[Segment],
        narrow_spans: tuple[tuple[float, float], ...] = (),
    ) -> None:
        segs = tuple(seg for seg in segments if seg.length > 0.0)
        if not segs:
            raise ValueError('a trajectory needs at least one segment of positive length')
        self.segments: tuple[Segment, ...] = segs
        self._s0 = [0.0]
        for seg in segs:
            self._s0.append(self._s0[-1] + seg.length)
        self.length: float = self._s0[-1]
        self.narrow_spans: tuple[tuple[float, float], ...] = tuple(
            (float(a), float(b)) for a, b in narrow_spans
        )
        self._build_projection_arrays()

    # --- construction helpers ---------------------------------------------------------------

    @classmethod
    def straight(
        cls, start: FloatArray | tuple[float, float], goal: FloatArray | tuple[float, float]
    ) -> TargetTrajectory:
        """A single :class:`Line` from ``start`` to ``goal`` (for tests and trivial maps)."""
        a = np.asarray(start, dtype=float)
        b = np.asarray(goal, dtype=float)
        d = b - a
        length = float(np.hypot(d[0], d[1]))
        if length <= 0.0:
            raise ValueError('start and goal coincide')
        line = Line((float(a[0]), float(a[1])), float(math.atan2(d[1], d[0])), length)
        return cls((line,))

    def with_narrow_spans(self, spans: tuple[tuple[float, float], ...]) -> TargetTrajectory:
        """The same segments with the given narrow spans."""
        return TargetTrajectory(self.segments, spans)

    # --- queries ----------------------------------------------------------------------------

    def _locate(self, s: float) -> tuple[int, float]:
        s = min(max(float(s), 0.0), self.length)
        i = bisect.bisect_right(self._s0, s) - 1
        i = min(max(i, 0), len(self.segments) - 1)
        return i, s - self._s0[i]

    @property
    def joints(self) -> tuple[float, ...]:
        """Arc lengths of the joints between consecutive segments."""
        return tuple(self._s0[1:-1])

    def segment_at(self, s: float) -> tuple[int, Segment, float]:
        """(index, segment, arc length within the segment) at ``s``."""
        i, u = self._locate(s)
        return i, self.segments[i], u

    def point(self, s: float) -> FloatArray:
        """Position (2,) [m] at arc length ``s``."""
        i, u = self._locate(s)
        return self.segments[i].point(u)

    def tangent(self, s: float) -> float:
        """Heading [rad] at arc length ``s``."""
        i, u = self._locate(s)
        return self.segments[i].tangent(u)

    def curvature(self, s: float) -> float:
        """Signed curvature [1/m] at ``s``, + for a left turn (the later segment at a joint)."""
        i, _ = self._locate(s)
        return self.segments[i].curvature

    def _locate_many(self, s: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        sv = np.clip(np.asarray(s, dtype=float).ravel(), 0.0, self.length)
        i = np.searchsorted(self._s0_arr, sv, side='right') - 1
        i = np.clip(i, 0, len(self.segments) - 1)
        return i, sv - self._start_s[i]

    def points(self, s: FloatArray) -> FloatArray:
        """Positions (n, 2) at the arc lengths ``s`` (vectorised :meth:`point`)."""
        i, u = self._locate_many(s)
        h0 = self._h0[i]
        arc = self._is_arc[i]
        h = h0 + np.where(arc, self._turn[i] * u / self._rad[i], 0.0)
        r = (self._turn[i] * self._rad[i])[:, None]
        on_arc = self._center[i] + r * np.stack([np.sin(h), -np.cos(h)], axis=1)
        on_line = self._p0[i] + u[:, None] * np.stack([np.cos(h0), np.sin(h0)], axis=1)
        pts: FloatArray = np.where(arc[:, None], on_arc, on_line)
        return pts

    def tangents(self, s: FloatArray) -> FloatArray:
        """Headings (n,) [rad] at the arc lengths ``s`` (vectorised :meth:`tangent`)."""
        i, u = self._locate_many(s)
        turned = np.where(self._is_arc[i], self._turn[i] * u / self._rad[i], 0.0)
        heading: FloatArray = self._h0[i] + turned
        return heading

    def sample(self, step: float = 0.05) -> tuple[FloatArray, FloatArray]:
        """Arc lengths and points every ``step`` [m] or less, with both ends and every joint."""
        s = [0.0]
        for a, b in zip(self._s0[:-1], self._s0[1:], strict=True):
            n = max(1, math.ceil((b - a) / step))
            s.extend(np.linspace(a, b, n + 1)[1:].tolist())
        sv = np.array(s)
        return sv, self.points(sv)

    def is_narrow(self, s0: float, s1: float) -> bool:
        """True if any part of ``[s0, s1]`` lies in narrow space."""
        lo, hi = min(s0, s1), max(s0, s1)
        return any(a <= hi and b >= lo for a, b in self.narrow_spans)

    @property
    def narrow_length(self) -> float:
        """Total length [m] of the narrow spans."""
        return float(sum(b - a for a, b in self.narrow_spans))

    # --- projection -------------------------------------------------------------------------

    def _build_projection_arrays(self) -> None:
        n = len(self.segments)
        self._p0 = np.array([seg.start for seg in self.segments], dtype=float).reshape(n, 2)
        self._h0 = np.array([seg.heading for seg in self.segments], dtype=float)
        self._len = np.array([seg.length for seg in self.segments], dtype=float)
        self._is_arc = np.array([isinstance(seg, Arc) for seg in self.segments])
        self._turn = np.array([seg.turn if isinstance(seg, Arc) else 0 for seg in self.segments])
        self._rad = np.array(
            [seg.radius if isinstance(seg, Arc) else 1.0 for seg in self.segments], dtype=float
        )
        self._center = np.array(
            [seg.center if isinstance(seg, Arc) else (0.0, 0.0) for seg in self.segments],
            dtype=float,
        ).reshape(n, 2)
        self._start_s = np.array(self._s0[:-1])
        self._s0_arr = np.array(self._s0)

    def project(self, p: FloatArray | tuple[float, float]) -> tuple[float, float]:
        """Nearest point of the trajectory to ``p``: ``(s, lateral)``.

        ``s`` [m] is the arc length of the nearest point and ``lateral`` [m] the signed offset of
        ``p`` from it along the left normal (+ = left of the direction of travel). Exact for lines
        and arcs (each segment is projected in closed form, then the nearest one wins).
        """
        q = np.asarray(p, dtype=float).reshape(2)
        # lines: clamp the projection onto the direction
        d = np.stack([np.cos(self._h0), np.sin(self._h0)], axis=1)
        rel = q - self._p0
        u_line = np.clip(np.einsum('ij,ij->i', rel, d), 0.0, self._len)
        # arcs: angle of q about the centre, converted to the heading at the nearest point
        rc = q - self._center
        phi = np.arctan2(rc[:, 1], rc[:, 0])
        h_at = phi + self._turn * (0.5 * math.pi)
        sweep = np.mod(self._turn * (h_at - self._h0), _TWO_PI)
        total = self._len / self._rad
        beyond = sweep > total
        to_end = sweep - total
        to_start = _TWO_PI - sweep
        sweep = np.where(beyond, np.where(to_end < to_start, total, 0.0), sweep)
        u_arc = sweep * self._rad
        u = np.where(self._is_arc, u_arc, u_line)
        # points and headings at u
        heading = self._h0 + np.where(self._is_arc, self._turn * u / self._rad, 0.0)
        r = self._turn * self._rad
        arc_pts = self._center + np.stack([r * np.sin(heading), -r * np.cos(heading)], axis=1)
        line_pts = self._p0 + u_line[:, None] * d
        pts = np.where(self._is_arc[:, None], arc_pts, line_pts)
        dist2 = np.sum((q - pts) ** 2, axis=1)
        k = int(np.argmin(dist2))
        normal = np.array([-math.sin(heading[k]), math.cos(heading[k])])
        lateral = float((q - pts[k]) @ normal)
        return float(self._start_s[k] + u[k]), lateral

    def __repr__(self) -> str:
        return (
            f'TargetTrajectory(length={self.length:.3f}, segments={len(self.segments)}, '
            f'narrow={self.narrow_length:.3f})'
        )


# --- planning (section 3.1) ------------------------------------------------------------------

# Extra clearance [m] of the visibility graph beyond the enlarged regions, so that straight lines
# between its vertices do not graze the enlarged regions, and the slack [m] of the graph's
# collision test (lines that end on an obstacle's boundary are allowed to touch it).
VISIBILITY_CLEARANCE = 0.03
_TOUCH = 1e-3
# Spacing [m] of the boundary samples whose Voronoi diagram approximates the medial axis.
MEDIAL_SPACING = 0.05
# Tolerance [m] of the Douglas-Peucker simplification of the medial-axis polyline: the trajectory
# stays within this of equidistant in a straight narrow space.
MEDIAL_TOLERANCE = 0.02
# Sampling step [m] of the final checks, and how deep [m] a fillet may graze an enlarged region.
CHECK_STEP = 0.02
INTRUSION_TOLERANCE = 0.01
# A fillet that passes within this distance [m] of a narrow space counts as inside it: where a
# narrow space tapers off at its ends the medial axis and its fillets leave it gradually.
NARROW_TOLERANCE = 0.05
_MAX_REPAIRS = 40


@dataclass
class _Graph:
    nodes: list[tuple[float, float]]
    edges: list[tuple[int, int, float]]

    def add(self, p: tuple[float, float]) -> int:
        self.nodes.append((float(p[0]), float(p[1])))
        return len(self.nodes) - 1


def _ring_vertices(geom: BaseGeometry) -> FloatArray:
    """Vertices of every ring of a (multi)polygon that are convex toward the free space."""

    out: list[FloatArray] = []
    for poly in _polygons(geom):
        poly = shapely.geometry.polygon.orient(poly, 1.0)
        assert isinstance(poly, Polygon)
        # exterior is counter-clockwise: its convex corners bulge into free space; holes are
        # clockwise, and their corners that bulge into the (free) hole are the reflex ones
        for ring, sign in [(poly.exterior, 1.0)] + [(r, 1.0) for r in poly.interiors]:
            c = np.asarray(ring.coords)[:-1]
            if len(c) < 3:
                continue
            prev = np.roll(c, 1, axis=0)
            nxt = np.roll(c, -1, axis=0)
            a, b = c - prev, nxt - c
            cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
            out.append(c[sign * cross > 1e-12])
    return np.concatenate(out) if out else np.zeros((0, 2))


def _medial_axis(pm: PlanningMap, reach: float) -> tuple[FloatArray, list[tuple[int, int]]]:
    """Approximate generalised Voronoi edges between distinct obstacle regions, within ``reach``.

    Samples every component's boundary every :data:`MEDIAL_SPACING` and keeps the Voronoi ridges
    whose two generating samples belong to obstacles that do not touch and whose ends lie within
    ``reach`` of them: the set of points equidistant from the obstacles on both sides (section
    3.1's narrow-space rule). Returns vertices (m, 2) and ridges as index pairs.
    """

    if len(pm.pieces) < 2:
        return np.zeros((0, 2)), []
    pts: list[FloatArray] = []
    owner: list[FloatArray] = []
    outline = shapely.union_all(
        [c.exterior for c in pm.components] + [r for c in pm.components for r in c.interiors]
    )
    grown = [c.buffer(2.0 * reach, quad_segs=4) for c in pm.pieces]
    for k, piece in enumerate(pm.pieces):
        # only the part of this obstacle's outline that is free (on the union's boundary) and
        # near some obstacle it does not touch can generate a narrow-space ridge
        others = [
            g for j, g in enumerate(grown) if j != k and (min(j, k), max(j, k)) not in pm.touching
        ]
        if not others:
            continue
        near = piece.boundary.intersection(outline.buffer(1e-6)).intersection(unary_union(others))
        if near.is_empty:
            continue
        for line in getattr(near, 'geoms', [near]):
            if line.geom_type != 'LineString' or line.length <= 0.0:
                continue
            n = max(2, math.ceil(line.length / MEDIAL_SPACING) + 1)
            on_line: NDArray[np.object_] = np.asarray(
                shapely.line_interpolate_point(line, np.linspace(0.0, line.length, n))
            )
            xy = shapely.get_coordinates(on_line)
            pts.append(xy)
            owner.append(np.full(len(xy), k))
    if len(pts) < 2:
        return np.zeros((0, 2)), []
    allp = np.concatenate(pts)
    own = np.concatenate(owner)
    allp, idx = np.unique(np.round(allp, 9), axis=0, return_index=True)
    own = own[idx]
    if len(allp) < 4 or len(set(own.tolist())) < 2:
        return np.zeros((0, 2)), []
    try:
        vor = Voronoi(allp)
    except QhullError:
        return np.zeros((0, 2)), []
    rp = vor.ridge_points
    rv = np.array([r if len(r) == 2 else (-1, -1) for r in vor.ridge_vertices])
    oa, ob = own[rp[:, 0]], own[rp[:, 1]]
    lo, hi = np.minimum(oa, ob), np.maximum(oa, ob)
    distinct = np.array(
        [a != b and (int(a), int(b)) not in pm.touching for a, b in zip(lo, hi, strict=True)]
    )
    keep = distinct & (rv[:, 0] >= 0) & (rv[:, 1] >= 0)
    rp, rv = rp[keep], rv[keep]
    if len(rv) == 0:
        return np.zeros((0, 2)), []
    va, vb = vor.vertices[rv[:, 0]], vor.vertices[rv[:, 1]]
    gen = allp[rp[:, 0]]
    ok = (np.hypot(*(va - gen).T) < reach) & (np.hypot(*(vb - gen).T) < reach)
    rv = rv[ok]
    used = np.unique(rv)
    remap = {int(v): i for i, v in enumerate(used)}
    verts = vor.vertices[used]
    ridges = [(remap[int(a)], remap[int(b)]) for a, b in rv]
    # drop vertices inside obstacle regions (sampling artefacts at corners)
    inside = np.array([pm.collides_xy(v) for v in verts]) if len(verts) else np.zeros(0, bool)
    ridges = [(a, b) for a, b in ridges if not inside[a] and not inside[b]]
    return verts, ridges


def plan_target_trajectory(
    scenario: object, planning_map: PlanningMap | None = None
) -> TargetTrajectory:
    """Plan the off-line target trajectory of section 3.1.

    Construction:

    1. Regions (:class:`~viewplan_ros.core.regions.PlanningMap`): obstacle regions, enlarged
       regions (grown by the safety margin derived from Eq. 3-4), narrow space (overlaps of two
       enlarged regions of distinct obstacles).
    2. A roadmap with two kinds of edges. *Open space*: a visibility graph over the convex
       corners of the enlarged regions grown by :data:`VISIBILITY_CLEARANCE`; its straight edges
       enter no enlarged region, and its shortest paths are the shortest paths of open space.
       *Narrow space*: the generalised Voronoi edges between distinct obstacles (a medial axis,
       from :class:`scipy.spatial.Voronoi` over boundary samples), i.e. the points equidistant
       from the obstacles on both sides; they end where they leave the enlarged regions, and those
       ends join the visibility graph. Dijkstra over the roadmap gives a polyline.
    3. The polyline (the medial part simplified to :data:`MEDIAL_TOLERANCE`) becomes lines and
       circular arcs: every corner is replaced by a tangent fillet of the turning radius
       ``d / sin(lambda_max)``. Corners too close for two fillets are merged (same turn direction)
       or replaced by one corner (S-bend). A fillet that still grazes an enlarged region outside
       narrow space moves its corner (outward, or later or earlier along its edges; only along
       the edges at the mouth of a narrow space, so the medial part stays put), and the fillets
       are rebuilt; the best of the candidate moves is kept, greedily.

    The trajectory leaves the start along the robot's heading when it can (an arc of the turning
    radius onto the first roadmap edge, if that arc stays clear); otherwise it starts along the
    first roadmap edge and the on-line planner steers onto it.

    Raises :class:`~viewplan_ros.core.errors.ScenarioError` (key ``start`` or ``goal``) when the
    start or goal is inside an obstacle region or no trajectory reaches the goal (naming a passage
    narrower than the robot when there is one), and
    :class:`~viewplan_ros.core.errors.PlanningError` when lines and arcs of the turning radius
    cannot be fitted without touching an obstacle region.
    """

    if planning_map is None:
        if not isinstance(scenario, Scenario):
            raise TypeError('scenario must be a viewplan_ros.core.scenario.Scenario')
        planning_map = PlanningMap.from_scenario(scenario)
    pm = planning_map
    sc = pm.scenario
    start = (sc.start.x, sc.start.y)
    goal = (float(sc.goal[0]), float(sc.goal[1]))
    _check_endpoints(pm, start, goal)
    polyline = _roadmap_path(pm, start, goal)
    traj = None
    aligned = _align_start(polyline, sc.start.theta, pm.turning_radius)
    if aligned is not None:
        try:
            traj = _smooth(pm, aligned, strict=True)
        except PlanningError:
            traj = None
        if traj is not None and abs(wrap_angle(traj.tangent(0.0) - sc.start.theta)) > 1e-6:
            traj = None
    if traj is None:
        traj = _smooth(pm, polyline)
    return traj.with_narrow_spans(_narrow_spans(pm, traj))


# Largest turn [rad] at the start that is bent into the start heading; beyond it (the goal
# behind the robot) the trajectory starts along its first roadmap edge instead.
MAX_START_TURN = math.radians(120.0)


def _align_start(polyline: FloatArray, theta: float, radius: float) -> FloatArray | None:
    """The polyline with a corner inserted ahead of the start so that the trajectory leaves the
    start along the robot's heading ``theta`` (an arc of the turning radius onto the first edge).

    Returns None when the first edge already has that heading or the turn is too large.
    """
    p0, p1 = np.asarray(polyline[0], dtype=float), np.asarray(polyline[1], dtype=float)
    u = np.array([math.cos(theta), math.sin(theta)])
    first = p1 - p0
    if abs(wrap_angle(math.atan2(first[1], first[0]) - theta)) < 1e-6:
        return None
    a = 0.0
    for _ in range(30):
        v = p0 + a * u
        w = p1 - v
        dl = abs(wrap_angle(math.atan2(w[1], w[0]) - theta))
        a_new = radius * math.tan(0.5 * dl)
        if abs(a_new - a) < 1e-9:
            break
        a = a_new
    if dl > MAX_START_TURN or a >= 0.9 * float(np.hypot(*first)):
        return None
    corner = p0 + (a * (1.0 + 1e-9) + 1e-9) * u
    return np.vstack([p0, corner, np.asarray(polyline[1:], dtype=float)])


def _check_endpoints(
    pm: PlanningMap, start: tuple[float, float], goal: tuple[float, float]
) -> None:

    sc = pm.scenario
    for key, p in (('start', start), ('goal', goal)):
        if pm.collides_xy(p):
            raise ScenarioError(
                sc.path,
                key,
                f'({p[0]:g}, {p[1]:g}) lies inside an obstacle region (an obstacle grown by '
                f'robot.half_width = {sc.robot.half_width:g} m)',
            )
    if math.hypot(goal[0] - start[0], goal[1] - start[1]) < 1e-6:
        raise ScenarioError(sc.path, 'goal', 'coincides with the start')


def _no_path_error(
    pm: PlanningMap, start: tuple[float, float], goal: tuple[float, float]
) -> ScenarioError:
    """The error for an unreachable goal, naming a passage narrower than the robot if any."""

    sc = pm.scenario
    width = 2.0 * sc.robot.half_width
    polys = sc.obstacle_polygons()
    direct = LineString([start, goal])
    best: tuple[float, int, int, float] | None = None
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            gap = polys[i].distance(polys[j])
            if 0.0 < gap < width:
                mid = polys[i].union(polys[j]).centroid
                key = direct.distance(mid)
                if best is None or key < best[0]:
                    best = (key, i, j, gap)
    if best is not None:
        _, i, j, gap = best
        return ScenarioError(
            sc.path,
            'goal',
            f'no trajectory from start to goal: the passage between obstacles[{i}] and '
            f'obstacles[{j}] is {gap:.3f} m wide, narrower than the robot '
            f'(2 * robot.half_width = {width:g} m)',
        )
    return ScenarioError(
        sc.path,
        'goal',
        f'no trajectory from start ({start[0]:g}, {start[1]:g}) to goal '
        f'({goal[0]:g}, {goal[1]:g}): the obstacle regions separate them',
    )


def _roadmap(
    pm: PlanningMap, start: tuple[float, float], goal: tuple[float, float]
) -> tuple[_Graph, int, int]:
    """The roadmap of :func:`plan_target_trajectory`: visibility graph plus medial axis."""

    reach = pm.safety_margin + VISIBILITY_CLEARANCE
    obst = pm.obstacle_regions
    if pm.enlarged_regions.is_empty:
        vis = pm.enlarged_regions
        corners = np.zeros((0, 2))
    else:
        vis = pm.enlarged_regions.buffer(VISIBILITY_CLEARANCE, quad_segs=2)
        vis = vis.simplify(0.5 * VISIBILITY_CLEARANCE)
        corners = _ring_vertices(vis)
    vis_test = vis.buffer(-_TOUCH) if not vis.is_empty else vis
    shapely.prepare(vis_test)

    med_v, med_r = _medial_axis(pm, reach)
    deg = np.zeros(len(med_v), dtype=int)
    for a, b in med_r:
        deg[a] += 1
        deg[b] += 1

    g = _Graph([], [])
    i_start, i_goal = g.add(start), g.add(goal)
    corner_ids = [g.add(tuple(c)) for c in corners]
    med_ids = [g.add(tuple(v)) for v in med_v]
    for a, b in med_r:
        g.edges.append((med_ids[a], med_ids[b], float(np.hypot(*(med_v[a] - med_v[b])))))

    # visibility candidates; "special" ones lie inside the grown regions and get an exemption
    # disc around themselves so that their edges can leave the region they sit in
    ends = [med_ids[k] for k in np.flatnonzero(deg == 1)]
    # a medial axis ends where it leaves the enlarged regions, still inside the visibility
    # graph's grown regions: continue it straight out into open space
    nbr = {a: b for a, b in med_r if deg[a] == 1} | {b: a for a, b in med_r if deg[b] == 1}
    for k in np.flatnonzero(deg == 1):
        tip = med_v[k]
        d = tip - med_v[nbr[int(k)]]
        d = d / max(float(np.hypot(*d)), 1e-12)
        for step in np.arange(0.02, 1.0, 0.02):
            q = tip + step * d
            if pm.collides_xy(q):
                break
            if vis_test.is_empty or not shapely.intersects_xy(vis_test, q[0], q[1]):
                q = q + 0.02 * d
                nid = g.add((q[0], q[1]))
                g.edges.append((med_ids[int(k)], nid, float(step + 0.02)))
                ends.append(nid)
                break
    # a start or goal inside the grown regions also gets an escape: the nearest point just
    # outside them, joined by a straight edge, from where the visibility graph continues
    for nid in (i_start, i_goal):
        p = np.array(g.nodes[nid])
        if vis_test.is_empty or not shapely.intersects_xy(vis_test, p[0], p[1]):
            continue
        q = np.array(shapely.ops.nearest_points(vis.boundary, Point(p))[0].coords[0])
        d = q - p
        q = q + 0.02 * d / max(float(np.hypot(*d)), 1e-12)
        if shapely.intersects_xy(vis_test, q[0], q[1]) or pm.collides(LineString([p, q])):
            continue
        esc = g.add((q[0], q[1]))
        g.edges.append((nid, esc, float(np.hypot(*(q - p)))))
        ends.append(esc)
    cand = [i_start, i_goal] + corner_ids + ends
    special: dict[int, BaseGeometry] = {}
    for nid in [i_start, i_goal] + ends:
        node = g.nodes[nid]
        if not vis_test.is_empty and shapely.intersects_xy(vis_test, node[0], node[1]):
            r = float(vis.boundary.distance(Point(node))) + 2.0 * MEDIAL_SPACING
            special[nid] = vis_test.difference(Point(node).buffer(r, quad_segs=4))
    xy = np.array([g.nodes[c] for c in cand])
    ii, jj = np.triu_indices(len(cand), k=1)
    if len(ii):
        lines: NDArray[np.object_] = np.asarray(
            shapely.linestrings(np.stack([xy[ii], xy[jj]], axis=1))
        )
        blocked = np.zeros(len(ii), dtype=bool)
        if not obst.is_empty:
            blocked |= shapely.intersects(obst, lines)
        plain = np.array(
            [
                cand[a] not in special and cand[b] not in special
                for a, b in zip(ii, jj, strict=True)
            ]
        )
        if not vis_test.is_empty:
            sel = plain & ~blocked
            blocked[sel] = shapely.intersects(vis_test, lines[sel])
            for k in np.flatnonzero(~plain & ~blocked):
                geoms = [special[c] for c in (cand[ii[k]], cand[jj[k]]) if c in special]
                test = geoms[0] if len(geoms) == 1 else geoms[0].intersection(geoms[1])
                blocked[k] = bool(test.intersects(lines[k]))
        length = np.hypot(*(xy[ii] - xy[jj]).T)
        for k in np.flatnonzero(~blocked):
            g.edges.append((cand[ii[k]], cand[jj[k]], float(length[k])))

    # a start or goal in narrow space joins the medial axis directly
    if len(med_v):
        for nid in (i_start, i_goal):
            p = np.array(g.nodes[nid])
            if pm.in_narrow(p)[0] or nid in special:
                dist = np.hypot(*(med_v - p).T)
                for k in np.argsort(dist)[:8]:
                    seg = shapely.linestrings([p, med_v[k]])
                    if obst.is_empty or not obst.intersects(seg):
                        g.edges.append((nid, med_ids[k], float(dist[k])))

    return g, i_start, i_goal


def _roadmap_path(
    pm: PlanningMap, start: tuple[float, float], goal: tuple[float, float]
) -> FloatArray:
    """Shortest roadmap polyline from start to goal (see :func:`plan_target_trajectory`)."""
    g, i_start, i_goal = _roadmap(pm, start, goal)
    n = len(g.nodes)
    if not g.edges:
        raise _no_path_error(pm, start, goal)
    e = np.array(g.edges)
    rows = np.concatenate([e[:, 0], e[:, 1]]).astype(int)
    cols = np.concatenate([e[:, 1], e[:, 0]]).astype(int)
    w = np.concatenate([e[:, 2], e[:, 2]]) + 1e-12
    mat = coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr()
    # one source as a list of one (the stubs type no scalar indices): rows of one
    dist_rows, pred_rows = dijkstra(mat, indices=[i_start], return_predecessors=True)
    dist, pred = dist_rows[0], pred_rows[0]
    if not math.isfinite(dist[i_goal]):
        raise _no_path_error(pm, start, goal)
    path = [i_goal]
    while path[-1] != i_start:
        path.append(int(pred[path[-1]]))
    pts = np.array([g.nodes[k] for k in reversed(path)])
    path_line = shapely.linestrings(pts)
    assert isinstance(path_line, LineString)  # one (n, 2) polyline: one geometry
    simplified = path_line.simplify(MEDIAL_TOLERANCE, preserve_topology=False)
    return np.asarray(simplified.coords)


def _clean(pts: list[FloatArray]) -> list[FloatArray]:
    """Drop repeated points and interior vertices where the polyline does not turn."""
    out = [pts[0]]
    for p in pts[1:]:
        if np.hypot(*(p - out[-1])) > 1e-9:
            out.append(p)
    if len(out) < 2:
        return out
    k = 1
    while k < len(out) - 1:
        a, b = out[k] - out[k - 1], out[k + 1] - out[k]
        cross = a[0] * b[1] - a[1] * b[0]
        if abs(cross) <= 1e-12 * np.hypot(*a) * np.hypot(*b) and a @ b > 0:
            del out[k]
        else:
            k += 1
    return out


def _line_intersection(
    p1: FloatArray, d1: FloatArray, p2: FloatArray, d2: FloatArray
) -> FloatArray | None:
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12:
        return None
    t = ((p2[0] - p1[0]) * d2[1] - (p2[1] - p1[1]) * d2[0]) / den
    point: FloatArray = p1 + t * d1
    return point


def _fit_fillets(pts: list[FloatArray], radius: float) -> list[FloatArray]:
    """Edit the corners until a fillet of ``radius`` fits at every one of them.

    A corner of deflection ``delta`` needs ``radius * tan(|delta| / 2)`` of straight line on both
    sides. Where two corners ask for more than the line between them, two corners turning the
    same way are merged into the intersection of their outer lines (the shortest curvature-
    bounded path wraps them with one arc), and an S-bend's two corners are replaced by the
    middle of the line between them. At the ends (fixed start and goal) the corner slides along
    its outgoing line until its fillet fits.
    """
    pts = _clean([np.asarray(p, dtype=float) for p in pts])
    for _ in range(10 * len(pts) + 10):
        n = len(pts) - 1
        if n <= 1:
            return pts
        d = [pts[k + 1] - pts[k] for k in range(n)]
        seg_len = np.array([np.hypot(*v) for v in d])
        h = [math.atan2(v[1], v[0]) for v in d]
        delta = np.zeros(n + 1)
        for k in range(1, n):
            delta[k] = wrap_angle(h[k] - h[k - 1])
        t = radius * np.tan(0.5 * np.abs(delta))
        need = t[:-1] + t[1:]
        ratio = need / seg_len
        j = int(np.argmax(ratio))
        if ratio[j] <= 1.0 + 1e-9:
            return pts
        if j == 0 or j == n - 1:
            # the corner next to a fixed end slides away from it along its outer line
            k, outer = (1, 2) if j == 0 else (n - 1, n - 2)
            end = pts[0] if j == 0 else pts[n]
            a, b = pts[k], pts[outer]
            moved = None
            for f in np.linspace(0.05, 0.95, 19):
                q = a + f * (b - a)
                v1, v2 = q - end, b - q
                dl = abs(wrap_angle(math.atan2(v2[1], v2[0]) - math.atan2(v1[1], v1[0])))
                tq = radius * math.tan(0.5 * dl)
                t_far = t[outer] if 0 < outer < n else 0.0
                if tq <= np.hypot(*v1) and tq + t_far <= np.hypot(*v2):
                    moved = q
                    break
            if moved is None:
                del pts[k]
            else:
                pts[k] = moved
        else:
            ja, jb = j, j + 1
            same = np.sign(delta[ja]) == np.sign(delta[jb])
            x = None
            if same and abs(delta[ja]) + abs(delta[jb]) < math.pi - 0.05:
                x = _line_intersection(pts[ja - 1], d[ja - 1], pts[jb], d[jb])
            if x is None:
                x = 0.5 * (pts[ja] + pts[jb])
            pts[ja : jb + 1] = [x]
        pts = _clean(pts)
    return pts


def _build(pts: list[FloatArray], radius: float) -> tuple[TargetTrajectory, list[tuple[str, int]]]:
    """Lines and fillet arcs through the corners ``pts`` (fillets must fit, see above).

    Returns the trajectory and, per segment, where it came from: ``('line', j)`` for the line of
    polyline edge j, ``('arc', k)`` for the fillet at corner k.
    """
    n = len(pts) - 1
    d = [pts[k + 1] - pts[k] for k in range(n)]
    seg_len = [float(np.hypot(*v)) for v in d]
    u = [v / max(seg_len[k], 1e-300) for k, v in enumerate(d)]
    heading = [math.atan2(d[0][1], d[0][0])]
    delta = [0.0]
    for k in range(1, n):
        dl = wrap_angle(math.atan2(d[k][1], d[k][0]) - math.atan2(d[k - 1][1], d[k - 1][0]))
        delta.append(dl)
        heading.append(heading[-1] + dl)
    delta.append(0.0)
    t = [radius * math.tan(0.5 * abs(dl)) for dl in delta]
    segs: list[Segment] = []
    origin: list[tuple[str, int]] = []
    for k in range(n):
        if k > 0 and abs(delta[k]) > 0.0:
            p0 = pts[k] - t[k] * u[k - 1]
            turn = 1 if delta[k] > 0 else -1
            segs.append(
                Arc(
                    (float(p0[0]), float(p0[1])),
                    heading[k - 1],
                    radius,
                    turn,
                    radius * abs(delta[k]),
                )
            )
            origin.append(('arc', k))
        length = seg_len[k] - t[k] - t[k + 1]
        if length > 1e-9:
            p0 = pts[k] + t[k] * u[k]
            segs.append(Line((float(p0[0]), float(p0[1])), heading[k], length))
            origin.append(('line', k))
    return TargetTrajectory(segs), origin


# one state of _smooth's repairs: (hits, intruding samples, deepest intrusion), the corners, the
# trajectory through them and the origin of its segments, its samples (arc lengths, points),
# the intruding samples and their depths (None: none intrudes)
_Repair: TypeAlias = tuple[
    tuple[int, int, float],
    list[FloatArray],
    TargetTrajectory,
    list[tuple[str, int]],
    FloatArray,
    FloatArray,
    NDArray[np.intp],
    FloatArray | None,
]


def _smooth(pm: PlanningMap, polyline: FloatArray, strict: bool = False) -> TargetTrajectory:
    """Lines and arcs of radius >= the turning radius, repaired against the enlarged regions.

    With ``strict`` a trajectory that still grazes an enlarged region outside narrow space after
    the repairs raises PlanningError; otherwise the least intruding one is returned as long as it
    touches no obstacle region.
    """

    radius = pm.turning_radius
    sc = pm.scenario
    start = np.asarray(polyline[0], dtype=float)
    goal = np.asarray(polyline[-1], dtype=float)
    forbidden = pm.forbidden
    if not pm.narrow_space.is_empty:
        forbidden = pm.enlarged_regions.difference(pm.narrow_space.buffer(NARROW_TOLERANCE))
    test = forbidden.buffer(-INTRUSION_TOLERANCE) if not forbidden.is_empty else forbidden
    shapely.prepare(test)
    boundary = forbidden.boundary
    # a start or goal inside an enlarged region may leave it; exempt the way out
    exempt: list[tuple[FloatArray, float]] = []
    for p in (start, goal):
        if not forbidden.is_empty and shapely.intersects_xy(forbidden, p[0], p[1]):
            exempt.append((p, pm.safety_margin + sc.robot.half_width))

    has_narrow = not pm.narrow_space.is_empty

    def evaluate(corners: list[FloatArray]) -> _Repair:
        corners = _fit_fillets(corners, radius)
        traj, origin = _build(corners, radius)
        s, xy = traj.sample(CHECK_STEP)
        bad = np.zeros(len(s), dtype=bool)
        if not test.is_empty:
            bad = shapely.intersects_xy(test, xy[:, 0], xy[:, 1])
        hit = pm.collides_xy_many(xy)
        bad |= hit
        for p, r in exempt:
            bad &= ~((np.hypot(*(xy - p).T) < r) & ~hit)
        k_bad = np.flatnonzero(bad)
        depth = None
        if len(k_bad):
            depth = np.asarray(shapely.distance(boundary, shapely.points(xy[k_bad])), dtype=float)
        score = (int(hit.sum()), int(len(k_bad)), 0.0 if depth is None else float(depth.max()))
        return score, corners, traj, origin, s, xy, k_bad, depth

    def moves(state: _Repair) -> list[list[FloatArray]]:
        """Candidate edits of the corners near the deepest intrusion."""
        _, corners, traj, origin, s, xy, k_bad, depth = state
        assert depth is not None  # a state with an intrusion (score not (0, 0, ...))
        w = int(np.argmax(depth))
        _q, dep = xy[k_bad[w]], float(depth[w]) + INTRUSION_TOLERANCE + 0.005
        idx, _, _ = traj.segment_at(float(s[k_bad[w]]))
        kind, k = origin[idx]
        n = len(corners) - 1
        out: list[list[FloatArray]] = []
        if kind == 'arc':
            seg = traj.segments[idx]
            assert isinstance(seg, Arc)
            v = corners[k] - seg.center
            d_in = corners[k] - corners[k - 1]
            d_out = corners[k + 1] - corners[k]
            options = [
                (d_in, 2.0 * dep + 0.02),  # later: turn after the obstacle
                (-d_out, 2.0 * dep + 0.02),  # earlier: turn before it
            ]
            # a corner at the mouth of a narrow space slides along the medial axis only, so the
            # trajectory inside stays equidistant; elsewhere it may also move outward
            near = pm.narrow_space.distance(Point(corners[k])) if has_narrow else math.inf
            if near > NARROW_TOLERANCE + pm.safety_margin:
                options.insert(0, (v, dep))  # outward along the bisector
            for direction, step in options:
                c = list(corners)
                c[k] = c[k] + step * direction / max(float(np.hypot(*direction)), 1e-12)
                out.append(c)
        else:
            hd = traj.tangent(float(s[k_bad[w]]))
            nrm = np.array([-math.sin(hd), math.cos(hd)])
            for away in (nrm, -nrm):
                c = list(corners)
                moved = False
                for m in (k, k + 1):
                    if 0 < m < n:
                        c[m] = c[m] + dep * away
                        moved = True
                if moved:
                    out.append(c)
        return out

    state = evaluate([np.asarray(p, dtype=float) for p in polyline])
    best = state
    for _ in range(_MAX_REPAIRS):
        if state[0][:2] == (0, 0):
            return state[2]
        cands = [evaluate(c) for c in moves(state)]
        if not cands:
            break
        state = min(cands, key=lambda st: st[0])
        if state[0] < best[0]:
            best = state
    if best[0][:2] == (0, 0):
        return best[2]
    if strict:
        raise PlanningError(f'{sc.path}: the smoothed trajectory grazes an enlarged region')
    least = best[2]
    s, xy = least.sample(CHECK_STEP)
    hit = pm.collides_xy_many(xy)
    if hit.any():
        q = xy[int(np.flatnonzero(hit)[0])]
        raise PlanningError(
            f'{sc.path}: cannot fit lines and arcs of radius >= {radius:.3f} m (the turning '
            f'radius) through the free space near ({q[0]:.2f}, {q[1]:.2f})'
        )
    return least


def _narrow_spans(pm: PlanningMap, traj: TargetTrajectory) -> tuple[tuple[float, float], ...]:
    """Arc-length intervals of ``traj`` that lie in narrow space (sampled every CHECK_STEP)."""
    s, xy = traj.sample(CHECK_STEP)
    inside = pm.in_narrow(xy)
    spans: list[tuple[float, float]] = []
    k = 0
    while k < len(s):
        if inside[k]:
            j = k
            while j + 1 < len(s) and inside[j + 1]:
                j += 1
            spans.append((float(s[k]), float(s[j])))
            k = j + 1
        else:
            k += 1
    return tuple(spans)
