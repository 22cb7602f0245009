"""``localizer`` node: the retroactive EKF of Fig. 9 over DDS.

Subscribes ``command`` (the input executed from each viewpoint), ``detections`` (triangulated
landmarks, stamped with the image capture time) and ``camera_trigger`` (its stamp only: the
capture instants); publishes ``pose`` (transient local) for the
newest viewpoint by the rule of :mod:`viewplan_ros.estimation.localizer`, and ``diagnostics``.
Malformed, non-finite, late beyond the history, duplicate and out-of-order inputs are counted and
ignored; ``diagnostics`` is published periodically and after every detection batch, so its last
message counts every batch received.

Restart hand-over (``state_file``, set by ``viewplan-bringup``): every estimate published on
``pose`` is also written to this JSON file (viewpoint number, stamp, state, covariance, whether
the stamp is a capture instant; written to a temporary file and renamed, so it is always whole).
A localizer that starts and finds the file resumes from that estimate
(:meth:`~viewplan_ros.estimation.localizer.LocalizerCore.resume`) instead of the scenario's start
pose, and logs it. (``pose`` is transient local, but DDS keeps that history in the writer: it dies
with the process, so a restarted localizer cannot read its own last pose back from DDS.) The
command leaving that viewpoint comes from the planner's transient-local ``command`` history:
a resumed localizer subscribes ``command`` with transient-local durability to get it (it then
matches only transient-local publishers such as the planner; a fresh one subscribes volatile,
matching any publisher). Without ``state_file`` (the default ``''``) a restarted localizer
starts from the start pose again. A state file that cannot be written is logged and counted
(``state_write_errors``); the node goes on.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2

from viewplan_ros.core.chi2 import CHI2_999_2DOF
from viewplan_ros.core.ekf import LONE_GATE_CHI2
from viewplan_ros.core.errors import ParameterError
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.estimation.localizer import (
    Estimate,
    LocalizerConfig,
    LocalizerCore,
    RosDetection,
)
from viewplan_ros.ros import contract
from viewplan_ros.ros import convert as ros_convert
from viewplan_ros.ros import detections as ros_detections
from viewplan_ros.ros.node_common import (
    COMMAND_QOS,
    LATCHED_READER_QOS,
    POSE_QOS,
    RELIABLE_QOS,
    TELEMETRY_QOS,
    Param,
    declare_parameters,
    diagnostic_array,
    run_node,
    stamp_far_ahead,
)

PARAMS = (
    Param(
        'scenario',
        '',
        'Scenario file (map, robot, noise): the start pose and the landmarks.',
        read_only=True,
    ),
    Param(
        'history',
        8,
        'Viewpoints kept for retroactive fusion: how many cycles late a '
        'detection may arrive and still be fused.',
        2,
        64,
        read_only=True,
    ),
    Param(
        'detection_timeout',
        1.5,
        'Seconds (simulated) after the capture at a viewpoint to wait '
        'for its detections before publishing the prediction without them [s].',
        0.0,
        60.0,
    ),
    Param(
        'stamp_tolerance',
        0.75,
        'Largest difference between a detection stamp and a '
        'viewpoint capture stamp that still matches them [s].',
        1e-6,
        30.0,
        read_only=True,
    ),
    Param(
        'initial_sigma_xy',
        0.01,
        'Standard deviation of the start position [m].',
        0.0,
        10.0,
        read_only=True,
    ),
    Param(
        'initial_sigma_theta_deg',
        0.5,
        'Standard deviation of the start heading [deg].',
        0.0,
        180.0,
        read_only=True,
    ),
    Param(
        'gate_chi2',
        CHI2_999_2DOF,
        'Chi-square gate on each landmark innovation (2 dof); 0 disables it.',
        0.0,
        1e6,
        read_only=True,
    ),
    Param(
        'lone_gate_chi2',
        LONE_GATE_CHI2,
        'Chi-square gate on a landmark fused alone (2 dof, 95 %: nothing else in its batch '
        'can show its association wrong); 0 leaves it to gate_chi2.',
        0.0,
        1e6,
        read_only=True,
    ),
    Param(
        'accept_out_of_order',
        False,
        'Fuse a detection batch older than one already fused '
        '(exact by replay) instead of counting it as out_of_order.',
        read_only=True,
    ),
    Param(
        'second_order',
        True,
        'Add the second-order input-noise term to Eq. (3) (keeps the '
        'filter consistent; see docs/estimation.md).',
        read_only=True,
    ),
    Param(
        'box_covariance',
        True,
        'Try a batch the gate rejects again under the prior widened to hold the last '
        "command's truncated input box, which Eq. (3) does not (see docs/estimation.md).",
        read_only=True,
    ),
    Param(
        'diagnostics_period',
        1.0,
        'Wall-clock period of diagnostics [s].',
        0.05,
        60.0,
        read_only=True,
    ),
    Param(
        'state_file',
        '',
        'Restart hand-over: write each published estimate here and resume from it when '
        "starting with the file present ('' = none).",
        read_only=True,
    ),
)


@dataclass(frozen=True)
class LocalizerParams:
    """The localizer's parameters, read once at start-up (see PARAMS for their meaning)."""

    scenario: str
    history: int
    detection_timeout: float
    stamp_tolerance: float
    initial_sigma_xy: float
    initial_sigma_theta_deg: float
    gate_chi2: float
    lone_gate_chi2: float
    accept_out_of_order: bool
    second_order: bool
    box_covariance: bool
    diagnostics_period: float
    state_file: str


