"""The planner node's command policy without ROS: which pose is planned from, what is commanded.

:class:`PlannerCore` wraps a :class:`~viewplan_ros.planning.viewpoint.ViewpointPlanner` and
decides, for every ``pose`` the ``planner`` node receives, whether to plan from it and which
``command`` leaves the viewpoint. The rules (the node's module text,
:mod:`viewplan_ros.nodes.planner_node`, says why each matters):

* A pose not newer than the one last planned from is refused (``stale_poses``); the viewpoint
  planned from, published again with a newer stamp, is refused and held (``restamped_poses``,
  :mod:`viewplan_ros.planning.pose_gate`); a held pose that no new viewpoint follows within
  ``restamp_timeout`` is planned from after all (``restamp_timeouts``, :meth:`check_held`).
* After the first command, a pose older than ``stale_age`` is not planned from: a stop
  (``s = 0``, no pan change) stamped with it (``stale_poses`` and ``observe_stops``). The start
  pose is exempt.
* A plan: ``goal`` ends the run (``goal_reached``); ``step`` is commanded; ``stop`` commands
  ``[0, 0, pan]``, and after ``max_consecutive_stops`` stops in a row without progress
  (:class:`~viewplan_ros.planning.viewpoint.StopCounter`) the run ends ``no_safe_step``.
* Held commands (:meth:`offer`, :meth:`release`): a command waits while its readers are not
  all matched (``held_commands``); a newer one replaces one still held.
* Hand-over (``state_file``): the stamp planned from, the pan, the state and the last command
  are written (a temporary file, then renamed) before each command leaves; a core that starts
  with the file present resumes from it (:meth:`resume`) and sends that command again
  (:meth:`take_resend`, ``resent_commands``).

The pan angle ``phi`` is the sum of the commanded pan increments. What the core decides comes
back as a :class:`Decision` (the command to publish, the plan, the log lines); the node
publishes, logs and draws markers. Clock times (``now``) are the node's clock, in seconds.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from viewplan_ros.core.types import FloatArray
from viewplan_ros.planning.pose_gate import PoseGate
from viewplan_ros.planning.viewpoint import Plan, StopCounter

RUNNING, GOAL_REACHED, NO_SAFE_STEP = 'running', 'goal_reached', 'no_safe_step'
STATES = (RUNNING, GOAL_REACHED, NO_SAFE_STEP)


class Planner(Protocol):
    """What the core plans with (:class:`~viewplan_ros.planning.viewpoint.ViewpointPlanner`)."""

    def plan(self, x: FloatArray, cov: FloatArray) -> Plan: ...


@dataclass(frozen=True)
class PolicyConfig:
    """The policy's settings (the node's parameters of the same names)."""

    cycle_time: float
    stale_age: float = 10.0
    stamp_tolerance: float = 0.75  # the localizer's (LocalizerConfig.stamp_tolerance)
    restamp_timeout: float = 0.0  # 0 = two cycles
    max_consecutive_stops: int = 5

    @property
    def held_timeout(self) -> float:
        """The restamp timeout in effect [s]."""
        return self.restamp_timeout if self.restamp_timeout > 0 else 2.0 * self.cycle_time


@dataclass
class PlannerCounts:
    """The planner's counters, in the order of its diagnostics."""

    plans: int = 0
    steps: int = 0
    stops: int = 0
    observe_stops: int = 0
    stale_poses: int = 0
    restamped_poses: int = 0
    restamp_timeouts: int = 0
    malformed_poses: int = 0  # counted by the node, which parses the messages
    future_poses: int = 0  # counted by the node, which checks stamps against its clock
    resumed: int = 0
    held_commands: int = 0
    resent_commands: int = 0
    state_write_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        """Every counter by name."""
        return asdict(self)


@dataclass(frozen=True)
class Handover:
    """The hand-over file (JSON, one object with these keys): the stamp planned from, the pan,
    the state, the stop row and the last command ``(stamp, [s, lambda, psi])``."""

    last_stamp: float | None
    phi: float
    state: str
    reason: str
    consecutive_stops: int
    stop_variance: float | None
    commanded: bool
    command: tuple[float, list[float]] | None


