"""Single constant-steering arcs from poses onto the target trajectory (section 3.2.2).

Step 1 of the search (:mod:`viewplan_ros.planning.viewpoint`): the viewpoint of a candidate
travel ``s`` is the trajectory point farthest along the trajectory, ahead of the robot's
projection, that one arc of length ``<= s`` within the steering limit reaches; step 3: the
recovery trajectory from a worst position is the *shortest* such arc. Both come from one table
(:class:`Table`, the trajectory sampled every ``table_step``) and one tabulation of the arc to
each table point ahead of a start (:class:`SingleArcs`), with the closed form of
:func:`viewplan_ros.core.motion.steering_for_chord`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from viewplan_ros.core.angles import wrap_angles
from viewplan_ros.core.motion_batch import arc_points, sinc_many
from viewplan_ros.core.types import FloatArray
from viewplan_ros.planning.trajectory import TargetTrajectory

# Recovery arcs scan every RS-th table point (4 cm with the default table) and interpolate: the
# recovery end point moves by under 0.2 mm on a 1 m radius arc, and the scan costs a quarter.
RS = 4

# Table.nearest computes all distances (instead of querying the tree) for up to this many
# query-table point pairs
NEAREST_BRUTE = 8192

# the key of SingleArcs' cache (start pose bytes, its table index, stride, scan end) and the
# tabulation it holds (SingleArcs._tabulate)
_Key = tuple[bytes, int, int, int]
_Tabulation = tuple[NDArray[np.int_], FloatArray, FloatArray, FloatArray | None]


class Table:
    """The target trajectory sampled every ``step`` [m]: arc lengths, points, tangents.

    The table runs ``extension`` [m] past the goal along the final tangent: a recovery
    trajectory from a worst position near the goal returns to that straight continuation (the
    robot must be able to stop there safely, so obstacles beyond the goal still count). Steps
    never go past the goal (index ``n_goal``).
    """

    def __init__(self, trajectory: TargetTrajectory, step: float, extension: float) -> None:
        n = max(2, math.ceil(trajectory.length / step) + 1)
        u = np.linspace(0.0, trajectory.length, n)
        du = float(u[1] - u[0])
        pts = np.array([trajectory.point(v) for v in u], dtype=float)
        tan = np.array([trajectory.tangent(v) for v in u], dtype=float)
        m = max(1, math.ceil(extension / du))
        ext = du * np.arange(1, m + 1)
        h = float(tan[-1])
        self.u = np.concatenate([u, u[-1] + ext])
        self.pts = np.concatenate(
            [pts, pts[-1] + ext[:, None] * np.array([math.cos(h), math.sin(h)])]
        )
        self.tan = np.concatenate([tan, np.full(m, h)])
        self.du = du
        self.n_goal = n
        self.n = n + m
        self.length = float(trajectory.length)
        self.kd = cKDTree(self.pts)
        self._px, self._py = self.pts[:, 0].copy(), self.pts[:, 1].copy()
        self._last: tuple[bytes, NDArray[np.int_]] | None = None  # the last single query

    def nearest(self, p: FloatArray) -> NDArray[np.int_]:
        """Index of the nearest table point for each of the (m, 2) points."""
        q = np.asarray(p, dtype=float).reshape(-1, 2)
        if len(q) == 1:
            # one cycle asks for the estimate's projection several times
            key = q.tobytes()
            if self._last is not None and self._last[0] == key:
                return self._last[1].copy()
        i = None
        if len(q) * self.n <= NEAREST_BRUTE:
            # all squared distances, summed as the tree sums them; a tie is the tree's to order
            dx = self._px - q[:, 0:1]
            dy = self._py - q[:, 1:2]
            d2 = dx * dx + dy * dy
            two = np.partition(d2, 1, axis=1)[:, :2]
            if not (two[:, 0] == two[:, 1]).any():
                i = d2.argmin(axis=1)
        if i is None:
            _, i = self.kd.query(q)
            i = np.asarray(i, dtype=int)
        if len(q) == 1:
            self._last = (key, i.copy())
        return i

    def project(self, p: FloatArray) -> float:
        """Arc length of the table point nearest to ``p`` [m]."""
        return float(self.u[self.nearest(p[:2])[0]])

    def tangent_at(self, u: FloatArray) -> FloatArray:
        """The trajectory's heading [rad] at the arc lengths ``u``, interpolated."""
        tan: FloatArray = np.interp(u, self.u, self.tan)
        return tan

    def lateral(self, p: FloatArray, idx: NDArray[np.int_]) -> FloatArray:
        """Signed offset (+ left) of the points p (m, 2) from the table points idx."""
        t = self.tan[idx]
        rel = np.asarray(p, dtype=float).reshape(-1, 2) - self.pts[idx]
        offset: FloatArray = -np.sin(t) * rel[:, 0] + np.cos(t) * rel[:, 1]
        return offset


