"""Plumbing shared by every node: typed parameters, QoS profiles, diagnostics, and ``main``.

This module imports rclpy and is *not* part of the algorithm library.

Parameters: each node describes its parameters once as a tuple of :class:`Param` and reads them
with :func:`declare_parameters` into a frozen dataclass. Every parameter has a typed default, a
description and, for numbers, a range, so ``ros2 param set`` with a bad value is refused by rclpy
with a reason, and the node keeps its old value (:func:`refuse_changes_outside` adds the checks a
range cannot express). A parameter the node reads only at start-up must be ``read_only``, so that
a run-time change is refused with that reason rather than accepted and ignored. At start-up a bad
value stops the node with one line, ``error: NODE: parameter NAME: reason``, and exit status 2.

Stop signals: :func:`run_node` catches SIGINT and SIGTERM itself (:func:`catch_stop_signals`)
before ``rclpy.init`` and keeps rclpy's handlers out, so a signal at any moment after ``main``
started, while rclpy initialises, while the node is built or while it spins, is recorded and
ends the node cleanly with status 0 at the next check (after init, after construction, within
:data:`SPIN_STEP_S` while spinning), never as an exception that some library could swallow.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any, NoReturn, Protocol, TypeVar

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.signals import SignalHandlerOptions

from viewplan_ros.core.errors import ParameterError, ViewplanError
from viewplan_ros.ros.contract import domain_id_problem

# --- QoS profiles -----------------------------------------------------------------------------

# Commands, poses and detections: every message matters, a short queue absorbs a slow reader.
# A stamp more than this many cycles ahead of a node's clock is refused and counted: taken as a
# viewpoint's, it would make every real message after it look stale or unmatched.
FUTURE_CYCLES = 2.0


def stamp_far_ahead(stamp: float, now: float, cycle_time: float) -> bool:
    """Whether ``stamp`` lies more than ``FUTURE_CYCLES`` cycles ahead of the clock ``now``
    (never before the clock has started: ``now`` 0)."""
    return now > 0.0 and stamp > now + FUTURE_CYCLES * cycle_time


def latched_qos(depth: int) -> QoSProfile:
    """Reliable, transient local, keep the last ``depth``: the package's latched profiles."""
    return QoSProfile(
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        history=HistoryPolicy.KEEP_LAST,
    )


# Commands (viewplan_ros.ros.contract): reliable like RELIABLE_QOS, and transient local so that
# a restarted localizer gets the commands it missed (a volatile reader, base_sim, matches it and
# gets only new ones). The planner writes with it; a resumed localizer reads with it.
COMMAND_QOS = latched_qos(10)

RELIABLE_QOS = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
# Latched state (pose, target trajectory, markers): a late joiner (RViz, planner) gets the last.
LATCHED_QOS = latched_qos(1)
# Readers of latched topics where every message counts (poses, camera triggers): the writers'
# durability, so a late joiner still gets the last one, and ten deep, because a depth-1 reader
# keeps only the newest sample: a node busy for a moment then loses every pose published
# meanwhile (measured: a detector busy 2 s at its first pair on a loaded machine found no
# predicted pose for any pair of 9 viewpoints; with faults, re-published estimates crowded out
# the one a pair needed). The writers stay depth 1 (LATCHED_QOS): depth does not affect matching.
LATCHED_READER_QOS = latched_qos(10)
# The localizer's pose writer: latched, and four deep, so that a reader matched late still gets
# the estimates it missed, not only the newest (measured on a loaded machine: the detector
# matched the localizer's writer after the start-up estimate and the next one had gone out, and
# dropped the start-up pair for want of its prior). A reader keeps what it has already planned
# from or paired (the planner's pose gate, the detector's stamps), so the older ones are harmless.
POSE_QOS = latched_qos(4)
# Images and camera_info: one pair per viewpoint, reliable so no viewpoint loses its
# observation; transient local so a reader that matches late (DDS discovery under load, a
# restarted detector, the recorder) still gets the newest pairs; depth 4 keeps a pair or two
# while the detector is busy. Volatile readers (ros2 topic echo, RViz) stay compatible.
IMAGE_QOS = latched_qos(4)
# High-rate telemetry (odom, joint states, ground truth, diagnostics): the latest is what matters.
TELEMETRY_QOS = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)