@dataclass(frozen=True)
class Command:
    """``U = [s, lambda, psi]`` leaving the viewpoint stamped ``stamp`` [s]."""

    stamp: float
    u: tuple[float, float, float]

    @property
    def array(self) -> FloatArray:
        """``U`` as an array."""
        return np.array(self.u, dtype=float)


@dataclass(frozen=True)
class LogLine:
    """A line for the node's log: ``level`` is info, warning or error."""

    level: str
    text: str


@dataclass(frozen=True)
class Decision:
    """What became of one pose (or held pose).

    ``kind``: ``ignored`` (the run is over), ``stale``, ``restamped``, ``observe_stop`` (older
    than ``stale_age``), or a plan's outcome: ``goal``, ``step``, ``stop``, ``no_safe_step``.
    ``stamp`` is the pose's; ``command`` is the command to publish (already in the hand-over
    file); ``plan``, ``x`` (the 4-state planned from) and ``cov3`` (its x, y, theta covariance)
    are set when a plan was made."""

    kind: str
    stamp: float  # of the pose decided on
    command: Command | None = None
    plan: Plan | None = None
    x: FloatArray | None = None
    cov3: FloatArray | None = None
    logs: tuple[LogLine, ...] = ()

    @property
    def changed(self) -> bool:
        """The planner's state or counters moved on (the node publishes diagnostics)."""
        return self.kind not in ('ignored', 'stale')


