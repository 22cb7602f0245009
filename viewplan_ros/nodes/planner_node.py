"""``planner`` node: the target trajectory at start-up, then one ``command`` per cycle.

At start-up it plans the off-line target trajectory (section 3.1) and publishes it on
``target_trajectory`` and the map layers on ``markers`` (both transient local, so RViz shows them
whenever it joins). Then, for every new ``pose`` (the localizer's estimate for the next viewpoint,
Fig. 9's e4), it runs the on-line viewpoint and landmark planner (sections 3.2-3.3) and publishes
the command that leaves that viewpoint, stamped with the viewpoint's capture time.

* The goal reached: no more commands; ``diagnostics`` says ``goal_reached``.
* No safe step: a stop command (``s = 0``, the pan of the landmark plan) so the robot observes
  again where it stands; after ``max_consecutive_stops`` of them in a row without progress (a stop
  whose estimate is no tighter than the last one's,
  :class:`viewplan_ros.planning.viewpoint.StopCounter`) it gives up and reports ``no_safe_step``
  with the reason. It never commands an unsafe step.
* A pose not newer than the one last planned from is refused and counted (``stale_poses``):
  at most one command leaves a viewpoint, and a plan is only ever made from the newest state.
  Nor is the viewpoint planned from when the localizer publishes it again with a newer stamp,
  its capture instant (``restamped_poses``; the rule and why it matters are in
  :mod:`viewplan_ros.planning.pose_gate`): a second command for one viewpoint made the localizer
  count a step the base never took. Such a pose that no new viewpoint follows within
  ``restamp_timeout`` (two cycles) is planned from after all (``restamp_timeouts``): taken
  wrongly for a re-stamp, it would leave the robot waiting for ever.
* A pose newer than that but, after the first command, older than ``stale_age`` seconds (the
  localizer or this planner was down, or far behind, while the base waited at that viewpoint)
  is not planned from either: the planner commands a stop (``s = 0``, no pan change) stamped
  with it, so the base stays where it is for a cycle and captures a fresh image there, and plans
  from the estimate that follows (counted ``stale_poses`` and ``observe_stops``). The start pose
  is exempt: the robot has not moved, and DDS discovery can delay the first pose by seconds of
  simulated time. The base executes only commands newer than the last one, so nothing ever
  drives on a plan made from a superseded estimate.

Restart hand-over (``state_file``, set by ``viewplan-bringup``): before each command is
published, the planner writes the stamp it plans from, the pan angle it keeps and its state to
this JSON file (a temporary file, then renamed). A planner that starts and finds the file
resumes from it: it refuses the latched ``pose`` if that viewpoint was already commanded (so it
never issues a second command for one viewpoint), treats the next one by the rules above (after
a restart it is usually older than ``stale_age``: a stop, then a fresh plan), and keeps the pan.
Written before publishing, with the command itself: a restarted planner publishes the last
command again (counted ``resent_commands``). The base executes only commands newer than its
last one, so a command it already had is ignored (and counted stale there), and one it never had
(the planner was killed between writing and publishing, or while the command was held) is
executed; without the resend the base waited at that viewpoint for ever, since no newer pose
comes while it stands (measured: a CI run, planner killed at viewpoint 4, 80 s timeout).
``command`` is published reliable and transient local (depth 10), so a
restarted localizer gets the commands it missed; volatile readers (base_sim) see no difference.
But a restarted planner can get the latched pose before the base has matched its new writer,
and a volatile reader misses what was published before it matched: with ``await_subscribers``
(bringup passes ``[base_sim, localizer]``) a command is held until every node named there has
a ``command`` reader and every reader is matched (counted ``held_commands``). (Measured before
this: after a planner restart the localizer had counted 113 viewpoints and the base 109, and
the run ended ``no_safe_step``.)

The pan angle ``phi`` is not part of a base pose: the planner keeps it as the sum of the pan
increments it commanded, which is exact when the pan servo is (``sigma_pan = 0``, the paper's
setting); with a noisy pan the localizer's estimate would have to be carried too.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from viewplan_ros.core.errors import ParameterError
from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.estimation.localizer import LocalizerConfig
from viewplan_ros.planning.pose_gate import PoseGate
from viewplan_ros.planning.trajectory import plan_target_trajectory
from viewplan_ros.planning.viewpoint import PlannerConfig, StopCounter, ViewpointPlanner
from viewplan_ros.ros import convert as ros_convert
from viewplan_ros.ros import markers as ros_markers
from viewplan_ros.ros.node_common import (
    LATCHED_QOS,
    LATCHED_READER_QOS,
    TELEMETRY_QOS,
    Param,
    declare_parameters,
    diagnostic_array,
    latched_qos,
    run_node,
    stamp_far_ahead,
)

# The viewpoints and ellipses accumulate over a run: latched so RViz joining late sees them all.
MARKER_QOS = LATCHED_QOS
# Commands: reliable like RELIABLE_QOS, and transient local so that a restarted localizer gets
# the commands it missed (a volatile reader, base_sim, matches it and gets only new ones).
COMMAND_QOS = latched_qos(10)

# The library's defaults are the node's defaults: one source for the evaluated configuration.
_DEFAULT = PlannerConfig()

PARAMS = (
    Param(
        'scenario',
        '',
        'Scenario file: the map, the robot, the noise model and the mission.',
        read_only=True,
    ),
    Param(
        's_min',
        _DEFAULT.s_min,
        'Shortest step worth commanding; below it the plan is a stop [m].',
        0.001,
        10.0,
        read_only=True,
    ),
    Param(
        's_step',
        _DEFAULT.s_step,
        'Decrement of the step length in the viewpoint search (3.2.2) [m].',
        0.001,
        1.0,
        read_only=True,
    ),
    Param(
        'k_sigma',
        _DEFAULT.k_sigma,
        "k of the estimate's k-sigma ellipse in the worst positions; the step's own input "
        'error adds the exact image of its truncated box (see docs/planning.md).',
        1.0,
        10.0,
        read_only=True,
    ),
    Param(
        'visibility_k_sigma',
        _DEFAULT.visibility_k_sigma,
        'k-sigma projected uncertainty '
        'that must lie inside the image for a landmark to count as visible (3.3).',
        1.0,
        10.0,
        read_only=True,
    ),
    Param(
        'goal_tolerance',
        _DEFAULT.goal_tolerance,
        'The goal is reached when the estimate is '
        'this close and no safe step onto the goal remains [m].',
        0.01,
        10.0,
        read_only=True,
    ),
    Param(
        'goal_settle',
        _DEFAULT.goal_settle,
        'The goal is reached at once when the estimate is this close [m].',
        0.0,
        10.0,
        read_only=True,
    ),
    Param(
        'goal_sigma',
        _DEFAULT.goal_sigma,
        'The goal is declared only when the estimate plus this many standard deviations of its '
        'position lies within goal_tolerance (0: the estimate alone).',
        0.0,
        10.0,
        read_only=True,
    ),
    Param(
        'stale_age',
        10.0,
        'After the first command, a pose stamped more than this before now is stale and '
        'refused [s].',
        0.1,
        600.0,
    ),
    Param(
        'stamp_tolerance',
        LocalizerConfig.stamp_tolerance,  # the localizer's default: the two must agree
        "The localizer's stamp_tolerance: a pose stamped less than cycle_time - 2 x this "
        'after the one planned from is that viewpoint re-published, not a new one [s].',
        0.0,
        30.0,
        read_only=True,
    ),
    Param(
        'restamp_timeout',
        0.0,
        'A pose taken for a re-stamp of the viewpoint planned from is planned from after all '
        'when no new viewpoint follows within this time [s] (0 = two cycles).',
        0.0,
        600.0,
        read_only=True,
    ),
    Param(
        'max_consecutive_stops',
        5,
        'Stop commands in a row without progress (no safe step, and the position variance not '
        "below 0.9 of the previous stop's) before giving up.",
        1,
        1000,
        read_only=True,
    ),
    Param(
        'publish_markers',
        True,
        'Publish viewpoints and 3-sigma ellipses on markers.',
        read_only=True,
    ),
    Param(
        'state_file',
        '',
        'Restart hand-over: the last planned stamp, pan and state, written before each '
        "command; resumed from when starting with the file present ('' = none).",
        read_only=True,
    ),
    Param(
        'await_subscribers',
        [''],
        'Node names whose command readers must be matched before a command is published, '
        'e.g. [base_sim, localizer]; a command waits until then',
        read_only=True,
    ),
)


@dataclass(frozen=True)
class PlannerParams:
    """The planner's parameters, read once at start-up (see PARAMS for their meaning)."""

    scenario: str
    s_min: float
    s_step: float
    k_sigma: float
    visibility_k_sigma: float
    goal_tolerance: float
    goal_settle: float
    goal_sigma: float
    stale_age: float
    stamp_tolerance: float
    restamp_timeout: float
    max_consecutive_stops: int
    publish_markers: bool
    state_file: str
    await_subscribers: list[str]


