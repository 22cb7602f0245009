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

The rules above and the hand-over are :class:`viewplan_ros.planning.command_policy.PlannerCore`
(plain Python, unit-tested without DDS); this node is the ROS plumbing around it: parameters,
QoS, the subscription, publishing, timers, the reader matching and diagnostics.

The pan angle ``phi`` is not part of a base pose: the planner keeps it as the sum of the pan
increments it commanded, which is exact when the pan servo is (``sigma_pan = 0``, the paper's
setting); with a noisy pan the localizer's estimate would have to be carried too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import TYPE_CHECKING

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
from viewplan_ros.planning.config import PlannerConfig
from viewplan_ros.ros import contract
from viewplan_ros.ros import convert as ros_convert
from viewplan_ros.ros import markers as ros_markers
from viewplan_ros.ros.node_common import (
    COMMAND_QOS,  # re-exported: the name users and docs know it by
    LATCHED_QOS,
    LATCHED_READER_QOS,
    TELEMETRY_QOS,
    Param,
    declare_parameters,
    diagnostic_array,
    log_lines,
    run_node,
    stamp_far_ahead,
)

if TYPE_CHECKING:
    from viewplan_ros.planning.command_policy import Command, Decision, LogLine

# The viewpoints and ellipses accumulate over a run: latched so RViz joining late sees them all.
MARKER_QOS = LATCHED_QOS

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
    """Thin ROS layer around :class:`~viewplan_ros.planning.command_policy.PlannerCore` (the
    rules of the module text) and its
    :class:`~viewplan_ros.planning.viewpoint.ViewpointPlanner`."""

    def __init__(self, **kwargs) -> None:
        super().__init__('planner', **kwargs)
        self.p = declare_parameters(self, PARAMS, PlannerParams)
        if not self.p.scenario:
            raise ParameterError('planner: parameter scenario: a scenario file is required')
        self.scenario = load_scenario(self.p.scenario)
        self.cycle_time = self.scenario.robot.cycle_time
        self.awaited = [n for n in self.p.await_subscribers if n]
        self.layers = ros_markers.ViewpointLayers()
        self.last_plan_ms = 0.0  # the last pose planned from: parsed, planned, commanded

        self.command_pub = self.create_publisher(JointState, contract.COMMAND, COMMAND_QOS)
        self.path_pub = self.create_publisher(Path, contract.TARGET_TRAJECTORY, LATCHED_QOS)
        self.map_pub = self.create_publisher(MarkerArray, contract.MARKERS, MARKER_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, TELEMETRY_QOS)
        self.create_subscription(
            PoseWithCovarianceStamped, contract.POSE, self._on_pose, LATCHED_READER_QOS
        )
        self.create_timer(0.1 * self.cycle_time, self._check_held)  # on the node's (sim) clock
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._diagnose, clock=steady)
        if self.awaited:
            self.create_timer(0.01, self._release, clock=steady)
        # The planning library (scipy, shapely: most of this node's start-up) after the readers
        # and writers exist: DDS matches them meanwhile, so base_sim's start-up viewpoint need
        # not wait for the import, and a pose that comes during it waits in the reader's queue.
        from viewplan_ros.planning.command_policy import PlannerCore, PolicyConfig
        from viewplan_ros.planning.trajectory import plan_target_trajectory
        from viewplan_ros.planning.viewpoint import ViewpointPlanner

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
        policy = PolicyConfig(
            cycle_time=self.cycle_time,
            stale_age=self.p.stale_age,
            stamp_tolerance=self.p.stamp_tolerance,
            restamp_timeout=self.p.restamp_timeout,
            max_consecutive_stops=self.p.max_consecutive_stops,
        )
        state_file = FilePath(self.p.state_file) if self.p.state_file else None
        self.core = PlannerCore(self.planner, policy, state_file)
        self.add_post_set_parameters_callback(self._on_params)
        self._log(self.core.resume())

        resend = self.core.take_resend()
        if resend is not None:
            self._publish(resend)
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
                self.core.stale_age = float(change.value)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _log(self, lines: tuple[LogLine, ...]) -> None:
        log_lines(self.get_logger(), lines)
        error = self.core.take_save_error()
        if error:
            self.get_logger().error(error)

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        t0 = time.perf_counter()
        parsed = ros_convert.parse_pose(msg)
        if isinstance(parsed, str):
            self.core.counts.malformed_poses += 1
            self.get_logger().warning(f'pose ignored: {parsed}')
            return
        stamp, xyt, cov3 = parsed
        if not self.core.running:
            return
        now = self._now()
        if stamp_far_ahead(stamp, now, self.cycle_time):
            # a pose stamped beyond any viewpoint the localizer can predict: planned from, it
            # would make every real pose after it look stale
            self.core.counts.future_poses += 1
            self.get_logger().warning(
                f'pose stamped {stamp:.3f} s ignored: {stamp - now:.1f} s ahead of the clock'
            )
            return
        self._act(self.core.on_pose(stamp, xyt, cov3, now), t0)

    def _check_held(self) -> None:
        """Plan from a held re-stamped pose that no new viewpoint followed (see
        :mod:`viewplan_ros.planning.pose_gate`)."""
        decision = self.core.check_held(self._now())
        if decision is not None:
            self._act(decision)

    def _act(self, decision: Decision, t0: float | None = None) -> None:
        """Log, publish the command, draw the plan and report what the core decided; ``t0``:
        when the pose decided on was received (``perf_counter``), for ``last_plan_ms``."""
        self._log(decision.logs)
        if decision.command is not None:
            self._publish(decision.command)
        if t0 is not None and decision.plan is not None:
            self.last_plan_ms = round(1e3 * (time.perf_counter() - t0), 3)
        if decision.plan is not None and decision.x is not None and decision.cov3 is not None:
            plan, x = decision.plan, decision.x
            self.layers.add_estimate(decision.stamp, x[:2], decision.cov3[:2, :2])
            if decision.kind == 'step':
                self.layers.add_viewpoint(
                    decision.stamp, plan.viewpoint[:2], plan.predicted_cov[:2, :2]
                )
            if self.p.publish_markers:
                self.map_pub.publish(self.layers.message(decision.stamp))
        if decision.changed:
            self._diagnose()

    def _publish(self, command: Command) -> None:
        """Publish a command now, or hold it until its readers are matched."""
        ready = self.core.held is None and self._readers_matched()
        out = self.core.offer(command, ready)
        if out is not None:
            self.command_pub.publish(
                contract.command_message(out.stamp, out.array, self.cycle_time)
            )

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
        if self.core.held is None:
            return
        out = self.core.release(self._readers_matched())
        if out is not None:
            self.command_pub.publish(
                contract.command_message(out.stamp, out.array, self.cycle_time)
            )

    def _diagnose(self) -> None:
        values, level = self.core.diagnostics()
        values_ms = {**values, 'last_plan_ms': self.last_plan_ms}
        self.diag_pub.publish(diagnostic_array(self, values_ms, level, self.core.state))


def main(args=None) -> int:
    """Entry point of ``ros2 run viewplan_ros planner``."""
    return run_node(lambda: PlannerNode(), args)


if __name__ == '__main__':
    from viewplan_ros.ros.node_common import exit_process  # skips the interpreter's teardown

    exit_process(main())