@dataclass
class PlannerCore:
    """The command policy of the module text around one viewpoint planner."""

    planner: Planner
    config: PolicyConfig
    state_file: Path | None = None
    counts: PlannerCounts = field(default_factory=PlannerCounts)

    def __post_init__(self) -> None:
        self.stale_age = self.config.stale_age  # may change at run time (a node parameter)
        self.phi = 0.0  # pan relative to the body: the sum of commanded increments
        self.gate = PoseGate(self.config.cycle_time, self.config.stamp_tolerance)
        self.state = RUNNING
        self.reason = ''
        self.stops = StopCounter()  # stops in a row without progress
        self.commanded = False  # a command has left (here or, resumed, before the restart)
        self.last_command: Command | None = None  # kept in the hand-over file
        self.held: Command | None = None  # a command waiting for its readers
        self._resend = False
        self._save_error = ''

    @property
    def running(self) -> bool:
        """Neither the goal reached nor given up."""
        return self.state == RUNNING

    # --- poses --------------------------------------------------------------------------------

    def on_pose(self, stamp: float, xyt: FloatArray, cov3: FloatArray, now: float) -> Decision:
        """A well-formed pose, not stamped in the future, came at clock time ``now``."""
        if not self.running:
            return Decision('ignored', stamp)
        kind = self.gate.classify(stamp, xyt, cov3)
        if kind == 'stale':
            self.counts.stale_poses += 1  # already planned from this viewpoint (or older)
            return Decision('stale', stamp)
        if kind == 'restamped':
            # the viewpoint planned from, re-anchored to its capture instant: one command per
            # viewpoint (pose_gate); later poses are compared with this stamp. Held: planned
            # from after all if no new viewpoint follows (check_held)
            self.counts.restamped_poses += 1
            self.gate.restamped(stamp, xyt, cov3, now)
            self.save()
            return Decision('restamped', stamp)
        return self._plan_or_observe(stamp, xyt, cov3, now)

    def check_held(self, now: float) -> Decision | None:
        """Plan from a held re-stamped pose that no new viewpoint followed within the restamp
        timeout (see :mod:`viewplan_ros.planning.pose_gate`); None if there is none due."""
        if not self.running:
            return None
        held = self.gate.overdue(now, self.config.held_timeout)
        if held is None:
            return None
        stamp, xyt, cov3 = held
        self.counts.restamp_timeouts += 1
        note = LogLine(
            'warning',
            f'pose stamped {stamp:.3f} s, taken for a re-stamp, was followed by no new viewpoint '
            f'for {self.config.held_timeout:g} s: planning from it',
        )
        decision = self._plan_or_observe(stamp, xyt, cov3, now)
        return replace(decision, logs=(note, *decision.logs))

    def _plan_or_observe(
        self, stamp: float, xyt: FloatArray, cov3: FloatArray, now: float
    ) -> Decision:
        if self.commanded and now - stamp > self.stale_age:
            self.counts.stale_poses += 1
            self.counts.observe_stops += 1
            note = LogLine(
                'warning',
                f'pose stamped {stamp:.3f} s not planned from: {now - stamp:.2f} s old '
                f'(stale_age {self.stale_age:g} s); stopping to observe afresh',
            )
            self.gate.planned(stamp, xyt, cov3, 0.0)
            command = self._command(stamp, np.zeros(3))
            return Decision('observe_stop', stamp, command, logs=(note,))
        return self._plan_from(stamp, xyt, cov3)

    def _plan_from(self, stamp: float, xyt: FloatArray, cov3: FloatArray) -> Decision:
        x = np.array([xyt[0], xyt[1], xyt[2], self.phi])
        cov = np.zeros((4, 4))
        cov[:3, :3] = cov3
        plan = self.planner.plan(x, cov)
        self.counts.plans += 1
        if plan.status != 'goal':
            travel = float(plan.command[0]) if plan.status == 'step' else 0.0
            self.gate.planned(stamp, xyt, cov3, travel)
        cov3 = np.asarray(cov3, dtype=float)
        if plan.status == 'goal':
            self.state = GOAL_REACHED
            self.reason = plan.reason
            self.save()
            note = LogLine('info', f'goal reached at ({x[0]:.2f}, {x[1]:.2f}): {plan.reason}')
            return Decision('goal', stamp, None, plan, x, cov3, (note,))
        if plan.status == 'step':
            self.stops.update('step', cov)
            self.counts.steps += 1
            return Decision('step', stamp, self._command(stamp, plan.command), plan, x, cov3)
        self.stops.update('stop', cov)
        self.counts.stops += 1
        self.reason = plan.reason
        if self.stops.count > self.config.max_consecutive_stops:
            self.state = NO_SAFE_STEP
            self.save()
            note = LogLine(
                'error', f'no safe step from ({x[0]:.2f}, {x[1]:.2f}): {plan.reason}; giving up'
            )
            return Decision('no_safe_step', stamp, None, plan, x, cov3, (note,))
        note = LogLine('warning', f'no safe step ({plan.reason}): stopping to observe')
        command = self._command(stamp, np.array([0.0, 0.0, plan.pan_increment]))
        return Decision('stop', stamp, command, plan, x, cov3, (note,))

    def _command(self, stamp: float, u: FloatArray) -> Command:
        """Commit to a command: the pan moves on and the hand-over file has it before it
        leaves (a restarted planner sends it again)."""
        self.phi += float(u[2])
        self.commanded = True
        s, lam, psi = (float(v) for v in u)
        self.last_command = Command(float(stamp), (s, lam, psi))
        self.save()  # before publishing: see the module text
        return self.last_command

    # --- holding commands for their readers ---------------------------------------------------

    def offer(self, command: Command, readers_matched: bool) -> Command | None:
        """The command to publish now, or None: it is held until :meth:`release` (its readers
        are not all matched, or an older command is still held, which it replaces: the base
        never had that one)."""
        if self.held is not None or not readers_matched:
            self.counts.held_commands += 1
            self.held = command
            return None
        return command

    def release(self, readers_matched: bool) -> Command | None:
        """The held command, once its readers are matched; None otherwise."""
        if self.held is None or not readers_matched:
            return None
        command, self.held = self.held, None
        return command

    # --- hand-over ----------------------------------------------------------------------------

    def handover(self) -> Handover:
        """What the hand-over file holds now."""
        cmd = self.last_command
        return Handover(
            last_stamp=self.gate.last_stamp,
            phi=self.phi,
            state=self.state,
            reason=self.reason,
            consecutive_stops=self.stops.count,
            stop_variance=self.stops.last,
            commanded=self.commanded,
            command=None if cmd is None else (cmd.stamp, list(cmd.u)),
        )

    def save(self) -> None:
        """Write the hand-over file whole. A failure is counted (``state_write_errors``) and
        planning goes on; the first one is kept for the node to log (:meth:`take_save_error`)."""
        if self.state_file is None:
            return
        tmp = self.state_file.with_name(self.state_file.name + '.tmp')
        try:
            tmp.write_text(json.dumps(asdict(self.handover())), encoding='utf-8')
            os.replace(tmp, self.state_file)
        except OSError as exc:
            self.counts.state_write_errors += 1
            if self.counts.state_write_errors == 1:
                self._save_error = f'state_file {self.state_file}: {exc}'

    def take_save_error(self) -> str:
        """The first failure to write the hand-over file, once; '' otherwise."""
        error, self._save_error = self._save_error, ''
        return error

    def resume(self) -> tuple[LogLine, ...]:
        """Take over a previous instance's state from the hand-over file, if there is one; the
        lines to log. A file that cannot be read leaves the core as it started."""
        path = self.state_file
        if path is None or not path.exists():
            return ()
        try:
            state = json.loads(path.read_text(encoding='utf-8'))
            last = state['last_stamp']
            last_stamp = None if last is None else float(last)
            phi = float(state['phi'])
            mode = str(state['state'])
            if mode not in STATES:
                raise ValueError(f'unknown state {mode!r}')
            if not np.isfinite(phi) or (last_stamp is not None and not np.isfinite(last_stamp)):
                raise ValueError('non-finite stamp or pan')
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return (
                LogLine('error', f'state_file {path}: cannot resume ({exc}); starting afresh'),
            )
        logs: list[LogLine] = []
        self.gate.last_stamp, self.phi, self.state = last_stamp, phi, mode
        self.reason = str(state.get('reason', ''))
        self.stops.count = int(state.get('consecutive_stops', 0))
        last_var = state.get('stop_variance')
        self.stops.last = None if last_var is None else float(last_var)
        self.commanded = bool(state.get('commanded', last_stamp is not None))
        cmd = state.get('command')
        try:
            if cmd is not None:
                c_stamp, c_u = float(cmd[0]), [float(v) for v in cmd[1]]
                if len(c_u) == 3 and np.all(np.isfinite([c_stamp, *c_u])):
                    self.last_command = Command(c_stamp, (c_u[0], c_u[1], c_u[2]))
                    self._resend = mode == RUNNING
        except (TypeError, ValueError, IndexError):
            logs.append(
                LogLine('error', f'state_file {path}: bad command {cmd!r}; not sent again')
            )
        self.counts.resumed = 1
        logs.append(
            LogLine(
                'warning',
                f'resumed from {path}: last planned from {last_stamp}, pan {phi:.4f} rad, {mode}',
            )
        )
        return tuple(logs)

    def take_resend(self) -> Command | None:
        """The last command of the previous instance, to publish again once after a resume
        (counted ``resent_commands``); None if there is none or the run was over."""
        if not self._resend or self.last_command is None:
            return None
        self._resend = False
        self.counts.resent_commands += 1
        return self.last_command

    # --- diagnostics --------------------------------------------------------------------------

    def diagnostics(self) -> tuple[dict[str, int | str | bool], int]:
        """The diagnostics' values and level (0 OK, 2 ERROR: given up)."""
        level = 0 if self.state in (RUNNING, GOAL_REACHED) else 2
        values: dict[str, int | str | bool] = {
            **self.counts.as_dict(),
            'state': self.state,
            'reason': self.reason,
            'goal_reached': self.state == GOAL_REACHED,
            'no_safe_step': self.state == NO_SAFE_STEP,
        }
        return values, level
