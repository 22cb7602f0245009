"""``fault_relay`` node: seeded message faults between the detector and the localizer.

Subscribes ``detections_raw`` (the detector's output, remapped there by ``viewplan-bringup
--faults``) and republishes each batch on ``detections`` with the fate
:class:`viewplan_ros.evaluation.faults.FaultInjector` draws for it: dropped, NaN in one field of
one point, duplicated, reordered with the next batch, delayed by 1..``delay`` cycles
(``robot.cycle_time`` of the scenario, in simulated time), or passed. Its ``diagnostics`` count
what it received and injected (``received``, ``dropped``, ``nan``, ``duplicated``, ``reordered``,
``delayed``, ``passed``, ``forwarded``, ``held``); they are published periodically and after every
batch sent, so the last message always holds the final counts. The relay reads nothing of a batch
but its point layout (for the NaN); it injects faults, it filters none.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2, PointField

from viewplan_ros.core.errors import ParameterError
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.evaluation.faults import FaultInjector, FaultSpec, with_nan
from viewplan_ros.ros import contract
from viewplan_ros.ros.node_common import (
    RELIABLE_QOS,
    TELEMETRY_QOS,
    Param,
    declare_parameters,
    diagnostic_array,
    run_node,
)

PARAMS = (
    Param('scenario', '', 'Scenario file: its robot.cycle_time sets a cycle.', read_only=True),
    Param('drop', 0.0, 'Probability that a batch is dropped.', 0.0, 1.0, read_only=True),
    Param('delay', 0, 'Longest delay of a delayed batch [cycles].', 0, 100, read_only=True),
    Param('delay_prob', 0.3, 'Probability that a batch is delayed.', 0.0, 1.0, read_only=True),
    Param('dup', 0.0, 'Probability that a batch is sent twice.', 0.0, 1.0, read_only=True),
    Param(
        'reorder',
        0.0,
        'Probability that a batch is held and sent after the next one.',
        0.0,
        1.0,
        read_only=True,
    ),
    Param('nan', 0.0, 'Probability that one field of one point is NaN.', 0.0, 1.0, read_only=True),
    Param('seed', 0, 'Seed of the fault generator.', 0, 2**31 - 1, read_only=True),
    Param(
        'diagnostics_period',
        1.0,
        'Wall time between diagnostics [s].',
        0.05,
        60.0,
        read_only=True,
    ),
)

# the point fields a NaN may go into (the position and its covariance)
NAN_FIELDS = ('x', 'y', 'cxx', 'cyy')
_DTYPES = {PointField.FLOAT32: 'f4', PointField.FLOAT64: 'f8'}


@dataclass(frozen=True)
class RelayParams:
    """The relay's parameters (see PARAMS)."""

    scenario: str
    drop: float
    delay: int
    delay_prob: float
    dup: float
    reorder: float
    nan: float
    seed: int
    diagnostics_period: float


def nan_copy(msg: PointCloud2, rng: np.random.Generator) -> PointCloud2 | None:
    """A copy of ``msg`` with one of :data:`NAN_FIELDS` of one point set to NaN (None: no
    point, or no such float field)."""
    order = '>' if msg.is_bigendian else '<'
    offsets = {
        f.name: (int(f.offset), order + _DTYPES[int(f.datatype)])
        for f in msg.fields
        if f.name in NAN_FIELDS and int(f.datatype) in _DTYPES
    }
    done = with_nan(
        bytes(msg.data), int(msg.width) * int(msg.height), int(msg.point_step), offsets, rng
    )
    if done is None:
        return None
    out = copy.deepcopy(msg)
    out.data = done[0]
    out.is_dense = False
    return out


class FaultRelayNode(Node):
    """Relays ``detections_raw`` to ``detections`` through a :class:`FaultInjector`."""

    def __init__(self, **kwargs) -> None:
        super().__init__('fault_relay', **kwargs)
        p = declare_parameters(self, PARAMS, RelayParams)
        if not p.scenario:
            raise ParameterError('fault_relay: parameter scenario: a scenario file is required')
        try:
            spec = FaultSpec(p.drop, p.delay, p.delay_prob, p.dup, p.reorder, p.nan)
        except ValueError as exc:
            raise ParameterError(f'fault_relay: {exc}') from None
        cycle = load_scenario(p.scenario).robot.cycle_time
        self.injector: FaultInjector[PointCloud2] = FaultInjector(spec, cycle, p.seed)
        self.pub = self.create_publisher(PointCloud2, contract.DETECTIONS, RELIABLE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, TELEMETRY_QOS)
        self.create_subscription(
            PointCloud2, contract.DETECTIONS_RAW, self._on_batch, RELIABLE_QOS
        )
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self._tick, clock=steady)
        self.create_timer(p.diagnostics_period, self._diagnose, clock=steady)
        self.get_logger().info(f'faults: {spec.as_text()}, seed {p.seed}')

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_batch(self, msg: PointCloud2) -> None:
        self._send(self.injector.on_message(msg, self._now(), nan_copy))

    def _tick(self) -> None:
        self._send(self.injector.tick(self._now()))

    def _send(self, items: list[PointCloud2]) -> None:
        for m in items:
            self.pub.publish(m)
        if items:
            self._diagnose()

    def _diagnose(self) -> None:
        self.diag_pub.publish(diagnostic_array(self, self.injector.counters()))


def main(args=None) -> int:
    """Entry point of ``ros2 run viewplan_ros fault_relay``."""
    return run_node(lambda: FaultRelayNode(), args)


if __name__ == '__main__':
    from viewplan_ros.ros.node_common import exit_process  # skips the interpreter's teardown

    exit_process(main())