class LocalizerNode(Node):
    """Thin ROS layer around :class:`~viewplan_ros.estimation.localizer.LocalizerCore`."""

    def __init__(self, **kwargs) -> None:
        super().__init__('localizer', **kwargs)
        p = declare_parameters(self, PARAMS, LocalizerParams)
        if not p.scenario:
            raise ParameterError('localizer: parameter scenario: a scenario file is required')
        config = LocalizerConfig(
            history=p.history,
            detection_timeout=p.detection_timeout,
            stamp_tolerance=p.stamp_tolerance,
            initial_sigma_xy=p.initial_sigma_xy,
            initial_sigma_theta=float(np.radians(p.initial_sigma_theta_deg)),
            gate_chi2=p.gate_chi2 or None,
            lone_gate_chi2=p.lone_gate_chi2 or None,
            accept_out_of_order=p.accept_out_of_order,
            second_order=p.second_order,
            box_covariance=p.box_covariance,
        )
        scenario = load_scenario(p.scenario)
        self.cycle_time = scenario.robot.cycle_time
        self.core = LocalizerCore(scenario, config)
        self.state_file = Path(p.state_file) if p.state_file else None
        self.resumed = 0
        self.state_write_errors = 0
        if self.state_file is not None and self.state_file.exists():
            self._resume(self.state_file)
        # detection messages refused while parsing: a NaN/inf number (counted with the filter's
        # non_finite batches), or anything else wrong with the cloud (malformed_detections)
        self.malformed = {'command': 0, 'detections': 0, 'non_finite': 0, 'future_stamps': 0}
        self.published = 0
        self.batches = 0  # detections messages received, whatever became of them
        self.last_fuse_ms = 0.0  # the last batch: parsed, fused and its pose published
        self.started = False
        self.add_post_set_parameters_callback(self._on_params)

        self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, contract.POSE, POSE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, TELEMETRY_QOS)
        # resumed: transient local, to get the commands missed while down (see above)
        command_qos = RELIABLE_QOS
        if self.resumed:
            command_qos = COMMAND_QOS
        self.create_subscription(JointState, contract.COMMAND, self._on_command, command_qos)
        self.create_subscription(
            PointCloud2, contract.DETECTIONS, self._on_detections, RELIABLE_QOS
        )
        # only the trigger's stamp is used (the capture instant); its pose is the simulator's truth
        self.create_subscription(
            PoseStamped, contract.CAMERA_TRIGGER, self._on_trigger, LATCHED_READER_QOS
        )
        # Wall-clock timers: simulated time may run 20x faster than a sim-time timer could tick.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self._tick, clock=steady)
        self.create_timer(p.diagnostics_period, self._diagnose, clock=steady)
        # ekf imports filterpy (and with it scipy.stats, 1 s of a loaded core) only when it first
        # fuses, so that the planner, which needs just LocalizerConfig, does not pay for it. This
        # node fuses, so it pays now, not at the first detections, but after its readers and
        # writers exist: DDS matches them meanwhile, so base_sim's start-up viewpoint need not
        # wait for the import, and what arrives during it waits in the readers' queues (measured
        # on corridor_8m --rate max, interleaved: start -> viewpoint 0 lower in 8 of 9 pairs).
        import filterpy.kalman  # noqa: F401

    def _on_params(self, changes) -> None:
        for change in changes:
            if change.name == 'detection_timeout':
                self.core.config.detection_timeout = float(change.value)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_command(self, msg: JointState) -> None:
        parsed = contract.parse_command(msg)
        if isinstance(parsed, str):
            self.malformed['command'] += 1
            self.get_logger().warning(f'command ignored: {parsed}')
            return
        stamp, u = parsed
        if self._from_future('command', stamp):
            return
        if not self.core.on_command(stamp, u, received=self._now()):
            self.get_logger().warning(f'command stamped {stamp:.3f} s ignored (stale or bad)')
        self._tick()

    def _on_trigger(self, msg: PoseStamped) -> None:
        stamp = ros_convert.from_time(msg.header.stamp)
        if self._from_future('capture', stamp):
            return
        if not self.core.on_capture(stamp):
            self.get_logger().warning(f'capture at {stamp:.3f} s matches no viewpoint')
        self._tick()

    def _from_future(self, what: str, stamp: float) -> bool:
        """A capture or command stamped more than ``FUTURE_CYCLES`` cycles ahead of the clock:
        counted (``future_stamps``) and ignored. Taken as the next viewpoint's, it would stamp
        the published pose there and leave every real capture after it unmatched."""
        now = self._now()
        if stamp_far_ahead(stamp, now, self.cycle_time):
            self.malformed['future_stamps'] += 1
            self.get_logger().warning(
                f'{what} stamped {stamp:.3f} s ignored: {stamp - now:.1f} s ahead of the clock'
            )
            self._diagnose()
            return True
        return False

    def _on_detections(self, msg: PointCloud2) -> None:
        t0 = time.perf_counter()
        self.batches += 1
        try:
            stamp, rows = ros_detections.from_pointcloud2(msg)
        except ValueError as exc:
            # ros_detections says 'non-finite' for a NaN or infinite field of a point
            kind = 'non_finite' if 'non-finite' in str(exc) else 'detections'
            self.malformed[kind] += 1
            self.get_logger().warning(f'detections ignored: {exc}')
            self._diagnose()
            return
        batch = [RosDetection(r.landmark_id, np.array([r.x, r.y]), r.cov) for r in rows]
        outcome = self.core.on_detections(stamp, batch)
        if outcome not in ('fused', 'fused_late', 'empty'):
            self.get_logger().warning(f'detections stamped {stamp:.3f} s ignored: {outcome}')
        self._tick()
        self.last_fuse_ms = round(1e3 * (time.perf_counter() - t0), 3)
        self._diagnose()  # at most one batch per cycle: the last diagnostics hold every batch

    def _tick(self) -> None:
        now = self._now()
        if not self.started:
            if now <= 0.0 and self.get_parameter('use_sim_time').value:
                return  # no /clock yet
            self.started = True
        estimate = self.core.due(now)
        if estimate is not None:
            self._publish(estimate)

    def _publish(self, e: Estimate) -> None:
        self.pose_pub.publish(ros_convert.pose_message(e.stamp, e.x, e.cov))
        self.published += 1
        if self.state_file is not None:
            try:
                write_state(self.state_file, e)
            except OSError as exc:
                self.state_write_errors += 1
                if self.state_write_errors == 1:
                    self.get_logger().error(f'state_file {self.state_file}: {exc}')

    def _resume(self, path: Path) -> None:
        try:
            state = json.loads(path.read_text(encoding='utf-8'))
            self.core.resume(
                int(state['index']),
                float(state['stamp']),
                np.array(state['x'], dtype=float),
                np.array(state['cov'], dtype=float),
                bool(state['anchored']),
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            self.get_logger().error(
                f'state_file {path}: cannot resume ({exc}); starting from the start pose'
            )
            return
        self.resumed = 1
        self.get_logger().warning(
            f'resumed from {path}: viewpoint {state["index"]} at {state["stamp"]:.3f} s, '
            f'x = {state["x"][0]:.3f} m, y = {state["x"][1]:.3f} m'
        )

    def _diagnose(self) -> None:
        core = self.core.counters()
        counters = {
            **core,
            'non_finite': core.get('non_finite', 0) + self.malformed['non_finite'],
            'published': self.published,
            'batches': self.batches,
            'last_fuse_ms': self.last_fuse_ms,
            'resumed': self.resumed,
            'state_write_errors': self.state_write_errors,
            'malformed_command': self.malformed['command'],
            'future_stamps': self.malformed['future_stamps'],
            'malformed_detections': self.malformed['detections'],
        }
        if self.core.viewpoint is not None:
            counters['viewpoint'] = self.core.viewpoint
        self.diag_pub.publish(diagnostic_array(self, counters))


def write_state(path: Path, e: Estimate) -> None:
    """The hand-over file of ``state_file``: written whole (temporary file, then renamed)."""
    state = {
        'index': int(e.index),
        'stamp': float(e.stamp),
        'x': [float(v) for v in e.x],
        'cov': [[float(v) for v in row] for row in e.cov],
        'anchored': bool(e.anchored),
    }
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(state), encoding='utf-8')
    os.replace(tmp, path)


def main(args=None) -> int:
    """Entry point of ``ros2 run viewplan_ros localizer``."""
    return run_node(lambda: LocalizerNode(), args)


if __name__ == '__main__':
    from viewplan_ros.ros.node_common import exit_process  # skips the interpreter's teardown

    exit_process(main())
