"""The target trajectory of section 3.1: straight lines and circular arcs, tangent-continuous.

:class:`TargetTrajectory` is what the on-line viewpoint planner (section 3.2) queries: point,
tangent and curvature at arc length ``s``, projection of a point onto the trajectory, and whether a
span of it lies in narrow space. :func:`plan_target_trajectory` builds one from a scenario (see
its docstring for the construction). The region geometry lives in :mod:`viewplan_ros.regions`
(:class:`~viewplan_ros.regions.PlanningMap`, re-exported here).

Conventions: headings in radians, counter-clockwise from the map's x axis; curvature and lateral
offsets are positive to the left of the direction of travel.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.regions import PlanningMap, safety_margin, turning_radius

__all__ = [
    'Arc',
    'Line',
    'PlanningMap',
    'TargetTrajectory',
    'plan_target_trajectory',
    'safety_margin',
    'turning_radius',
]

FloatArray = NDArray[np.float64]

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
        return tuple(self.point(self.length))  # type: ignore[return-value]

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
        return tuple(self.point(self.length))  # type: ignore[return-value]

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

    def points(self, s: FloatArray) -> FloatArray:
        """Positions (n, 2) at the arc lengths ``s``."""
        return np.array([self.point(v) for v in np.asarray(s, dtype=float).ravel()]).reshape(-1, 2)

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


def plan_target_trajectory(
    scenario: object, planning_map: PlanningMap | None = None
) -> TargetTrajectory:
    """Plan the target trajectory of section 3.1 (provisional: straight line if it is clear)."""
    from shapely.geometry import LineString

    from viewplan_ros.errors import PlanningError

    pm = planning_map if planning_map is not None else PlanningMap.from_scenario(scenario)  # type: ignore[arg-type]
    sc = pm.scenario
    start = (sc.start.x, sc.start.y)
    line = LineString([start, sc.goal])
    if pm.collides(line):
        raise PlanningError(f'{sc.path}: no trajectory from start to goal (planner incomplete)')
    return TargetTrajectory.straight(start, sc.goal)
