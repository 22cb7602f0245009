"""``base_sim``: the simulated front-steer base with a pan head, and the owner of simulated time.

A thin layer over :class:`sim_nodes.base_core.BaseCore`. A steady (real-time) timer ticks at
``publish_rate`` Hz; every tick advances simulated time by ``rate_factor / publish_rate`` seconds,
then publishes ``/clock``, the events of that interval (viewpoint triggers, collisions, the goal)
and the telemetry (``ground_truth``, ``odom``, ``joint_states``). If the process falls behind,
ticks are skipped and simulated time runs slower, never jumps: every node sees one consistent
clock. This node runs with ``use_sim_time: false`` (it *is* the clock) and refuses ``true``.

``lockstep`` (the default): simulated time waits for perception, as a simulator should whose
pipeline runs on a machine of any speed. From ``lockstep_after`` simulated seconds after each
viewpoint's trigger (but the start-up one's) until ``detections`` stamped with its capture have
come, simulated time stands still (at most ``hold_timeout`` real seconds, counted
``hold_timeouts``; ``lockstep_holds`` counts the viewpoints held). ``lockstep_after`` lies inside
the localizer's ``detection_timeout``, so that timeout fires only when detections are really
missing, never because the machine is slow, and the detections of a viewpoint are fused before the
command leaving the next one is planned, as :mod:`viewplan_ros.evaluation.monte_carlo` has it.
Nothing is held while no node publishes ``detections``. (Without it the outcome depended on the
machine's load: measured on a corridor_8m run beside two busy loops on 2 cores, the detector
stalled 2 s at its first pair, simulated time ran 9 viewpoints on, the prediction went out on every
timeout and the run ended ``no_safe_step`` after 1 fusion.) ``lockstep: false`` is a real robot's
timing: the pipeline keeps up or its answers come late.

``skip_ahead`` (``viewplan-bringup --rate max``): simulated time as fast as the pipeline allows.
The hold starts at each viewpoint's trigger (``lockstep_after`` 0): the localizer's
``detection_timeout``, counted in
simulated time, then never fires because the pipeline is slow, so the estimate for the next
viewpoint always has these detections fused, the planner plans from it and the detector's prior for
the next pair is that one estimate, in the order a fast enough pipeline has them in the timed mode.
(The start-up viewpoint is not held: the detector's prior for it is the start pose, which the
localizer publishes on its timeout when no detections have come, as in the timed mode.) (Without
the hold, time ran at ``rate_factor`` after each trigger; on a loaded machine most estimates went
out on the timeout, the command was planned without the last detections and the fused estimate
re-published for the same viewpoint raced the next images to the detector: measured on lab_13m
seeds 0-2, 28/33/29 viewpoints against 27/30/29 timed, 4 stops against 1.) As soon as the pipeline
has answered the viewpoint the current cycle left from (the command that leaves the next viewpoint
is pending, and ``detections`` stamped with that viewpoint's capture have come, so nothing of it is
still on its way), the rest of the cycle passes at once: simulated time jumps to the next
viewpoint, which is triggered, and the pending command starts there, exactly as the timed mode
would get there (the same arc, collisions and events; ``ground_truth`` also gets the skipped part
of the arc at the timed mode's spacing). Until then time runs at ``rate_factor`` as usual, so a
pipeline slower than a cycle finds the base waiting at the viewpoint, as in the timed mode, and
every timeout counted in simulated time means what it means there. (Skipping on the command alone
ran the base ahead of perception: a command planned from a prediction the localizer published on
its ``detection_timeout`` came before the detections, the jump timed out the next viewpoint at
once, and so on; measured, a corridor_8m run under load fused 12 of 22 viewpoints and ended
``no_safe_step``.) Only the stamps of ``detections`` are read; ``viewplan-bringup --faults``
remaps them to the detector's own output, ``detections_raw``, so a batch the fault relay drops on
purpose does not hold time.

Topics (relative, so ``-r __ns:=/robot1`` namespaces them; ``/clock`` is global):

* sub ``command`` (sensor_msgs/JointState): ``name [travel, steering, pan]``,
  ``position [s m, lambda rad, psi rad]``, header stamp = the viewpoint the command starts from;
* pub ``camera_trigger`` (geometry_msgs/PoseStamped, transient local): one per viewpoint, stamped
  with the capture instant t_k (the start-up one once a planner and a camera are there, see
  ``await_planner``, plus ``trigger_delay``); the pose is the *true* stereo head pose (pan axis
  at the camera height, yaw = theta + phi). It stands for the hardware trigger line of a real
  robot; only the camera simulator may read the pose;
* sub ``detections`` (sensor_msgs/PointCloud2), with ``lockstep`` or ``skip_ahead``: the header
  stamp;
* ``joint_states`` is also published at each capture instant, with the pan there, before the
  trigger: the detector then reads the pan at the capture itself, not interpolated across the
  corner where one cycle's pan motion ends and the next one's begins;
* pub ``ground_truth`` (PoseStamped, map), ``odom`` (nav_msgs/Odometry, odom -> base_link),
  ``joint_states`` (steering, pan: the commanded / dead-reckoned joint values), ``/clock``,
  ``diagnostics``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, PointCloud2

from sim_nodes import ros_messages as rm
from sim_nodes.base_core import (
    BaseCore,
    Collision,
    CycleStart,
    Event,
    GoalReached,
    Mode,
    Refusal,
    Viewpoint,
    validate_command,
)
from viewplan_ros.core.errors import ParameterError
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.ros import contract
from viewplan_ros.ros.node_common import (
    FUTURE_CYCLES,
    RELIABLE_QOS,
    TELEMETRY_QOS,
    Param,
    declare_parameters,
    diagnostic_array,
    latched_qos,
    refuse_changes_outside,
    run_node,
)

# /clock: only the newest time matters; reliable so that a reliable subscriber also matches
# (rclpy's own time source subscribes best effort, which a reliable publisher serves).
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
# Viewpoint triggers: every one matters, and a camera that starts late still gets the last one.
TRIGGER_QOS = latched_qos(1)

PARAMS = (
    Param('scenario', '', 'path of the scenario YAML (map and mission); required', read_only=True),
    Param('rate_factor', 20.0, 'simulated seconds per real second', 0.01, 1000.0),
    Param(
        'skip_ahead',
        False,
        'as fast as the pipeline allows (--rate max): once the next command is pending and the '
        "last viewpoint's detections have come, the rest of the cycle passes at once; "
        'rate_factor paces the time until then',
        read_only=True,
    ),
    Param(
        'lockstep',
        True,
        'simulated time stands still from lockstep_after after a viewpoint until its detections '
        "have come (at most hold_timeout): the outcome does not depend on the machine's speed",
        read_only=True,
    ),
    Param(
        'lockstep_after',
        0.5,
        'lockstep: simulated seconds after a capture before time waits for its detections; keep '
        "it below the localizer's detection_timeout [s]",
        0.0,
        60.0,
        read_only=True,
    ),
    Param(
        'hold_timeout',
        2.0,
        'lockstep and skip_ahead: the longest real time simulated time stands still at a '
        'viewpoint for its detections [s]',
        0.0,
        60.0,
        read_only=True,
    ),
    Param(
        'publish_rate',
        100.0,
        'real-time tick rate [Hz]: /clock, ground_truth, odom and joint_states once per tick',
        1.0,
        1000.0,
        read_only=True,
    ),
    Param('seed', 0, 'seed of the control-noise generator (Eq. 4)', 0, 2**31 - 1, read_only=True),
    Param('start_time', 0.0, 'simulated time at start-up [s]', 0.0, 1.0e9, read_only=True),
    Param(
        'trigger_delay',
        0.1,
        'real seconds after the awaited nodes are ready (or after start-up, with neither '
        'await_planner nor await_nodes) before the start-up viewpoint is triggered',
        0.0,
        60.0,
        read_only=True,
    ),
    Param(
        'await_planner',
        True,
        'hold the start-up viewpoint until some node publishes command (the planner is up) and '
        'one subscribes to camera_trigger; trigger_delay counts from then',
        read_only=True,
    ),
    Param(
        'await_nodes',
        [''],
        'node names that must be on the graph with readers of their own (then matched) before '
        'the start-up viewpoint, e.g. [stereo_camera_sim, segment_detector, recorder], with or '
        'without await_planner; a reader the base has not discovered cannot be waited for '
        'otherwise',
        read_only=True,
    ),
    Param(
        'collision_step',
        0.02,
        'arc length between collision checks [m] (the entry point is then bisected)',
        1.0e-4,
        0.5,
        read_only=True,
    ),
    Param(
        'goal_tolerance',
        0.3,
        'true distance from the goal that counts as reached [m]',
        0.0,
        100.0,
        read_only=True,
    ),
    Param('diagnostic_period', 1.0, 'real seconds between periodic diagnostics', 0.05, 60.0),
)


@dataclass(frozen=True)
class BaseSimParams:
    """The parameters of :data:`PARAMS`, read once."""

    scenario: str
    rate_factor: float
    skip_ahead: bool
    lockstep: bool
    lockstep_after: float
    hold_timeout: float
    publish_rate: float
    seed: int
    start_time: float
    trigger_delay: float
    await_planner: bool
    await_nodes: list[str]
    collision_step: float
    goal_tolerance: float
    diagnostic_period: float


class BaseSimNode(Node):
    """Executes commands on the simulated base, publishes time, truth, odometry and triggers."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('base_sim', **kwargs)
        self.params = declare_parameters(self, PARAMS, BaseSimParams)
        if self.get_parameter('use_sim_time').value:
            raise ParameterError(
                'base_sim: use_sim_time must be false (base_sim publishes /clock itself)'
            )
        if not self.params.scenario:
            raise ParameterError('base_sim: parameter scenario (a scenario YAML path) is required')
        self.scenario = load_scenario(self.params.scenario)
        self.core = BaseCore(
            self.scenario,
            np.random.default_rng(self.params.seed),
            start_time=self.params.start_time,
            collision_step=self.params.collision_step,
            goal_tolerance=self.params.goal_tolerance,
        )
        self._rate_factor = self.params.rate_factor
        self._skip_ahead = self.params.skip_ahead
        self._skips = 0
        self._hold_timeouts = 0
        self._lockstep_holds = 0
        self._hold_since: float | None = None  # monotonic wall time the current hold began
        self._hold_index = 0  # index of the last viewpoint triggered (0: the start-up one)
        self._held_out: float | None = None  # the viewpoint whose hold timed out
        self._telemetry_t: float | None = None  # stamp of the last telemetry published
        self._left_from: float | None = None  # capture time of the viewpoint last arrived at
        self._detected: float | None = None  # newest detections stamp (lockstep, skip_ahead)
        self._diag_period = self.params.diagnostic_period
        self._ticks = 0
        # tick from which trigger_delay counts (None: still awaiting the planner)
        self._ready_tick: int | None = (
            None if self.params.await_planner or any(self.params.await_nodes) else 0
        )
        self._last_diag_tick = 0
        self._last_collision: Collision | None = None
        self._last_refusal = ''
        self._malformed = 0
        self._last_malformed = ''

        self.clock_pub = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self.trigger_pub = self.create_publisher(PoseStamped, contract.CAMERA_TRIGGER, TRIGGER_QOS)
        self.truth_pub = self.create_publisher(PoseStamped, contract.GROUND_TRUTH, TELEMETRY_QOS)
        self.odom_pub = self.create_publisher(Odometry, contract.ODOM, TELEMETRY_QOS)
        self.joint_pub = self.create_publisher(JointState, contract.JOINT_STATES, TELEMETRY_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, TELEMETRY_QOS)
        self.command_sub = self.create_subscription(
            JointState, contract.COMMAND, self._on_command, RELIABLE_QOS
        )
        self._waits = self._skip_ahead or self.params.lockstep  # for detections, at viewpoints
        if self._waits:
            self.create_subscription(
                PointCloud2, contract.DETECTIONS, self._on_detections, RELIABLE_QOS
            )
        refuse_changes_outside(self, lambda _n, _v: None, self._reread)
        # A steady clock: the tick must not depend on /clock, which this node itself publishes.
        self._timer = self.create_timer(
            1.0 / self.params.publish_rate,
            self._tick,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        self.clock_pub.publish(rm.clock(self.core.time))
        self.get_logger().info(
            f"scenario '{self.scenario.name}' ({self.params.scenario}); "
            f'{self._rate_factor:g}x real time'
            + (', skipping ahead to each viewpoint once its command is pending' * self._skip_ahead)
            + f', cycle T = {self.core.cycle_time:g} s, '
            f'seed {self.params.seed}'
        )
        if self.params.await_planner:
            self.get_logger().info(
                'start-up viewpoint waits for a command publisher and a camera_trigger subscriber'
            )

    # --- callbacks ----------------------------------------------------------------------------

    def _reread(self) -> None:
        """Pick up a run-time change of rate_factor or diagnostic_period."""
        self._rate_factor = float(self.get_parameter('rate_factor').value)
        self._diag_period = float(self.get_parameter('diagnostic_period').value)

    def _tick(self) -> None:
        """One real-time tick: advance simulated time, publish /clock, events, telemetry."""
        self._ticks += 1
        dt = 0.0 if self._holding() else self._rate_factor / self.params.publish_rate
        events = self.core.advance(dt)
        t = self.core.time
        self.clock_pub.publish(rm.clock(t))
        if not self.core.started and self._startup_due():
            events.extend(self.core.start())
        self._handle(events)
        if t != self._telemetry_t:  # time stood still: nothing new to say
            self._publish_telemetry(t)
        if (self._ticks - self._last_diag_tick) >= self._diag_period * self.params.publish_rate:
            self._publish_diagnostics()

    def _holding(self) -> bool:
        """Simulated time stands still (``lockstep`` from ``lockstep_after`` after the trigger,
        ``skip_ahead`` from the trigger) until the detections of the viewpoint last triggered
        have come, for at most ``hold_timeout`` real seconds."""
        if not self._waits or self._left_from is None or not self._hold_index:
            return False
        if self._detected is not None and self._detected >= self._left_from - 1e-6:
            return False
        if self._held_out == self._left_from:
            return False  # this viewpoint's hold timed out already
        if self._hold_since is None:
            if not self._skip_ahead and (
                self.core.time < self._left_from + self.params.lockstep_after - 1e-9
                or self.count_publishers('detections') == 0  # nobody to wait for
            ):
                return False
            self._hold_since = time.monotonic()
            self._lockstep_holds += not self._skip_ahead
        if time.monotonic() - self._hold_since < self.params.hold_timeout:
            return True
        self._held_out = self._left_from
        self._hold_timeouts += 1
        self.get_logger().warning(
            f'no detections for the viewpoint at t = {self._left_from:.3f} s after '
            f'{self.params.hold_timeout:g} s: simulated time runs on'
        )
        return False

    def _startup_due(self) -> bool:
        """Whether to trigger the start-up viewpoint now (see ``await_planner``)."""
        if self._ready_tick is None:
            # Matched, not merely discovered: the graph learns of a reader before its writer
            # is matched to it, and a trigger sent in between is lost to that reader. Every
            # reader of the trigger and of joint_states (the detector needs the pan) must be
            # matched, and a planner's command writer must be matched to us.
            # Without await_planner only the named nodes are awaited (a recorder: the bag then
            # gets the start-up trigger; measured: 1 of 2 fresh CI runs lost it otherwise).
            planner_up = not self.params.await_planner or (
                self.command_sub.get_publisher_count() > 0
                and self.count_subscribers('camera_trigger') > 0
            )
            if not (
                planner_up
                and self._awaited_ready()
                and self._all_matched(self.trigger_pub, 'camera_trigger')
                and self._all_matched(self.joint_pub, 'joint_states')
            ):
                return False
            self._ready_tick = self._ticks
        return (
            self._ticks - self._ready_tick >= self.params.trigger_delay * self.params.publish_rate
        )

    def _awaited_ready(self) -> bool:
        """Every node of ``await_nodes`` is in the graph with subscriptions of its own.

        A node's name reaches the graph with its participant, before its constructor has made
        its readers; ``/clock`` and ``/parameter_events`` come with the node itself. Once its own
        readers are discovered here, they are matched to this node's writers (checked next) and,
        as discovery between two participants goes, to the other nodes' writers too."""
        awaited = [n for n in self.params.await_nodes if n]
        if not awaited:
            return True
        present = {(name, ns) for name, ns in self.get_node_names_and_namespaces()}
        ns = self.get_namespace()
        for name in awaited:
            if (name, ns) not in present:
                return False
            try:
                subs = self.get_subscriber_names_and_types_by_node(name, ns)
            except Exception:  # noqa: BLE001 - gone from the graph again
                return False
            if not any(topic not in ('/clock', '/parameter_events') for topic, _ in subs):
                return False
        return True

    def _all_matched(self, publisher, topic: str) -> bool:
        return publisher.get_subscription_count() >= self.count_subscribers(topic)

    def _on_command(self, msg: JointState) -> None:
        """Hand a command to the core; log what became of it.

        A command the base cannot execute is counted (``malformed``, the reason in
        ``last_malformed``) and ignored, and the base carries on: it finishes the cycle it is in
        and waits at the next viewpoint for a good command, so bad input never moves it and never
        stops it for good. Malformed: what :func:`viewplan_ros.ros.contract.parse_command` refuses
        (missing, repeated or unknown joints, lengths that differ, non-finite values), a command
        beyond the robot's limits (:func:`sim_nodes.base_core.validate_command`: ``|s| <=
        s_max``, forward or reverse, max_steering, the resulting pan), and a stamp more than two
        cycles ahead of simulated time (it would make every later command look stale). A stamp
        not after the last command's is the core's ``stale``.
        """
        parsed = contract.parse_command(msg)
        problem = parsed if isinstance(parsed, str) else ''
        if not problem:
            stamp, u = parsed
            problem = validate_command(u, self._pan_at_start(), self.scenario)
            ahead = stamp - self.core.time
            if not problem and ahead > FUTURE_CYCLES * self.core.cycle_time:
                problem = f'stamp {stamp:.6f} s is {ahead:.3f} s ahead of simulated time'
        if problem:
            self._malformed += 1
            self._last_malformed = problem
            self.get_logger().warning(f'command ignored: {problem}')
            self._publish_diagnostics()
            return
        outcome = self.core.submit_command(u, stamp)  # parsed once, above
        log = self.get_logger()
        if outcome.status == 'stale':
            log.warning(f'ignored a stale command: {outcome.reason}')
            self._publish_diagnostics()
        elif outcome.status == 'refused' and not outcome.events:
            log.error(f'command refused: {outcome.reason}')
            self._publish_diagnostics()
        elif outcome.status == 'pending':
            log.debug(f'command stamped {stamp:.3f} s pending for the next viewpoint')
        self._handle(list(outcome.events))
        if outcome.status == 'pending':
            self._maybe_skip()

    def _on_detections(self, msg: PointCloud2) -> None:
        """``lockstep``, ``skip_ahead``: the newest stamp the pipeline has answered (nothing else
        is read)."""
        stamp = rm.from_time(msg.header.stamp)
        if math.isfinite(stamp) and (self._detected is None or stamp > self._detected):
            self._detected = stamp
        self._maybe_skip()

    def _maybe_skip(self) -> None:
        """``skip_ahead``: the rest of the cycle at once once the pipeline has answered the
        viewpoint the cycle left from (see the module text)."""
        end = self.core.cycle_end
        if not (self._skip_ahead and end is not None and self.core.pending):
            return
        if self._left_from is None or self._detected is None:
            return
        if self._detected < self._left_from - 1e-6:
            return
        # the skipped part of the true path, at the spacing the timed mode publishes it
        step = self._rate_factor / self.params.publish_rate
        times = np.arange(self.core.time + step, end, step)
        for t, x in zip(times, self.core.true_states_at(times), strict=True):
            self.truth_pub.publish(rm.pose_stamped(float(t), x[0], x[1], float(x[2])))
        events = self.core.skip_to_viewpoint()
        self._skips += 1
        t = self.core.time
        self.clock_pub.publish(rm.clock(t))
        self._handle(events)
        self._publish_telemetry(t)

    def _pan_at_start(self) -> float:
        """The commanded pan where a command received now would start: now if the base waits,
        else at the end of the current cycle."""
        odom, _ = self.core.odometry()
        # pan_rate is 0 while the base waits; while it moves, the rest of this cycle's increment
        remaining = (1.0 - self.core.tau) * self.core.cycle_time
        return float(odom[3]) + self.core.pan_rate * remaining

    # --- output -------------------------------------------------------------------------------

    def _handle(self, events: Sequence[Event]) -> None:
        """Publish triggers and log collisions, refusals and the goal (diagnostics at once)."""
        log = self.get_logger()
        urgent = False
        for ev in events:
            if isinstance(ev, Viewpoint):
                self._left_from = ev.time
                self._hold_since = None
                self._hold_index = ev.index
                # the pan at the capture instant itself, before the trigger (see the module text)
                self.joint_pub.publish(
                    rm.joint_state(
                        ev.time, self.core.steering, float(ev.odom_state[3]), self.core.pan_rate
                    )
                )
                x = ev.true_state
                self.trigger_pub.publish(
                    rm.pose_stamped(
                        ev.time, x[0], x[1], float(x[2] + x[3]), self.scenario.camera.height
                    )
                )
                log.debug(f'viewpoint {ev.index} at t = {ev.time:.3f} s')
                urgent = True
            elif isinstance(ev, CycleStart):
                log.info(
                    f'cycle {ev.index} at t = {ev.time:.3f} s: s = {ev.commanded[0]:.3f} m, '
                    f'steering = {math.degrees(ev.commanded[1]):.2f} deg, '
                    f'pan += {math.degrees(ev.commanded[2]):.2f} deg'
                )
                urgent = True  # the mode is moving now: bringup reads it at the goal
            elif isinstance(ev, Collision):
                self._last_collision = ev
                log.error(
                    f'COLLISION at t = {ev.time:.3f} s at ({ev.x:.3f}, {ev.y:.3f}) m with '
                    f'obstacle region {ev.region}; the base stops'
                )
                urgent = True
            elif isinstance(ev, Refusal):
                self._last_refusal = ev.reason
                log.error(
                    f'command refused at t = {ev.time:.3f} s: {ev.reason}; the base stops at '
                    f'({ev.x:.3f}, {ev.y:.3f}) m'
                )
                urgent = True
            elif isinstance(ev, GoalReached):
                log.info(f'goal reached at t = {ev.time:.3f} s (distance {ev.distance:.3f} m)')
                urgent = True
        if urgent:
            self._publish_diagnostics()

    def _publish_telemetry(self, t: float) -> None:
        """ground_truth, odom and joint_states at simulated time t."""
        self._telemetry_t = t
        x = self.core.true_state
        self.truth_pub.publish(rm.pose_stamped(t, x[0], x[1], float(x[2])))
        odom, cov = self.core.odometry()
        self.odom_pub.publish(
            rm.odometry(t, odom, cov, self.core.speed, self.core.steering, self.core.wheelbase)
        )
        self.joint_pub.publish(
            rm.joint_state(t, self.core.steering, float(odom[3]), self.core.pan_rate)
        )

    def _publish_diagnostics(self) -> None:
        """The counters and state as one DiagnosticStatus, stamped with simulated time."""
        self._last_diag_tick = self._ticks
        core, c = self.core, self.core.counters
        values: dict[str, Any] = {
            'mode': core.mode.value,
            'sim_time': f'{core.time:.6f}',
            'rate_factor': self._rate_factor,
            'skip_ahead': self._skip_ahead,
            'skips': self._skips,
            'hold_timeouts': self._hold_timeouts,
            'lockstep_holds': self._lockstep_holds,
            'viewpoints': c.viewpoints,
            'cycles': c.cycles,
            'commands': c.commands,
            'started': c.started,
            'pending': core.pending,
            'replaced': c.replaced,
            'stale': c.stale,
            'refused': c.refused,
            'last_refusal': self._last_refusal,
            'malformed': self._malformed,
            'last_malformed': self._last_malformed,
            'collisions': c.collisions,
            'collision': ''
            if self._last_collision is None
            else (
                f't={self._last_collision.time:.6f} x={self._last_collision.x:.4f} '
                f'y={self._last_collision.y:.4f} region={self._last_collision.region}'
            ),
            'goal_reached': core.goal_reached_at is not None,
            'goal_time': '' if core.goal_reached_at is None else f'{core.goal_reached_at:.6f}',
            'goal_distance': f'{core.goal_distance():.4f}',
            'path_length': f'{c.path_length:.4f}',
            'min_clearance': f'{c.min_clearance:.4f}',
        }
        level = DiagnosticStatus.ERROR[0] if core.mode is Mode.STOPPED else DiagnosticStatus.OK[0]
        message = core.fault if core.mode is Mode.STOPPED else core.mode.value
        arr = diagnostic_array(self, values, level=level, message=message)
        arr.header.stamp = rm.to_time(core.time)  # simulated time, not this node's wall clock
        self.diag_pub.publish(arr)


def main(args: list[str] | None = None) -> int:
    """``ros2 run viewplan_ros base_sim --ros-args -p scenario:=FILE``."""
    return run_node(BaseSimNode, args)


if __name__ == '__main__':
    from viewplan_ros.ros.node_common import exit_process  # skips the interpreter's teardown

    exit_process(main())
