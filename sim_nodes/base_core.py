"""Simulation core of the front-steer base with a pan head (no rclpy).

The base executes one command ``U = [s, lambda, psi]`` per cycle of the scenario's ``cycle_time``
T, moving the front wheel at the constant speed ``s / T`` along the arc of Eq. (1) and the pan
joint at ``psi / T``. The *executed* input is drawn once per command from Eq. (4)'s Gaussians
(:func:`viewplan_ros.core.motion.sample_input`, truncated at ``noise.truncate_sigma``); the
odometry only knows the *commanded* input and dead-reckons with it, propagating the covariance with
Eq. (3) (:func:`viewplan_ros.core.motion.predict`).

Any intermediate pose is exact, not integrated: a fraction ``tau`` of the cycle is the arc of the
command ``[tau s, lambda, tau psi]`` (the chord form of Eq. (1) is exact for every travel), so
sub-steps of any size land on the same arc.

Behaviour the node relies on (see docs/sim.md):

* viewpoints: the start-up pose (:meth:`BaseCore.start`) and the end of every cycle. Reaching a
  viewpoint with a pending command starts it at once; with none, the base stops there and waits
  (never extrapolates);
* commands: a command whose stamp is not newer than the one executing (or last executed) is stale
  and ignored; a newer one arriving while moving becomes the pending command (replacing an older
  pending one); arriving while waiting, it starts now;
* refusal: a command with missing or misnamed joints, a non-finite value,
  ``|s| > s_max`` (a negative travel reverses along the same arc: the planner's back-up
  manoeuvre), ``|lambda| > max_steering`` or a resulting pan ``|phi + psi| > pan_limit`` is
  refused, never clamped: the base halts where it is and stays stopped (a latched fault);
* collision: the true front-wheel position touching an obstacle region (the obstacle grown by the
  half width, section 3.1) is a collision; the arc is sampled every ``collision_step`` metres and
  the entry point found by bisection; the base halts there and stays stopped.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.ops import unary_union

from viewplan_ros.core import motion
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.types import FloatArray
from viewplan_ros.ros.contract import COMMAND_JOINTS, parse_command_fields

JOINT_NAMES = COMMAND_JOINTS  # the command contract's (viewplan_ros.ros.contract)
# Commands exactly at a limit are accepted; this absorbs the planner's floating-point rounding.
_LIMIT_TOLERANCE = 1e-9


class Mode(enum.Enum):
    """What the base is doing."""

    WAITING = 'waiting'  # at a viewpoint, no command
    MOVING = 'moving'  # executing a cycle
    STOPPED = 'stopped'  # latched fault (refused command or collision)


# --- events -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Viewpoint:
    """The base is at viewpoint ``index`` at ``time``: the capture instant t_k."""

    index: int
    time: float
    true_state: FloatArray  # [x, y, theta, phi]
    odom_state: FloatArray
    odom_cov: FloatArray  # 4x4, Eq. (3)


@dataclass(frozen=True)
class CycleStart:
    """Cycle ``index`` (viewpoint index -> index + 1) starts at ``time``."""

    index: int
    time: float
    commanded: FloatArray  # [s, lambda, psi]
    executed: FloatArray  # drawn from Eq. (4)
    stamp: float  # the command's header stamp [s]


@dataclass(frozen=True)
class Collision:
    """The true position entered obstacle region ``region`` at ``time``, at ``(x, y)``."""

    time: float
    x: float
    y: float
    region: int


@dataclass(frozen=True)
class Refusal:
    """A command was refused at ``time``; the base halted at ``(x, y)``."""

    time: float
    reason: str
    x: float
    y: float


@dataclass(frozen=True)
class GoalReached:
    """The true position came within the goal tolerance at a stop (viewpoint or halt)."""

    time: float
    distance: float


Event = Viewpoint | CycleStart | Collision | Refusal | GoalReached


@dataclass(frozen=True)
class CommandOutcome:
    """What :meth:`BaseCore.submit` did: ``status`` is started, pending, stale or refused."""

    status: str
    reason: str = ''
    events: tuple[Event, ...] = ()


@dataclass
class Counters:
    """Running totals reported in the diagnostics."""

    commands: int = 0
    started: int = 0
    replaced: int = 0
    stale: int = 0
    refused: int = 0
    cycles: int = 0
    viewpoints: int = 0
    collisions: int = 0
    path_length: float = 0.0
    min_clearance: float = math.inf


@dataclass
class _Cycle:
    index: int
    t0: float
    commanded: FloatArray
    executed: FloatArray
    stamp: float
    true0: FloatArray
    odom0: FloatArray
    cov0: FloatArray
    taus: FloatArray  # collision-check samples along the arc
    clearance: FloatArray  # distance of each sample to the obstacle regions [m]
    collision_tau: float | None = None
    collision_region: int = -1
    folded: int = field(default=0)  # samples already folded into the counters


# --- commands ---------------------------------------------------------------------------------


def parse_command(
    names: Sequence[str], positions: Sequence[float]
) -> tuple[FloatArray | None, str]:
    """``U = [s, lambda, psi]`` from a JointState's names and positions, or ``(None, reason)``:
    the command contract's rule (:func:`viewplan_ros.ros.contract.parse_command_fields`: each of
    ``travel``, ``steering`` and ``pan`` once, in any order, one finite position each)."""
    u = parse_command_fields(names, positions)
    if isinstance(u, str):
        return None, u
    return u, ''


def validate_command(u: FloatArray, pan_at_start: float, scenario: Scenario) -> str:
    """The reason to refuse ``u`` executed from a pan angle ``pan_at_start``, or ``''``."""
    s, lam, psi = (float(v) for v in u)
    robot, cam = scenario.robot, scenario.camera
    if not all(math.isfinite(v) for v in (s, lam, psi)):
        return f'non-finite command {[s, lam, psi]}'
    if abs(s) > robot.s_max + _LIMIT_TOLERANCE:
        what = 'reverse travel' if s < 0.0 else 'travel'
        return f'{what} s = {s:.6g} m exceeds s_max = {robot.s_max:g} m'
    if abs(lam) > robot.max_steering + _LIMIT_TOLERANCE:
        return (
            f'steering {math.degrees(lam):.4g} deg exceeds max_steering '
            f'{math.degrees(robot.max_steering):.4g} deg'
        )
    pan = pan_at_start + psi
    if abs(pan) > cam.pan_limit + _LIMIT_TOLERANCE:
        return (
            f'resulting pan {math.degrees(pan):.4g} deg (from {math.degrees(pan_at_start):.4g} '
            f'deg by {math.degrees(psi):.4g} deg) exceeds pan_limit '
            f'{math.degrees(cam.pan_limit):.4g} deg'
        )
    return ''


def arc_states(x0: FloatArray, u: FloatArray, taus: FloatArray, wheelbase: float) -> FloatArray:
    """States after the fractions ``taus`` of command ``u`` (N x 4), Eq. (1) in chord form.

    Vectorised :func:`viewplan_ros.core.motion.motion_model` with ``[tau s, lambda, tau psi]``.
    """
    s, lam, psi = u
    st = s * taus
    z = st * np.sin(lam) / wheelbase  # zeta, Eq. (1)
    half = 0.5 * z
    with np.errstate(divide='ignore', invalid='ignore'):
        g = np.where(np.abs(half) < 1e-4, 1.0 - half * half / 6.0, np.sin(half) / half)
    chord = st * g
    alpha = x0[2] + lam + half
    return np.stack(
        [
            x0[0] + chord * np.cos(alpha),
            x0[1] + chord * np.sin(alpha),
            x0[2] + z,
            x0[3] + psi * taus,
        ],
        axis=1,
    )


# --- the core ---------------------------------------------------------------------------------


class BaseCore:
    """The simulated base: feed it commands (:meth:`submit`) and time (:meth:`advance`)."""

    def __init__(
        self,
        scenario: Scenario,
        rng: np.random.Generator,
        start_time: float = 0.0,
        collision_step: float = 0.02,
        goal_tolerance: float = 0.3,
    ) -> None:
        self.scenario = scenario
        self.rng = rng
        self.noise = scenario.motion_noise
        self.cycle_time = float(scenario.robot.cycle_time)
        self.wheelbase = float(scenario.robot.wheelbase)
        self.collision_step = float(collision_step)
        self.goal_tolerance = float(goal_tolerance)
        self.regions = scenario.obstacle_regions()
        self._union = unary_union(self.regions) if self.regions else None
        if self._union is not None:
            shapely.prepare(self._union)
        st = scenario.start
        self._true = np.array([st.x, st.y, st.theta, 0.0])
        self._odom = self._true.copy()
        self._cov = np.zeros((4, 4))  # the start pose is known exactly
        self._steering = 0.0  # commanded steering of the current / last cycle
        self.time = float(start_time)
        self.mode = Mode.WAITING
        self.fault = ''
        self.started = False
        self.goal_reached_at: float | None = None
        self.viewpoint_index = -1
        self.counters = Counters()
        self._cycle: _Cycle | None = None
        self._pending: tuple[FloatArray, float] | None = None
        self._last_stamp: float | None = None
        self.counters.min_clearance = self._clearance(self._true[None, :2])[0]

    # --- state --------------------------------------------------------------------------------

    @property
    def tau(self) -> float:
        """Fraction of the current cycle done (0 when not moving)."""
        if self._cycle is None:
            return 0.0
        return min(max((self.time - self._cycle.t0) / self.cycle_time, 0.0), 1.0)

    @property
    def true_state(self) -> FloatArray:
        """True ``[x, y, theta, phi]`` now."""
        c = self._cycle
        if c is None:
            return self._true.copy()
        return arc_states(c.true0, c.executed, np.array([self.tau]), self.wheelbase)[0]

    def true_states_at(self, times: Sequence[float]) -> FloatArray:
        """True ``[x, y, theta, phi]`` (N x 4) at simulated ``times`` of the current cycle
        (clipped to it; the state now when not moving)."""
        c = self._cycle
        if c is None:
            return np.repeat(self._true[None, :], len(times), axis=0)
        taus = np.clip((np.asarray(times, dtype=float) - c.t0) / self.cycle_time, 0.0, 1.0)
        return arc_states(c.true0, c.executed, taus, self.wheelbase)

    def odometry(self) -> tuple[FloatArray, FloatArray]:
        """Dead-reckoned ``[x, y, theta, phi]`` and its 4x4 covariance now (Eq. 1, 3, 4)."""
        c = self._cycle
        if c is None:
            return self._odom.copy(), self._cov.copy()
        tau = self.tau
        part = np.array([tau * c.commanded[0], c.commanded[1], tau * c.commanded[2]])
        return motion.predict(c.odom0, c.cov0, part, self.wheelbase, self.noise)

    @property
    def steering(self) -> float:
        """Commanded steering angle [rad] (held after a cycle ends)."""
        return self._steering

    @property
    def speed(self) -> float:
        """Commanded speed of the front wheel [m/s]: s / T while moving, else 0."""
        return 0.0 if self._cycle is None else float(self._cycle.commanded[0]) / self.cycle_time

    @property
    def pan_rate(self) -> float:
        """Commanded pan rate [rad/s]: psi / T while moving, else 0."""
        return 0.0 if self._cycle is None else float(self._cycle.commanded[2]) / self.cycle_time

    @property
    def pending(self) -> bool:
        """A command is waiting for the next viewpoint."""
        return self._pending is not None

    def goal_distance(self) -> float:
        """True distance of the front wheel from the scenario goal [m]."""
        x = self.true_state
        return float(math.hypot(x[0] - self.scenario.goal[0], x[1] - self.scenario.goal[1]))

    # --- inputs -------------------------------------------------------------------------------

    def start(self) -> list[Event]:
        """The start-up viewpoint (index 0) at the current time; idempotent."""
        if self.started:
            return []
        self.started = True
        return self._arrive()

    def submit(
        self, names: Sequence[str], positions: Sequence[float], stamp: float
    ) -> CommandOutcome:
        """Hand the base a command (a JointState's names and positions, header stamp [s]); one
        that does not parse (:func:`parse_command`) is refused."""
        u, problem = parse_command(names, positions)
        return self._submit(u, problem, stamp)

    def submit_command(self, u: FloatArray, stamp: float) -> CommandOutcome:
        """Hand the base a parsed command ``U = [s, lambda, psi]`` stamped ``stamp`` [s] (the
        node's way: it parses the message once,
        :func:`viewplan_ros.ros.contract.parse_command`)."""
        return self._submit(np.asarray(u, dtype=float), '', stamp)

    def _submit(self, u: FloatArray | None, problem: str, stamp: float) -> CommandOutcome:
        self.counters.commands += 1
        if self.mode is Mode.STOPPED:
            self.counters.refused += 1
            return CommandOutcome('refused', f'base is stopped ({self.fault})')
        if u is None:
            return self._refuse(problem)
        if self._last_stamp is not None and stamp <= self._last_stamp:
            self.counters.stale += 1
            return CommandOutcome(
                'stale',
                f'stamp {stamp:.6f} s not newer than the last command ({self._last_stamp:.6f} s)',
            )
        pan_at_start = self._odom[3] if self._cycle is None else self._odom_end()[3]
        problem = validate_command(u, float(pan_at_start), self.scenario)
        if problem:
            return self._refuse(problem)
        events: list[Event] = list(self.start())
        if self.mode is Mode.WAITING:
            events.extend(self._begin(u, stamp))
            return CommandOutcome('started', '', tuple(events))
        if self._pending is not None:
            self.counters.replaced += 1
        self._pending = (u, stamp)
        return CommandOutcome('pending', '', tuple(events))

    @property
    def cycle_end(self) -> float | None:
        """Simulated time at which the current cycle reaches its viewpoint (None if not moving)."""
        return None if self._cycle is None else self._cycle.t0 + self.cycle_time

    def advance(self, dt: float) -> list[Event]:
        """Let ``dt`` seconds of simulated time pass; return the events in time order."""
        if not dt >= 0.0:
            raise ValueError(f'dt must be >= 0, got {dt!r}')
        return self._advance_to(self.time + dt)

    def skip_to_viewpoint(self) -> list[Event]:
        """Let the rest of the current cycle pass at once: simulated time jumps to the viewpoint
        it ends at (or to a collision on the way), exactly as :meth:`advance` would get there.
        Does nothing unless the base is moving. The events in time order."""
        end = self.cycle_end
        return [] if end is None else self._advance_to(end)

    def _advance_to(self, end: float) -> list[Event]:
        """Advance simulated time to ``end`` (not before now); the events in time order."""
        events: list[Event] = []
        while self._cycle is not None:
            c = self._cycle
            t_done = c.t0 + self.cycle_time
            t_hit = (
                math.inf if c.collision_tau is None else c.t0 + c.collision_tau * self.cycle_time
            )
            if min(t_done, t_hit) > end:
                break
            if t_hit <= t_done:
                self.time = t_hit
                events.extend(self._collide())
                break
            self.time = t_done
            self._finish_cycle()
            events.extend(self._arrive())
            if self._pending is not None:
                u, stamp = self._pending
                self._pending = None
                events.extend(self._begin(u, stamp))
        self.time = max(self.time, end)
        return events

    # --- internals ----------------------------------------------------------------------------

    def _odom_end(self) -> FloatArray:
        """Dead-reckoned state at the end of the current cycle (where a pending one starts)."""
        c = self._cycle
        assert c is not None
        return motion.motion_model(c.odom0, c.commanded, self.wheelbase)

    def _clearance(self, xy: FloatArray) -> FloatArray:
        """Distance of each point (N x 2) to the union of the obstacle regions [m]."""
        if self._union is None:
            return np.full(len(xy), math.inf)
        return shapely.distance(self._union, shapely.points(xy))

    def _begin(self, u: FloatArray, stamp: float) -> list[Event]:
        """Start a cycle from the current pose: draw the executed input (Eq. 4), plan checks."""
        executed = motion.sample_input(u, self.noise, self.rng, self.scenario.noise.truncate_sigma)
        n = max(1, math.ceil(abs(float(executed[0])) / self.collision_step))
        taus = np.linspace(0.0, 1.0, n + 1)
        pts = arc_states(self._true, executed, taus, self.wheelbase)
        index = self.viewpoint_index
        cycle = _Cycle(
            index=index,
            t0=self.time,
            commanded=np.asarray(u, dtype=float),
            executed=executed,
            stamp=float(stamp),
            true0=self._true.copy(),
            odom0=self._odom.copy(),
            cov0=self._cov.copy(),
            taus=taus,
            clearance=self._clearance(pts[:, :2]),
        )
        if self._union is not None:
            inside = shapely.intersects_xy(self._union, pts[:, 0], pts[:, 1])
            inside[0] = False  # the start of the cycle was checked when the base got there
            if inside.any():
                i = int(np.argmax(inside))
                cycle.collision_tau = self._bisect(executed, float(taus[i - 1]), float(taus[i]))
                hit = arc_states(
                    self._true, executed, np.array([cycle.collision_tau]), self.wheelbase
                )[0]
                cycle.collision_region = next(
                    (
                        k
                        for k, r in enumerate(self.regions)
                        if r.intersects(shapely.Point(hit[:2]))
                    ),
                    -1,
                )
        self._cycle = cycle
        self._steering = float(u[1])
        self._last_stamp = float(stamp)
        self.mode = Mode.MOVING
        self.counters.started += 1
        return [CycleStart(index, self.time, cycle.commanded.copy(), executed.copy(), stamp)]

    def _bisect(self, executed: FloatArray, lo: float, hi: float) -> float:
        """The first fraction in (lo, hi] whose true position touches a region (to 1e-6 m)."""
        assert self._union is not None
        step = max(abs(float(executed[0])), 1e-9)
        while (hi - lo) * step > 1e-6:
            mid = 0.5 * (lo + hi)
            p = arc_states(self._true, executed, np.array([mid]), self.wheelbase)[0]
            if shapely.intersects_xy(self._union, p[0], p[1]):
                hi = mid
            else:
                lo = mid
        return hi

    def _fold(self, upto_tau: float) -> None:
        """Add the executed part of the cycle to path length and clearance."""
        c = self._cycle
        assert c is not None
        done = c.taus <= upto_tau + 1e-12
        if done.any():
            self.counters.min_clearance = min(
                self.counters.min_clearance, float(c.clearance[done].min())
            )
        self.counters.path_length += abs(float(c.executed[0])) * upto_tau

    def _freeze(self) -> None:
        """Hold the current true and odometry state as the stopped state."""
        true = self.true_state
        odom, cov = self.odometry()
        if self._cycle is not None:
            self._fold(self.tau)
        self._true, self._odom, self._cov = true, odom, cov
        self._cycle = None

    def _finish_cycle(self) -> None:
        """End the current cycle exactly at its arc's end (true) and Eq. (1), (3) (odometry)."""
        c = self._cycle
        assert c is not None
        self._fold(1.0)
        self._true = arc_states(c.true0, c.executed, np.array([1.0]), self.wheelbase)[0]
        self._odom, self._cov = motion.predict(
            c.odom0, c.cov0, c.commanded, self.wheelbase, self.noise
        )
        self._cycle = None
        self.counters.cycles += 1
        self.mode = Mode.WAITING

    def _arrive(self) -> list[Event]:
        """At a viewpoint: count it, report it, check the goal."""
        self.viewpoint_index += 1
        self.counters.viewpoints += 1
        self.mode = Mode.WAITING
        events: list[Event] = [
            Viewpoint(
                self.viewpoint_index,
                self.time,
                self._true.copy(),
                self._odom.copy(),
                self._cov.copy(),
            )
        ]
        events.extend(self._check_goal())
        return events

    def _check_goal(self) -> list[Event]:
        """Report the goal once, the first time the base stops within the tolerance."""
        if self.goal_reached_at is not None:
            return []
        dist = self.goal_distance()
        if dist <= self.goal_tolerance:
            self.goal_reached_at = self.time
            return [GoalReached(self.time, dist)]
        return []

    def _collide(self) -> list[Event]:
        """Stop at the collision instant (latched) and report time and place."""
        c = self._cycle
        assert c is not None
        self._freeze()
        self.counters.min_clearance = 0.0
        self.counters.collisions += 1
        self._pending = None
        self.mode = Mode.STOPPED
        x, y = float(self._true[0]), float(self._true[1])
        self.fault = f'collision with obstacle region {c.collision_region} at ({x:.3f}, {y:.3f})'
        return [Collision(self.time, x, y, c.collision_region), *self._check_goal()]

    def _refuse(self, reason: str) -> CommandOutcome:
        """Refuse a command: halt where the base is now and latch the fault."""
        self.counters.refused += 1
        self._freeze()
        self._pending = None
        self.mode = Mode.STOPPED
        self.fault = f'refused command: {reason}'
        x, y = float(self._true[0]), float(self._true[1])
        return CommandOutcome('refused', reason, (Refusal(self.time, reason, x, y),))
