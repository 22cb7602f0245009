"""rosbag2 recorder: every topic, images included, to an MCAP bag written with ``rosbags``.

``ros2 bag`` (rosbag2's C++ recorder) is not available as a wheel, so this module records with
rclpy *raw* subscriptions: the callback receives the serialized CDR bytes, which go into the bag
unchanged (no deserialisation, no re-serialisation). The bag is a rosbag2 bag of version 9 with
MCAP storage and a ``metadata.yaml``, which ``ros2 bag info`` and ``ros2 bag play`` accept.

Topics:

* the system's topics (:data:`SYSTEM_TOPICS`, docs/interfaces.md) are subscribed at start-up,
  with the QoS their publishers offer (transient local for ``camera_trigger``, the stereo images
  and ``camera_info``, ``pose``, ``target_trajectory`` and ``markers``), so nothing published
  after the recorder starts is missed;
* every other topic is found by polling the graph (``get_topic_names_and_types``) every
  ``discovery_period`` seconds and subscribed with a QoS that matches all its publishers
  (reliable only if every publisher is, transient local only if every publisher is).

A topic's bag connection is created at its first message, with the QoS profiles its publishers
offer then (rosbag2's ``offered_qos_profiles``, which ``ros2 bag play`` uses to re-create the
publishers: a latched topic is replayed latched). Messages carry their receive time on this
node's clock (the system clock unless ``use_sim_time`` is set), as ``ros2 bag record`` does.

Reliable topics are subscribed *keep all*: a message the recorder's DDS reader has
acknowledged stays queued until the callback has written it (a keep-last queue would drop the
oldest when the recorder falls behind, after the publisher had been told it was delivered).

Ending: SIGINT and SIGTERM are caught by ``main`` as its first step
(:func:`viewplan_ros.ros.node_common.catch_stop_signals`; rclpy's handlers are disabled), and a
signal only asks the spin loop to stop. The recorder then *drains*: it keeps writing until no
message has arrived for :data:`QUIET_S`, at most :data:`DRAIN_S` (a second signal ends the drain at
once), so what was published before the signal and is still queued or in flight reaches the bag.
Quiet counts only once :data:`DISCOVERY_S` have passed since the last subscription was created:
discovery is two-sided, and a publisher may have matched a new subscription (and sent to it) before
the subscription has matched the publisher; a recorder stopped during start-up waits for that side
too. Then :class:`BagRecorder` writes the MCAP summary and ``metadata.yaml``
(:meth:`BagRecorder.close`, also called from ``destroy_node`` and on any error), always from the
main thread. A signal that arrives before the bag was opened ends the recorder without a bag
directory (it had subscribed to nothing yet). One that arrives before ``main`` runs ends the
process at once, with no bag, by the signal's default action: run as ``python -m``, the module sets
SIGINT's action back to the default before its imports, as Python's ``KeyboardInterrupt`` can be
lost there (ruamel.yaml, which rosbags imports, wraps the import of its C extension in a bare
``except:``; a SIGINT then left the recorder recording for ever). Only SIGKILL leaves a bag without
metadata.

``python -m viewplan_ros.nodes.recorder_node --output DIR [--topics T ...] [--exclude T ...]
[--ros-args ...]`` runs it alone; ``viewplan-bringup --record DIR`` runs it as a child process.
"""

from __future__ import annotations

import signal

if __name__ == '__main__':
    # Until main catches them, SIGINT ends the process at once like SIGTERM: not as a
    # KeyboardInterrupt, which a bare except in the imports below may swallow (see above).
    signal.signal(signal.SIGINT, signal.SIG_DFL)

import argparse
import functools
import importlib
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import rclpy
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from viewplan_ros.ros import contract
from viewplan_ros.ros.node_common import catch_stop_signals, new_executor, stop_signals

BAG_VERSION: Literal[9] = 9

# Subscriber queue depth of best-effort topics (reliable ones are keep-all): deep enough that a
# burst (an image pair, a diagnostics burst) waits while a callback writes.
RECORD_DEPTH = 100
# After a stop signal: write on until the subscriptions have been quiet this long [s] ...
QUIET_S = 0.3
# ... but at most this long [s] (well inside viewplan-bringup's 5 s grace before SIGTERM).
DRAIN_S = 3.0
# Quiet does not count until this long [s] after the last subscription was created: the time a
# subscription takes to match publishers that have matched it (up to 0.52 s seen on 2 cores
# under 3 busy processes, 0.06-0.2 s idle).
DISCOVERY_S = 1.5