@dataclass(frozen=True)
class Reach:
    """Arcs from m start poses to the trajectory (see :meth:`SingleArcs.reach`)."""

    ok: NDArray[np.bool_]
    u: FloatArray
    point: FloatArray
    s: FloatArray
    steering: FloatArray


class SingleArcs:
    """The single arcs from start poses to the points of one :class:`Table`.

    ``d`` the wheelbase, ``lam_max`` the steering limit [rad], ``s_max`` the longest step [m].
    Keeps the last single-start tabulation: the searches of one planning cycle (normal, final
    approach, perfect estimate) start from the same estimate.
    """

    def __init__(self, table: Table, d: float, lam_max: float, s_max: float) -> None:
        self.table = table
        self.d = d
        self.lam_max = lam_max
        self.s_max = s_max
        # table points within reach of one step: the arc is at most s_max long, and the
        # trajectory between two points s_max apart is at most ~s_max * pi / 2 long
        self.window = int(math.ceil(2.0 * s_max / table.du)) + 2
        # the last single-start tabulation of reach (key, arrays)
        self._cache: tuple[_Key, _Tabulation] | None = None
        self._scan_steps: dict[tuple[int, int], NDArray[np.int_]] = {}  # _tabulate's offsets

    def reach(
        self,
        starts: FloatArray,
        s_target: FloatArray,
        i0: NDArray[np.int_] | None = None,
        stride: int = 1,
        past_goal: float = 0.0,
        shortest: bool = False,
    ) -> Reach:
        """For each start pose (m, 3) ``[x, y, theta]``: the trajectory point farthest along the
        trajectory, ahead of the start's projection, that one arc of length ``<= s_target[i]``
        within the steering limit reaches (step 1 of the module docstring).

        One start pose with many targets is solved once (the arc length along the trajectory is
        tabulated once and each target interpolated). ``i0`` are the starts' nearest table
        indices if known; ``stride`` > 1 scans every stride-th table point (recovery arcs);
        ``past_goal`` [m] lets the arc end that far on the straight continuation past the goal
        (``inf`` for recovery arcs; half the goal tolerance for the final approach);
        ``shortest`` picks the reachable point with the *shortest* arc instead (recovery arcs).
        """
        st = np.asarray(starts, dtype=float).reshape(-1, 3)
        targets = np.atleast_1d(np.asarray(s_target, dtype=float))
        m = max(len(st), len(targets))
        row_of = np.zeros(m, dtype=int) if len(st) == 1 else np.arange(m)
        if len(targets) == 1 and m > 1:
            targets = np.full(m, targets[0])
        tb = self.table
        if i0 is None:
            i0 = tb.nearest(st[:, :2])
        w = self.window // stride + 2
        n_end = min(tb.n, tb.n_goal + int(math.floor(min(past_goal, 1e6) / tb.du + 1e-9)))
        key = None
        if len(st) == 1:
            # one start with many targets: the searches of one cycle (normal, final approach,
            # perfect estimate) start from the same estimate
            key = (st.tobytes(), int(np.asarray(i0)[0]), stride, n_end)
            if self._cache is not None and self._cache[0] == key:
                idx, s, lam, sufmin = self._cache[1]
                return self._pick(st, targets, row_of, idx, s, lam, sufmin, w, shortest)
        # the suffix minimum serves the farthest point (and the cache of one start) only
        idx, s, lam, sufmin = self._tabulate(
            st, i0, stride, n_end, w, suffix=not shortest or key is not None
        )
        if key is not None:
            self._cache = (key, (idx, s, lam, sufmin))
        return self._pick(st, targets, row_of, idx, s, lam, sufmin, w, shortest)

    def reach_one(self, x: FloatArray, s: float) -> tuple[float, float, float] | None:
        """``(s, lambda, u)`` of the arc from the pose ``x`` to the farthest trajectory point
        reachable with travel ``<= s`` (:meth:`reach` for one start and one travel), or None if
        nothing is reachable."""
        r = self.reach(np.asarray(x[:3], dtype=float)[None], np.array([s]))
        if not r.ok[0]:
            return None
        return float(r.s[0]), float(r.steering[0]), float(r.u[0])

    def _tabulate(
        self,
        st: FloatArray,
        i0: NDArray[np.int_],
        stride: int,
        n_end: int,
        w: int,
        suffix: bool = True,
    ) -> tuple[NDArray[np.int_], FloatArray, FloatArray, FloatArray | None]:
        """Table indices (r, w) ahead of each start, the arc length of the single arc to each
        (inf where none within the steering limit), its steering, and (with ``suffix``) the
        suffix minimum of the arc lengths."""
        tb = self.table
        steps = self._scan_steps.get((stride, w))
        if steps is None:
            steps = self._scan_steps[(stride, w)] = stride * np.arange(w)[None, :]
        i0 = np.asarray(i0)
        idx = i0[:, None] + steps
        inside: NDArray[np.bool_] | None = None  # None: the whole scan is before n_end
        if int(i0.max()) + int(steps[0, -1]) >= n_end:
            inside = idx < n_end
            idx = np.minimum(idx, n_end - 1)
            # the last point of the trajectory (the goal) is always in reach of the scan
            last = np.argmax(~inside, axis=1)
            has_end = ~inside[:, -1] | (idx[:, -1] == n_end - 1)
            rr = np.flatnonzero(has_end & (last > 0))
            inside[rr, last[rr]] = True
        q = tb.pts[idx]  # (r, w, 2)
        rx = q[..., 0] - st[:, 0:1]
        ry = q[..., 1] - st[:, 1:2]
        chord = np.hypot(rx, ry)
        beta = np.arctan2(ry, rx) - st[:, 2:3]
        beta = wrap_angles(beta)
        d = self.d
        # steering_for_chord: tan(lambda) = 2 d sin(beta) / (c + 2 d cos(beta))
        lam = np.arctan2(2.0 * d * np.sin(beta), chord + 2.0 * d * np.cos(beta))
        half = beta - lam  # zeta / 2
        valid = (np.abs(lam) <= self.lam_max) & (np.abs(half) < 0.45 * np.pi)
        valid &= chord > 1e-9
        if inside is not None:
            valid &= inside
        s = np.where(valid, chord / sinc_many(half), np.inf)
        if not suffix:
            return idx, s, lam, None
        sufmin = np.minimum.accumulate(s[:, ::-1], axis=1)[:, ::-1]
        return idx, s, lam, sufmin

    def _pick(
        self,
        st: FloatArray,
        targets: FloatArray,
        row_of: NDArray[np.int_],
        idx: NDArray[np.int_],
        s: FloatArray,
        lam: FloatArray,
        sufmin: FloatArray | None,
        w: int,
        shortest: bool,
    ) -> Reach:
        """The point of each row for each target (see :meth:`reach`).

        ``shortest`` picks a table point itself, no interpolation: its tabulated arc is the
        exact one (the same operations on the same numbers as the solution for an
        interpolated point below) and within the steering limit."""
        tb = self.table
        d = self.d
        single = len(st) == 1  # every target on the one row: plain indexing

        def at(a: NDArray[Any], jj: NDArray[np.int_]) -> NDArray[Any]:
            return a[0][jj] if single else a[row_of, jj]

        if shortest:
            j = np.argmin(s[row_of], axis=1)
            s_j = at(s, j)
            ok = s_j <= targets
            ia = at(idx, j)
            steer = np.where(ok, at(lam, j), 0.0)
            return Reach(ok, tb.u[ia], tb.pts[ia], np.where(ok, s_j, 0.0), steer)
        # largest j with sufmin[j] <= target (sufmin is non-decreasing along each row)
        assert sufmin is not None
        if len(st) == 1:
            j = np.searchsorted(sufmin[0], targets, side='right') - 1
        else:
            j = np.sum(sufmin <= targets[:, None], axis=1) - 1
        ok = j >= 0
        j = np.maximum(j, 0)
        j1 = np.minimum(j + 1, w - 1)
        s0, s1 = at(s, j), at(s, j1)
        step_ok = np.isfinite(s1) & (s1 > s0) & (j1 > j)
        gap = np.where(step_ok, s1, 1.0) - np.where(step_ok, s0, 0.0)
        frac = np.where(step_ok, (targets - s0) / gap, 0.0)
        frac = np.minimum(np.maximum(frac, 0.0), 1.0)
        ia, ib = at(idx, j), at(idx, j1)
        point = tb.pts[ia] + frac[:, None] * (tb.pts[ib] - tb.pts[ia])
        u = tb.u[ia] + frac * (tb.u[ib] - tb.u[ia])
        # exact (s, lambda) for the interpolated point
        sx = st[0] if single else st[row_of].T  # (3,) or (3, m)
        rx = point[:, 0] - sx[0]
        ry = point[:, 1] - sx[1]
        c = np.hypot(rx, ry)
        b = wrap_angles(np.arctan2(ry, rx) - sx[2])
        lam_e = np.arctan2(2.0 * d * np.sin(b), c + 2.0 * d * np.cos(b))
        s_e = c / sinc_many(b - lam_e)
        lam_e = np.minimum(np.maximum(lam_e, -self.lam_max), self.lam_max)
        return Reach(ok, u, point, np.where(ok, s_e, 0.0), np.where(ok, lam_e, 0.0))

    def turn_arcs(self, x: FloatArray, s: FloatArray, turn: float) -> Reach:
        """Arcs of constant steering ``turn`` and travels ``s`` from ``x``, as a :class:`Reach`
        (the recovery turns and manoeuvres of :mod:`viewplan_ros.planning.manoeuvres`)."""
        s = np.asarray(s, dtype=float)
        lam = np.full(len(s), float(turn))
        end = arc_points(np.asarray(x[:3])[None], np.array([turn]), np.array([1.0]), s, self.d)
        end = end[0]  # fractions of a unit travel = the travels themselves
        u = self.table.u[self.table.nearest(end)]
        return Reach(np.ones(len(s), dtype=bool), u, end, s, lam)

    def recovery(
        self, starts: FloatArray, side: FloatArray, i0: NDArray[np.int_]
    ) -> tuple[FloatArray, FloatArray]:
        """Steering and length of the recovery trajectory (3.2.2 step 3) from each start pose
        (worst position, outmost heading) lying on ``side`` (+1 left) of the trajectory: the
        shortest single arc within the steering limit that gets back onto the trajectory (then
        the robot follows the trajectory for the rest of ``s_max``), if one no longer than
        ``s_max`` exists, else ``s_max`` of full steering towards the trajectory."""
        rec = self.reach(
            starts,
            np.full(len(starts), self.s_max),
            i0=i0,
            stride=RS,
            past_goal=math.inf,
            shortest=True,
        )
        lam = np.where(rec.ok, rec.steering, -np.asarray(side) * self.lam_max)
        return lam, np.where(rec.ok, rec.s, self.s_max)