class PlannerNode(Node):
    """Thin ROS layer around :class:`~viewplan_ros.planning.viewpoint.ViewpointPlanner`."""

    def __init__(self, **kwargs) -> None:
        super().__init__('planner', **kwargs)
        self.p = declare_parameters(self, PARAMS, PlannerParams)
        if not self.p.scenario:
            raise ParameterError('planner: parameter scenario: a scenario file is required')
        self.scenario = load_scenario(self.p.scenario)
        self.map = PlanningMap.from_scenario(self.scenario)
        self.trajectory = plan_target_trajectory(self.scenario, self.map)  # PlanningError exits
        config = PlannerConfig(
            s_min=self.p.s_min,
            s_step=self.p.s_step,
            k_sigma=self.p.k_sigma,
            visibility_k_sigma=self.p.visibility_k_sigma,
            goal_tolerance=self.p.goal_tolerance,
            goal_settle=self.p.goal_settle,
            goal_sigma=self.p.goal_sigma,
        )
        self.planner = ViewpointPlanner(self.scenario, self.trajectory, config, self.map)
        self.cycle_time = self.scenario.robot.cycle_time
        self.stale_age = self.p.stale_age
        self.add_post_set_parameters_callback(self._on_params)

        self.phi = 0.0  # pan relative to the body: the sum of commanded increments
        self.gate = PoseGate(self.cycle_time, self.p.stamp_tolerance)  # one plan per viewpoint
        self.state = 'running'
        self.reason = ''
        self.counts = {
            'plans': 0,
            'steps': 0,
            'stops': 0,
            'observe_stops': 0,
            'stale_poses': 0,
            'restamped_poses': 0,
            'restamp_timeouts': 0,
            'malformed_poses': 0,
            'future_poses': 0,
            'resumed': 0,
            'held_commands': 0,
            'resent_commands': 0,
            'state_write_errors': 0,
        }
        self.awaited = [n for n in self.p.await_subscribers if n]
        self._held: JointState | None = None  # a command waiting for its readers
        # the last command (stamp, U), kept in the hand-over file and sent again on resume
        self.last_command: tuple[float, list[float]] | None = None
        self._resend = False
        self.stops = StopCounter()  # stops in a row without progress
        self.commanded = False  # a command has left (here or, resumed, before the restart)
        self.state_file = FilePath(self.p.state_file) if self.p.state_file else None
        if self.state_file is not None and self.state_file.exists():
            self._resume(self.state_file)
        self.viewpoints: list[np.ndarray] = []
        self.predicted: list[tuple[np.ndarray, np.ndarray]] = []
        self.estimated: list[tuple[np.ndarray, np.ndarray]] = []

        self.command_pub = self.create_publisher(JointState, 'command', COMMAND_QOS)
        self.path_pub = self.create_publisher(Path, 'target_trajectory', LATCHED_QOS)
        self.map_pub = self.create_publisher(MarkerArray, 'markers', MARKER_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, 'diagnostics', TELEMETRY_QOS)
        self.create_subscription(
            PoseWithCovarianceStamped, 'pose', self._on_pose, LATCHED_READER_QOS
        )
        self.restamp_timeout = (
            self.p.restamp_timeout if self.p.restamp_timeout > 0 else 2.0 * self.cycle_time
        )
        self.create_timer(0.1 * self.cycle_time, self._check_held)  # on the node's (sim) clock
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._diagnose, clock=steady)
        if self.awaited:
            self.create_timer(0.01, self._release, clock=steady)
        if self._resend and self.last_command is not None:
            self.counts['resent_commands'] += 1
            stamp, u = self.last_command
            self._publish(ros_convert.command_message(stamp, np.array(u), self.cycle_time))
        now = self._now()
        self.path_pub.publish(ros_markers.path_message(self.trajectory, now))
        self.map_pub.publish(ros_markers.map_markers(self.map, now))
        self.get_logger().info(
            f'target trajectory: {self.trajectory.length:.2f} m in '
            f'{len(self.trajectory.segments)} segments, '
            f'{self.trajectory.narrow_length:.2f} m narrow'
        )

    def _on_params(self, changes) -> None:
        for change in changes:
            if change.name == 'stale_age':
                self.stale_age = float(change.value)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        parsed = ros_convert.parse_pose(msg)
        if isinstance(parsed, str):
            self.counts['malformed_poses'] += 1
            self.get_logger().warning(f'pose ignored: {parsed}')
            return
        stamp, xyt, cov3 = parsed
        if self.state != 'running':
            return
        now = self._now()
        if stamp_far_ahead(stamp, now, self.cycle_time):
            # a pose stamped beyond any viewpoint the localizer can predict: planned from, it
            # would make every real pose after it look stale
            self.counts['future_poses'] += 1
            self.get_logger().warning(
                f'pose stamped {stamp:.3f} s ignored: {stamp - now:.1f} s ahead of the clock'
            )
            return
        kind = self.gate.classify(stamp, xyt, cov3)
        if kind == 'stale':
            self.counts['stale_poses'] += 1  # already planned from this viewpoint (or older)
            return
        if kind == 'restamped':
            # the viewpoint planned from, re-anchored to its capture instant: one command per
            # viewpoint (viewplan_ros.planning.pose_gate); later poses are compared with this
            # stamp. Held: planned from after all if no new viewpoint follows (_check_held)
            self.counts['restamped_poses'] += 1
            self.gate.restamped(stamp, xyt, cov3, now)
            self._save()
            self._diagnose()
            return
        self._plan_or_observe(stamp, xyt, cov3, now)

    def _plan_or_observe(
        self, stamp: float, xyt: np.ndarray, cov3: np.ndarray, now: float
    ) -> None:
        if self.commanded and now - stamp > self.stale_age:
            self.counts['stale_poses'] += 1
            self.counts['observe_stops'] += 1
            self.get_logger().warning(
                f'pose stamped {stamp:.3f} s not planned from: {now - stamp:.2f} s old '
                f'(stale_age {self.stale_age:g} s); stopping to observe afresh'
            )
            self.gate.planned(stamp, xyt, cov3, 0.0)
            self._command(stamp, np.zeros(3))
            self._diagnose()
            return
        self._plan_from(stamp, xyt, cov3)

    def _check_held(self) -> None:
        """Plan from a held re-stamped pose that no new viewpoint followed (see
        :mod:`viewplan_ros.planning.pose_gate`)."""
        if self.state != 'running':
            return
        now = self._now()
        held = self.gate.overdue(now, self.restamp_timeout)
        if held is None:
            return
        stamp, xyt, cov3 = held
        self.counts['restamp_timeouts'] += 1
        self.get_logger().warning(
            f'pose stamped {stamp:.3f} s, taken for a re-stamp, was followed by no new viewpoint '
            f'for {self.restamp_timeout:g} s: planning from it'
        )
        self._plan_or_observe(stamp, xyt, cov3, now)

    def _plan_from(self, stamp: float, xyt: np.ndarray, cov3: np.ndarray) -> None:
        x = np.array([xyt[0], xyt[1], xyt[2], self.phi])
        cov = np.zeros((4, 4))
        cov[:3, :3] = cov3
        plan = self.planner.plan(x, cov)
        self.counts['plans'] += 1
        if plan.status != 'goal':
            travel = float(plan.command[0]) if plan.status == 'step' else 0.0
            self.gate.planned(stamp, xyt, cov3, travel)
        self.estimated.append((x[:2].copy(), cov3[:2, :2].copy()))
        if plan.status == 'goal':
            self.state = 'goal_reached'
            self.reason = plan.reason
            self._save()
            self.get_logger().info(f'goal reached at ({x[0]:.2f}, {x[1]:.2f}): {plan.reason}')
        elif plan.status == 'step':
            self.stops.update('step', cov)
            self.counts['steps'] += 1
            self._command(stamp, plan.command)
            self.viewpoints.append(plan.viewpoint[:2].copy())
            self.predicted.append((plan.viewpoint[:2].copy(), plan.predicted_cov[:2, :2].copy()))
        else:
            self.stops.update('stop', cov)
            self.counts['stops'] += 1
            self.reason = plan.reason
            if self.stops.count > self.p.max_consecutive_stops:
                self.state = 'no_safe_step'
                self._save()
                self.get_logger().error(
                    f'no safe step from ({x[0]:.2f}, {x[1]:.2f}): {plan.reason}; giving up'
                )
            else:
                self.get_logger().warning(f'no safe step ({plan.reason}): stopping to observe')
                self._command(stamp, np.array([0.0, 0.0, plan.pan_increment]))
        if self.p.publish_markers:
            self.map_pub.publish(
                ros_markers.viewpoint_markers(
                    stamp, self.viewpoints, self.predicted, self.estimated
                )
            )
        self._diagnose()

    def _command(self, stamp: float, u: np.ndarray) -> None:
        self.phi += float(u[2])
        self.commanded = True
        self.last_command = (float(stamp), [float(v) for v in u])
        self._save()  # before publishing: see the module text
        self._publish(ros_convert.command_message(stamp, u, self.cycle_time))

    def _publish(self, msg: JointState) -> None:
        """Publish a command now, or hold it until its readers are matched."""
        if self._held is not None or not self._readers_matched():
            self.counts['held_commands'] += 1
            self._held = msg  # a newer command replaces one still held (the base never had it)
            return
        self.command_pub.publish(msg)

    def _readers_matched(self) -> bool:
        """Every node of ``await_subscribers`` has a ``command`` reader, all readers matched."""
        if not self.awaited:
            return True
        topic = self.command_pub.topic_name
        infos = self.get_subscriptions_info_by_topic(topic)
        names = {i.node_name for i in infos}
        return all(n in names for n in self.awaited) and (
            self.command_pub.get_subscription_count() >= len(infos)
        )

    def _release(self) -> None:
        if self._held is not None and self._readers_matched():
            msg, self._held = self._held, None
            self.command_pub.publish(msg)

    def _save(self) -> None:
        """Write the hand-over file (``state_file``), whole."""
        if self.state_file is None:
            return
        state = {
            'last_stamp': self.gate.last_stamp,
            'phi': self.phi,
            'state': self.state,
            'reason': self.reason,
            'consecutive_stops': self.stops.count,
            'stop_variance': self.stops.last,
            'commanded': self.commanded,
            'command': self.last_command,
        }
        tmp = self.state_file.with_name(self.state_file.name + '.tmp')
        try:
            tmp.write_text(json.dumps(state), encoding='utf-8')
            os.replace(tmp, self.state_file)
        except OSError as exc:  # logged and counted; planning goes on
            self.counts['state_write_errors'] += 1
            if self.counts['state_write_errors'] == 1:
                self.get_logger().error(f'state_file {self.state_file}: {exc}')

    def _resume(self, path: FilePath) -> None:
        """Take over a previous instance's state from its hand-over file."""
        try:
            state = json.loads(path.read_text(encoding='utf-8'))
            last = state['last_stamp']
            last_stamp = None if last is None else float(last)
            phi = float(state['phi'])
            mode = str(state['state'])
            if mode not in ('running', 'goal_reached', 'no_safe_step'):
                raise ValueError(f'unknown state {mode!r}')
            if not np.isfinite(phi) or (last_stamp is not None and not np.isfinite(last_stamp)):
                raise ValueError('non-finite stamp or pan')
        except (OSError, ValueError, KeyError, TypeError) as exc:
            self.get_logger().error(f'state_file {path}: cannot resume ({exc}); starting afresh')
            return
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
                    self.last_command = (c_stamp, c_u)
                    self._resend = mode == 'running'
        except (TypeError, ValueError, IndexError):
            self.get_logger().error(f'state_file {path}: bad command {cmd!r}; not sent again')
        self.counts['resumed'] = 1
        self.get_logger().warning(
            f'resumed from {path}: last planned from {last_stamp}, pan {phi:.4f} rad, {mode}'
        )

    def _diagnose(self) -> None:
        level = 0 if self.state in ('running', 'goal_reached') else 2
        values = {
            **self.counts,
            'state': self.state,
            'reason': self.reason,
            'goal_reached': self.state == 'goal_reached',
            'no_safe_step': self.state == 'no_safe_step',
        }
        self.diag_pub.publish(diagnostic_array(self, values, level, self.state))


def main(args=None) -> int:
    """Entry point of ``ros2 run viewplan_ros planner``."""
    return run_node(lambda: PlannerNode(), args)


if __name__ == '__main__':
    sys.exit(main())