@dataclass(frozen=True)
class TopicSpec:
    """A topic known in advance: relative name, ROS type, and whether it is latched."""

    name: str
    msgtype: str
    latched: bool = False


# The topics of docs/interfaces.md, subscribed before any node starts. Transient local ones
# are those whose publishers offer TRANSIENT_LOCAL (node_common.LATCHED_QOS and IMAGE_QOS,
# base_sim's trigger).
SYSTEM_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(contract.COMMAND, 'sensor_msgs/msg/JointState'),
    TopicSpec(contract.CAMERA_TRIGGER, 'geometry_msgs/msg/PoseStamped', latched=True),
    TopicSpec(contract.LEFT_IMAGE, 'sensor_msgs/msg/Image', latched=True),
    TopicSpec(contract.RIGHT_IMAGE, 'sensor_msgs/msg/Image', latched=True),
    TopicSpec(contract.LEFT_CAMERA_INFO, 'sensor_msgs/msg/CameraInfo', latched=True),
    TopicSpec(contract.RIGHT_CAMERA_INFO, 'sensor_msgs/msg/CameraInfo', latched=True),
    TopicSpec(contract.DETECTIONS, 'sensor_msgs/msg/PointCloud2'),
    TopicSpec(contract.POSE, 'geometry_msgs/msg/PoseWithCovarianceStamped', latched=True),
    TopicSpec(contract.TARGET_TRAJECTORY, 'nav_msgs/msg/Path', latched=True),
    TopicSpec(contract.MARKERS, 'visualization_msgs/msg/MarkerArray', latched=True),
    TopicSpec(contract.GROUND_TRUTH, 'geometry_msgs/msg/PoseStamped'),
    TopicSpec(contract.ODOM, 'nav_msgs/msg/Odometry'),
    TopicSpec(contract.JOINT_STATES, 'sensor_msgs/msg/JointState'),
    TopicSpec(contract.CLOCK, 'rosgraph_msgs/msg/Clock'),
    TopicSpec(contract.DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray'),
)


def message_class(msgtype: str) -> Any:
    """The Python class of a ROS type name such as ``sensor_msgs/msg/Image``."""
    package, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def _qos_time(ns: int) -> QosTime:
    return QosTime(sec=int(ns) // 1_000_000_000, nsec=int(ns) % 1_000_000_000)


def to_bag_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile as rosbags' ``Qos`` (the enum values are rmw's in both)."""
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_qos_time(profile.deadline.nanoseconds),
        lifespan=_qos_time(profile.lifespan.nanoseconds),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def matching_qos(publishers: Sequence[TopicEndpointInfo]) -> QoSProfile:
    """A subscription QoS compatible with every publisher in ``publishers``.

    Reliable only if every publisher is (a reliable reader does not match a best-effort writer);
    transient local only if every publisher is (likewise for durability). Reliable: keep-all
    (nothing acknowledged is dropped before it is written); best effort: keep-last, deep.
    """
    profiles = [p.qos_profile for p in publishers]
    reliable = bool(profiles) and all(
        p.reliability == ReliabilityPolicy.RELIABLE for p in profiles
    )
    latched = bool(profiles) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles
    )
    return QoSProfile(
        depth=RECORD_DEPTH,
        history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def spec_qos(spec: TopicSpec) -> QoSProfile:
    """The subscription QoS of a topic known in advance (all of this package's are reliable):
    reliable, keep-all."""
    return QoSProfile(
        depth=RECORD_DEPTH,
        history=HistoryPolicy.KEEP_ALL,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.latched else DurabilityPolicy.VOLATILE,
    )


class BagRecorder:
    """A rosbag2 MCAP bag being written: connections by topic, message counts, idempotent close.

    ROS-free apart from the type names: it takes serialized CDR bytes and writes them as they
    are. Types are described from rosbags' Jazzy typestore (message definition and RIHS01 hash).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self.writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self.total = 0
        self.closed = False

    def knows(self, msgtype: str) -> bool:
        """Whether the typestore can describe ``msgtype`` (else it cannot be recorded)."""
        return msgtype in self.typestore.fielddefs

    def has_connection(self, topic: str) -> bool:
        """Whether ``topic`` already has a connection in the bag."""
        return topic in self._connections

    def add_connection(self, topic: str, msgtype: str, offered: Sequence[Qos] = ()) -> None:
        """Add the bag connection of ``topic`` (once), with its publishers' offered QoS."""
        if topic in self._connections:
            return
        self._connections[topic] = self.writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=list(offered)
        )
        self.counts[topic] = 0
        self.types[topic] = msgtype

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized message to ``topic``'s connection (added before)."""
        if self.closed:
            return
        self.writer.write(self._connections[topic], int(timestamp_ns), data)
        self.counts[topic] += 1
        self.total += 1

    def close(self) -> None:
        """Finish the MCAP file and write ``metadata.yaml``; safe to call more than once."""
        if self.closed:
            return
        self.closed = True
        self.writer.close()