# --- parameters -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Param:
    """One node parameter: name, typed default, description and, for numbers, a closed range.

    ``default`` fixes the type (bool, int, float, str, or a list of float). ``low``/``high`` are
    inclusive bounds; ``step`` is 0 (any value in the range).
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False


T = TypeVar('T')


def declare_parameters(node: Node, params: Sequence[Param], into: type[T]) -> T:
    """Declare ``params`` on ``node`` and return them as an instance of the dataclass ``into``.

    The dataclass's fields must be named like the parameters. rclpy enforces the types, the
    ranges and ``read_only``: a value outside its range, or of another type, is refused at start-up
    (a :class:`~viewplan_ros.core.errors.ParameterError` naming the node, the parameter and the
    reason, which :func:`run_node` prints as one line) and at run time (``SetParametersResult``
    with the reason; the old value stays). On top of that every node refuses, at start-up and at
    run time, a non-finite number in any parameter, and at run time a change of ``use_sim_time``
    (the node's timers and stamps were set up for one clock). A start-up override that names no
    declared parameter (a typo) is logged as a warning.
    """
    _install_common_checks(node)
    values: dict[str, Any] = {}
    for p in params:
        descriptor = ParameterDescriptor(description=p.description, read_only=p.read_only)
        if isinstance(p.default, bool):
            pass
        elif isinstance(p.default, int):
            if p.low is not None and p.high is not None:
                descriptor.integer_range = [
                    IntegerRange(from_value=int(p.low), to_value=int(p.high), step=1)
                ]
        elif isinstance(p.default, float):
            if p.low is not None and p.high is not None:
                descriptor.floating_point_range = [
                    FloatingPointRange(from_value=float(p.low), to_value=float(p.high), step=0.0)
                ]
        try:
            values[p.name] = node.declare_parameter(p.name, p.default, descriptor).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise ParameterError(_startup_refusal(node, p, exc)) from None
    overrides = getattr(node, '_parameter_overrides', {})
    declared = {p.name for p in params}
    typos = sorted(
        n for n in overrides if n not in declared and n not in _BUILTIN and '.' not in n
    )
    if typos:
        node.get_logger().warning(
            f'ignored parameter(s) {typos}: not parameters of this node '
            f'(it has {sorted(declared)})'
        )
    names = {f.name for f in dataclasses.fields(into)}  # type: ignore[arg-type]  # a dataclass
    return into(**{k: v for k, v in values.items() if k in names})


# Parameters rclpy declares itself (use_sim_time) or reads from overrides (the type description
# service); qos_overrides.* and other dotted names are left alone.
_BUILTIN = {'use_sim_time', 'start_type_description_service'}
_TYPE_NAMES = {bool: 'a bool', int: 'an integer', float: 'a float', str: 'a string'}
_LIST_NAMES = {bool: 'bools', int: 'integers', float: 'floats', str: 'strings'}


def _type_name(value: Any) -> str:
    if isinstance(value, list | tuple):
        inner = {_LIST_NAMES.get(type(v), type(v).__name__) for v in value}
        return f'a list of {" and ".join(sorted(inner)) or "nothing"}'
    return _TYPE_NAMES.get(type(value), type(value).__name__)


def _startup_refusal(node: Node, p: Param, exc: Exception) -> str:
    """One line: node, parameter, what was given and why it is refused."""
    given = getattr(node, '_parameter_overrides', {}).get(p.name)
    value = given.value if given is not None else None
    where = f'{node.get_name()}: parameter {p.name}'
    if isinstance(exc, InvalidParameterTypeException):
        hint = ''
        if isinstance(p.default, float) and isinstance(value, int) and not isinstance(value, bool):
            hint = f' (write {float(value)!r})'
        return (
            f'{where}: expected {_type_name(p.default)} like the default {p.default!r}, '
            f'got {_type_name(value)} {value!r}{hint}'
        )
    if isinstance(value, float) and not math.isfinite(value):
        return f'{where}: {value!r} is not a finite number'
    if p.low is not None and p.high is not None and not isinstance(p.default, bool):
        return f'{where}: {value!r} is outside its range [{p.low:g}, {p.high:g}]'
    reason = str(exc).split('Reason: ', 1)[-1]
    return f'{where}: {value!r} refused: {reason}'


def _install_common_checks(node: Node) -> None:
    """The checks every node makes on every parameter change (see declare_parameters)."""
    if getattr(node, '_viewplan_checks', False):
        return
    node._viewplan_checks = True  # type: ignore[attr-defined]  # our marker on rclpy's Node

    def callback(changes: list[rclpy.parameter.Parameter]) -> SetParametersResult:
        for change in changes:
            reason = _non_finite(change.value)
            if reason:
                return SetParametersResult(successful=False, reason=f'{change.name}: {reason}')
            # rclpy declared use_sim_time before this callback existed: this is a run-time change
            if change.name == 'use_sim_time':
                return SetParametersResult(
                    successful=False,
                    reason='use_sim_time: fixed at start-up (the node set up its clock, timers '
                    'and stamps for one time source); restart the node to change it',
                )
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)


def _non_finite(value: Any) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return f'{value!r} is not a finite number'
    if isinstance(value, list | tuple) and any(
        isinstance(v, float) and not math.isfinite(v) for v in value
    ):
        return f'{list(value)!r} holds a number that is not finite'
    return ''


def refuse_changes_outside(
    node: Node,
    check: Callable[[str, Any], str | None],
    on_change: Callable[[], None] | None = None,
) -> None:
    """Install a run-time parameter check: ``check(name, value)`` returns a reason to refuse.

    rclpy already refuses wrong types and out-of-range numbers; this adds the cross-field and
    non-finite checks. A refused change leaves the old value in place.
    """

    def callback(changes: list[rclpy.parameter.Parameter]) -> SetParametersResult:
        for change in changes:
            value = change.value
            if isinstance(value, float) and not math.isfinite(value):
                return SetParametersResult(successful=False, reason=f'{change.name}: not finite')
            reason = check(change.name, value)
            if reason:
                return SetParametersResult(successful=False, reason=f'{change.name}: {reason}')
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
    if on_change is not None:
        node.add_post_set_parameters_callback(lambda _changes: on_change())


# --- logging ---------------------------------------------------------------------------------


class _Line(Protocol):
    @property
    def level(self) -> str: ...  # 'info', 'warning' or 'error'

    @property
    def text(self) -> str: ...


def log_lines(logger: Any, lines: Iterable[_Line]) -> None:
    """Write the lines a rclpy-free core returned to a node's ``logger``, each at its level.

    One call site per severity: rclpy's logger remembers the severity of every call site and
    raises ``ValueError`` when one site logs at another (measured: the planner node died with
    "Logger severity cannot be changed between calls" at its first error after a warning, in 6
    of 20 doorway_turn runs over DDS, when one dispatching line served all three levels)."""
    for line in lines:
        if line.level == 'error':
            logger.error(line.text)
        elif line.level == 'warning':
            logger.warning(line.text)
        else:
            logger.info(line.text)


# --- diagnostics ------------------------------------------------------------------------------


def diagnostic_array(
    node: Node, counters: dict[str, Any], level: int = 0, message: str = 'ok'
) -> DiagnosticArray:
    """One ``DiagnosticStatus`` named after the node, with ``counters`` as key/value pairs."""
    status = DiagnosticStatus(
        level=bytes([level]),
        name=node.get_fully_qualified_name(),
        message=message,
        hardware_id='viewplan_ros',
        values=[KeyValue(key=str(k), value=str(v)) for k, v in counters.items()],
    )
    return DiagnosticArray(header=_header(node), status=[status])


def _header(node: Node) -> Any:
    from std_msgs.msg import Header

    return Header(stamp=node.get_clock().now().to_msg())


# --- stop signals ------------------------------------------------------------------------------

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
# The longest a spinning node waits before it sees a recorded stop signal [s].
SPIN_STEP_S = 0.1

# The stop signals received since catch_stop_signals, oldest first.
stop_signals: list[int] = []


def _record_stop_signal(signum: int, _frame: FrameType | None) -> None:
    stop_signals.append(signum)


def catch_stop_signals() -> Callable[[], None]:
    """From now on record SIGINT and SIGTERM in :data:`stop_signals` instead of acting on them.

    The handler only appends: it raises nothing (Python's ``KeyboardInterrupt`` is an exception
    that a library's bare ``except:`` swallows, and rclpy shuts the context down under a node
    being built), so whoever calls this checks :data:`stop_signals` at its own safe points.
    Returns the function that puts the previous handlers back. Outside the main thread, where
    Python cannot set handlers, nothing changes and the function returned does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    del stop_signals[:]
    previous = {s: signal.signal(s, _record_stop_signal) for s in STOP_SIGNALS}

    def restore() -> None:
        for s, handler in previous.items():
            # None: a handler set from C (rclpy's); the default action is the honest fallback
            signal.signal(s, signal.SIG_DFL if handler is None else handler)

    return restore


# --- main -------------------------------------------------------------------------------------


def new_executor() -> Executor:
    """The executor every node spins: rclpy's ``EventsExecutor`` where rclpy has it, else a
    ``SingleThreadedExecutor``. Both run one callback at a time, in one thread.

    The ``EventsExecutor`` dispatches each message, timer and service request from C++ as it
    comes; the ``SingleThreadedExecutor`` rebuilds its wait set in Python at every wake-up
    (every ``/clock`` tick, every timer). Measured (py-spy, lab_13m over DDS, 20x): that wait
    set was 50-90 % of each node's busy time (localizer 80 %, camera 88 %, recorder 60 %), and a
    node woken 200 times a second by ``/clock`` and a 10 ms timer spent 18 % of a core on it,
    6.5 % with the ``EventsExecutor``; on 2 shared cores that CPU delays every hop of the chain.
    A callback's exception leaves ``spin_once`` as before; so does an external shutdown
    (``ExternalShutdownException``)."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:  # an rclpy without it (before 7.1): the wait-set executor
        return SingleThreadedExecutor()
    return EventsExecutor()


def run_node(factory: Callable[[], Node], args: Iterable[str] | None = None) -> int:
    """The canonical ``main``: init, construct, spin, and shut down cleanly.

    A :class:`~viewplan_ros.core.errors.ViewplanError` (bad scenario, bad parameter) raised while
    the node starts is logged once, without a traceback, and the process exits with status 2;
    so is a ``ROS_DOMAIN_ID`` the RMW cannot use (:func:`contract.domain_id_problem`), before
    rclpy starts.
    SIGINT, SIGTERM and an external shutdown end the process with status 0, at any moment: the
    signals are caught (:func:`catch_stop_signals`) before ``rclpy.init``, rclpy installs none of
    its own, and a signal is checked for after init, after construction and at every spin step.
    """
    restore = catch_stop_signals()
    try:
        return _run_node(factory, args)
    finally:
        restore()


def _run_node(factory: Callable[[], Node], args: Iterable[str] | None) -> int:
    problem = domain_id_problem(os.environ.get('ROS_DOMAIN_ID'))
    if problem is not None:
        print(f'error: {problem}', file=sys.stderr)
        return 2
    rclpy.init(
        args=list(args) if args is not None else None,
        # outside the main thread nothing was caught: rclpy's handlers then, as before
        signal_handler_options=SignalHandlerOptions.NO
        if threading.current_thread() is threading.main_thread()
        else None,
    )
    node: Node | None = None
    executor: Executor | None = None
    status = 0
    try:
        if not stop_signals:
            node = factory()
        if not stop_signals:
            executor = new_executor()
            executor.add_node(node)
            while not stop_signals and executor.context.ok():
                executor.spin_once(timeout_sec=SPIN_STEP_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ViewplanError, InvalidParameterValueException, InvalidParameterTypeException) as exc:
        print(f'error: {exc}', file=sys.stderr)
        status = 2
    except Exception:
        # An external shutdown (or rclpy's own SIGINT handler, outside the main thread) makes a
        # callback or the executor that was mid-call fail with "context is not valid". That is
        # a clean stop.
        if rclpy.ok():
            raise
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def exit_process(status: int) -> NoReturn:
    """End a node's process with ``status`` once its ``main`` has returned: the node destroyed
    (with it the DDS participant, which tells the others it has gone), the context shut down,
    a recorder's bag closed. For ``if __name__ == '__main__'`` only, never in a process that
    goes on (a test calling ``main``).

    What is left is Python's own teardown of every module and object, which only frees memory
    the process gives back anyway: measured 0.8-1.5 s per node on a loaded 2-core machine (about
    1 s of every run's shut-down, the nodes stopping at once), under 0.1 s skipped. Python's
    and C's buffered output is flushed first."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)  # C stdio: rcutils' console output
    except (OSError, AttributeError):
        pass
    os._exit(status)