class RecorderNode(Node):
    """Subscribes raw to every topic (known ones at once, others as discovered) into a bag."""

    def __init__(
        self,
        output: str | Path,
        topics: Sequence[TopicSpec] = SYSTEM_TOPICS,
        exclude: Iterable[str] = (),
        discover: bool = True,
        discovery_period: float = 0.2,
        node_name: str = 'recorder',
        **kwargs: Any,
    ) -> None:
        super().__init__(node_name, **kwargs)
        self.bag = BagRecorder(output)
        self.subscribed_at = time.monotonic()  # when the last subscription was created
        try:
            self._exclude = {self.resolve_topic_name(t) for t in exclude}
            self._subs: dict[str, Any] = {}
            self.skipped: dict[str, str] = {}
            for spec in topics:
                topic = self.resolve_topic_name(spec.name)
                if topic not in self._exclude:
                    self._subscribe(topic, spec.msgtype, spec_qos(spec))
            if discover:
                self._discover()
                self.create_timer(discovery_period, self._discover)
        except BaseException:
            self.bag.close()  # no one else holds the bag yet: leave it readable, not torn
            raise
        self.get_logger().info(f'recording to {self.bag.path} ({len(self._subs)} topics)')

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic (topics that received none are absent)."""
        return dict(self.bag.counts)

    @property
    def subscribed(self) -> tuple[str, ...]:
        """Fully qualified names of the subscribed topics."""
        return tuple(sorted(self._subs))

    def _subscribe(self, topic: str, msgtype: str, qos: QoSProfile) -> None:
        if topic in self._subs or topic in self.skipped:
            return
        if not self.bag.knows(msgtype):
            self.skipped[topic] = f'type {msgtype} is not in the rosbags Jazzy typestore'
            self.get_logger().warning(f'not recording {topic}: {self.skipped[topic]}')
            return
        try:
            cls = message_class(msgtype)
        except (ImportError, AttributeError, ValueError) as exc:
            self.skipped[topic] = f'type {msgtype} cannot be imported: {exc}'
            self.get_logger().warning(f'not recording {topic}: {self.skipped[topic]}')
            return
        self._subs[topic] = self.create_subscription(
            cls,
            topic,
            functools.partial(self._on_message, topic, msgtype),  # (data) -> on_message
            qos,
            raw=True,
        )
        self.subscribed_at = time.monotonic()

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._exclude or topic in self.skipped:
                continue
            if len(types) != 1:
                self.skipped[topic] = f'more than one type on the topic: {types}'
                self.get_logger().warning(f'not recording {topic}: {self.skipped[topic]}')
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if publishers:  # subscribe once someone offers, with a QoS that matches them all
                self._subscribe(topic, types[0], matching_qos(publishers))

    def _on_message(self, topic: str, msgtype: str, data: bytes) -> None:
        stamp = self.get_clock().now().nanoseconds
        if not self.bag.has_connection(topic):
            offered = [
                to_bag_qos(p.qos_profile)
                for p in self.get_publishers_info_by_topic(topic)
                if p.topic_type == msgtype
            ]
            self.bag.add_connection(topic, msgtype, offered)
        self.bag.write(topic, stamp, data)

    def destroy_node(self) -> None:
        """Close the bag (metadata included), then destroy the node."""
        self.bag.close()
        super().destroy_node()


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m viewplan_ros.nodes.recorder_node``."""
    p = argparse.ArgumentParser(
        prog='python -m viewplan_ros.nodes.recorder_node',
        description='Record every topic to a rosbag2 MCAP bag (rosbags writer).',
    )
    p.add_argument(
        '--output', '-o', required=True, help='bag directory to create (must not exist)'
    )
    p.add_argument(
        '--exclude', nargs='*', default=[], metavar='TOPIC', help='topics not to record'
    )
    p.add_argument(
        '--custom',
        action='append',
        default=[],
        metavar='KEY=VALUE',
        help="store KEY: VALUE in the bag's metadata custom_data (repeatable)",
    )
    p.add_argument(
        '--no-discovery',
        action='store_true',
        help="record only this package's topics (docs/interfaces.md), not others found in "
        'the graph',
    )
    return p


def drained(now: float, start: float, last: float, subscribed_at: float) -> bool:
    """Whether a drain that began at ``start`` ends at ``now``: quiet since ``last`` (the last
    message) for :data:`QUIET_S`, and :data:`DISCOVERY_S` after ``subscribed_at`` (the last
    subscription created); or :data:`DRAIN_S` after ``start`` in any case."""
    if now - start >= DRAIN_S:
        return True
    return now - last >= QUIET_S and now - subscribed_at >= DISCOVERY_S


def drain(node: RecorderNode, executor: Executor, signals: list[int]) -> None:
    """After a stop signal: write until :func:`drained` (quiet, discovery given its time, at most
    :data:`DRAIN_S`), or until a second signal."""
    first = len(signals)
    start = last = time.monotonic()
    seen = node.bag.total
    while len(signals) <= first and rclpy.ok(context=executor.context):
        if drained(time.monotonic(), start, last, node.subscribed_at):
            return
        executor.spin_once(timeout_sec=0.02)
        if node.bag.total != seen:
            seen, last = node.bag.total, time.monotonic()


def main(argv: Sequence[str] | None = None) -> int:
    """Record until SIGINT or SIGTERM, drain, close the bag; exit 0 if the bag was closed."""
    restore = catch_stop_signals()
    try:
        return _run(list(sys.argv[1:] if argv is None else argv))
    finally:
        restore()


def _run(args_all: list[str]) -> int:
    ros_args: list[str] = []
    if '--ros-args' in args_all:
        i = args_all.index('--ros-args')
        args_all, ros_args = args_all[:i], args_all[i:]
    opts = build_parser().parse_args(args_all)
    if Path(opts.output).exists():
        print(f'error: {opts.output} exists already; a bag directory must be new', file=sys.stderr)
        return 2
    rclpy.init(args=['recorder', *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node: RecorderNode | None = None
    executor: Executor | None = None
    status = 0
    try:
        if stop_signals:  # stopped before anything was subscribed: no bag at all
            print(
                f'recorder: stopped by {signal.Signals(stop_signals[0]).name} before recording '
                f'started; no bag written to {opts.output}',
                file=sys.stderr,
                flush=True,
            )
            return 0
        node = RecorderNode(opts.output, exclude=opts.exclude, discover=not opts.no_discovery)
        for item in opts.custom:
            key, sep, value = item.partition('=')
            if not sep or not key:
                raise ValueError(f'--custom {item!r}: expected KEY=VALUE')
            node.bag.writer.set_custom_data(key, value)
        executor = new_executor()  # node_common's: the wait set no longer costs per message
        executor.add_node(node)
        print(f'recording {opts.output}', flush=True)
        while not stop_signals and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        if stop_signals:
            drain(node, executor, stop_signals)
    except Exception as exc:  # noqa: BLE001 - any failure must still close the bag
        print(f'error: recorder: {exc}', file=sys.stderr)
        status = 1
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=0)
        if node is not None:
            counts = node.counts
            node.destroy_node()  # closes the bag
            total = sum(counts.values())
            print(
                f'bag {opts.output} closed: {total} messages on {len(counts)} topics',
                file=sys.stderr,
                flush=True,
            )
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    from viewplan_ros.ros.node_common import exit_process  # skips the interpreter's teardown

    exit_process(main())
