"""``viewplan-bringup``: the whole system over DDS, one process per node, supervised.

::

    viewplan-bringup --scenario FILE [--params FILE] [--record DIR] [--summary FILE.json]
                     [--plot FILE.png] [--seed N] [--rate FACTOR] [--timeout S] [--respawn [N]]
                     [--discovery {localhost,subnet}] [--namespace NS] [--log-dir DIR]
                     [--nodes NAME,NAME,...] [--faults SPEC] [--fault-seed N]

1. Validates the scenario (:func:`viewplan_ros.core.scenario.load_scenario`) and the parameter file
   (``node_name: ros__parameters: {...}`` sections, parameter names, types and ranges against
   each node's declared ``PARAMS``) and checks that every node's module exists; a problem is one
   line ``error: ...`` and exit status 2, before any process starts.
2. Chooses the DDS domain and discovery range: ``ROS_DOMAIN_ID`` from the environment if set,
   else one derived from this process's id (1..100); discovery ``localhost`` unless
   ``--discovery subnet`` (or ``ROS_AUTOMATIC_DISCOVERY_RANGE`` in the environment) opens it.
3. Starts, with ``--record``, the recorder (:mod:`viewplan_ros.nodes.recorder_node`) and waits
   until it has subscribed; then every node at once (without ``--record`` before bringup's own
   monitor node, which they do not need) as ``python -m MODULE --ros-args --params-file
   P -p scenario:=S -p use_sim_time:=true`` (``base_sim`` with ``use_sim_time:=false``, ``seed``
   and ``rate_factor``, or ``skip_ahead:=true`` for ``--rate max``: it publishes ``/clock``, and
   holds the start-up viewpoint until the other nodes are in its graph with their readers,
   ``await_nodes``). ``bringup: viewpoint 0 at S s wall`` says when that viewpoint came,
   counted from bringup's start (also ``wall_s`` in the summary, with ``end``). Each child's
   output goes to ``LOG_DIR/NAME.log``.
   The localizer and the planner also get ``-p state_file:=LOG_DIR/state/NAME.json`` (removed
   first, so every run starts afresh): their restart hand-over (see below).
4. Watches ``command``, ``pose``, ``ground_truth``, ``camera_trigger``, ``target_trajectory``,
   ``detections``, ``joint_states`` and ``diagnostics`` with its own node and shows progress on
   stderr (one refreshed line on a terminal, plain lines otherwise).
5. Ends at the first of (the reason is printed):

   * ``goal``: the planner's diagnostics say ``goal_reached: True`` (it stops commanding); the
     run *reached the goal* if ``base_sim``'s diagnostics (the true pose) also say
     ``goal_reached: True``. Bringup ends once ``base_sim`` has then reported waiting at a
     viewpoint, the last capture's detections have come and the localizer has counted every
     batch (with ``--record``, ``REPAIR_S`` later, so the recorder gets what the writers still
     repair), or after ``SETTLE_S``;
   * ``collision``: ``base_sim``'s ``collisions`` counter is above 0;
   * ``no_safe_step``: the planner's ``no_safe_step: True`` (its ``reason`` is printed);
   * ``timeout``: ``--timeout`` wall seconds;
   * ``child_died``: a child exited; with ``--respawn N`` it is restarted up to N times first
     (see below). Once it is not restarted, bringup goes on watching until the robot has
     stopped: until ``base_sim`` has waited at one viewpoint for two cycles of simulated time
     (no command came), or the planner reports the goal or no safe step, or a collision, or
     ``DRAIN_S`` wall seconds pass (``base_sim`` or the recorder dying, or a death before
     ``base_sim`` has reported at all, ends the run at once).
     The reason is still ``child_died``; the detail names the node and its exit code, what
     followed, and where the robot stopped (the last true pose from ``ground_truth``, base_sim's
     mode and viewpoint count), e.g. (measured) ``localizer exited with code -9; then the base
     stopped at a viewpoint, waiting for a command; robot at x=1.937 m y=-0.061 m yaw=-2.8 deg
     (true pose, base_sim, t=106.8 s, waiting) after 5 viewpoints``. The summary gets the same as
     ``child_died: {node, exit_code, then, viewpoints, base_mode, true_pose}``;
   * ``interrupted``: Ctrl-C (SIGINT) or SIGTERM.

   Then it stops every child (SIGINT, or SIGTERM to one not yet in the graph, which may still
   be importing; SIGTERM, then SIGKILL, after a grace period; the recorder
   last, so the bag gets every node's last messages and is closed with its metadata), writes the
   summary and the plot, and prints the summary. The summary also holds how the run ended
   (``outcome``: the reason, or ``goal (planner only)`` when the truth is outside the goal
   tolerance) and every node's last ``diagnostics`` values by node name
   (``node_diagnostics``): the counters of what each node received, refused and did.

What a dead node means for the robot, and ``--respawn``:

* No ``command`` means the base stops at its next viewpoint and waits there; it never
  extrapolates, and it executes only commands newer than the last one (base_sim), so nothing
  drives on a stale plan. A dead planner or localizer therefore stops the robot at the next
  viewpoint. A dead detector (or camera) leaves the localizer publishing predictions without
  detections (``detection_timeout``); the planner plans on that motion-only uncertainty, which
  only ever grows, so the robot takes the steps that are safe under it and then stops to observe
  (no safe step), giving up after ``max_consecutive_stops``.
* With ``--respawn N`` the dead child is restarted at once (up to N times). The localizer
  resumes from the last estimate it published, read from its ``state_file`` (DDS keeps a
  transient-local history in the writer, which dies with the process), and gets the command it
  missed from the planner's transient-local ``command``; the planner resumes from its
  ``state_file`` (the last stamp it planned from and the pan it keeps), so it never commands a
  viewpoint twice, and it answers an estimate that aged while it was down with a stop that takes
  a fresh image first. A restarted detector needs no state. While a node restarts (2-6 s wall
  measured on a loaded 2-core machine, i.e. 40-120 s simulated at 20x) the robot may stop to
  observe for many cycles: the planner's ``max_consecutive_stops`` (default 5, 0.75 s wall at
  20x) must cover that, or the run ends ``no_safe_step``.

Message faults, ``--faults SPEC`` (e.g. ``drop=0.3,delay=2,delay_prob=0.3,dup=0.1,reorder=0.1,
nan=0.05``, see :mod:`viewplan_ros.evaluation.faults`) and ``--fault-seed N``: the detector's
output is remapped to ``detections_raw`` and one more child, ``fault_relay``
(:mod:`viewplan_ros.nodes.fault_relay_node`), republishes it on ``detections`` with seeded faults
(base_sim's lockstep waits for ``detections_raw``: a batch dropped on purpose holds no time).
The relay counts what it injected and the localizer what it refused, both in ``diagnostics``
(and so in the summary's ``node_diagnostics``). With ``--nodes`` the relay runs where the
detector runs.

Namespaces and domains: ``--namespace robot1`` (or ``/robot1``) runs every node under it, but
``/clock`` is global: two simulators on one domain both drive every node's simulated time, so
two robots must use two ``ROS_DOMAIN_ID`` values (the namespace then only names them).

Split runs, ``--nodes NAME,NAME,...`` (e.g. ``--nodes base_sim,stereo_camera_sim``): start only
these nodes; the others are expected to run elsewhere on the same ROS domain (another bringup
with the complementary ``--nodes``, on another machine or network namespace). Everything else
works as usual: the monitor watches the domain's topics, so every end reason applies (the
planner's ``goal_reached`` and ``no_safe_step`` arrive over DDS from wherever it runs), and the
start-up wait covers the nodes not started here as well: ``base_sim`` gets all of them in
``await_nodes`` (it holds the start-up viewpoint until it has discovered them with their
readers, however late they come; bringup warns after ``NODES_READY_S`` without it). A run
without ``base_sim`` here waits for nothing: its nodes subscribe and wait for the trigger.
(``--only NODE ...`` is the older debugging form: it starts only these nodes and waits only for
them.)

The code follows these steps: :func:`validate` checks the command line into a frozen
:class:`RunPlan` (or one :class:`InvalidRun` message), a :class:`Supervisor` owns the processes,
their start order and readiness, respawn, drain, the end events and the signals (the list it
records them in is handed to it: ``viewplan-bringup`` passes the signals caught before the heavy
imports), and :func:`report` writes the outputs: the summary JSON, the plot and the exit status.

Exit status: 0 only when the goal was reached without collision and without a false goal (the
planner declaring the goal while the true pose is outside base_sim's ``goal_tolerance``:
``false_goals`` in the summary); 1 for every other end; 2 for invalid input (scenario, parameter
file, a missing node module), before anything started.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import numpy as np
import yaml

from viewplan_ros.core.errors import ParameterError, ScenarioError
from viewplan_ros.core.scenario import Scenario, load_scenario
from viewplan_ros.evaluation.faults import FaultSpec, parse_spec
from viewplan_ros.evaluation.run_summary import (
    CommandSample,
    DetectionSample,
    PoseSample,
    RunLog,
    ViewpointEllipses,
    perception_line,
    plot_run,
    run_entry,
    status_line,
    summarize,
)
from viewplan_ros.ros.contract import domain_id_problem

EXIT_GOAL = 0
EXIT_NOT_REACHED = 1
EXIT_INVALID = 2

GRACE_S = 5.0  # after SIGINT, before SIGTERM; and again before SIGKILL
RECORDER_READY_S = 20.0  # how long to wait for the recorder's subscriptions
NODES_READY_S = 30.0  # after this long without the start-up viewpoint: a warning
SETTLE_S = 1.0  # wall seconds after the end event to let final messages arrive
REPAIR_S = 0.3  # with --record: wall seconds more for reliable repairs (6 heartbeat periods)
DRAIN_S = 30.0  # after a child died for good: wall seconds to watch for the robot to stop
T_START = time.monotonic()  # bringup's start (viewplan-bringup sets it before its imports)
MAX_RATE = 'max'  # --rate max: base_sim's skip_ahead (simulated time as fast as the pipeline)


@dataclass(frozen=True)
class NodeSpec:
    """One node of the system: its executable name, module, and whether it runs on /clock."""

    name: str
    module: str
    sim_time: bool = True


NODES: tuple[NodeSpec, ...] = (
    NodeSpec('base_sim', 'sim_nodes.base_sim_node', sim_time=False),
    NodeSpec('stereo_camera_sim', 'sim_nodes.stereo_camera_sim_node'),
    NodeSpec('segment_detector', 'viewplan_ros.nodes.segment_detector_node'),
    NodeSpec('localizer', 'viewplan_ros.nodes.localizer_node'),
    NodeSpec('planner', 'viewplan_ros.nodes.planner_node'),
)
RECORDER = NodeSpec('recorder', 'viewplan_ros.nodes.recorder_node', sim_time=False)
# started only with --faults, between the detector (remapped to detections_raw) and the localizer
RELAY = NodeSpec('fault_relay', 'viewplan_ros.nodes.fault_relay_node')
NODE_NAMES = tuple(n.name for n in NODES)
HANDOVER_NODES = ('localizer', 'planner')  # given a state_file: a restart resumes from it


# --- validation (no ROS) -----------------------------------------------------------------------


def missing_modules(specs: Sequence[NodeSpec]) -> list[NodeSpec]:
    """The nodes whose module cannot be found (not written yet, or not installed)."""
    out = []
    for spec in specs:
        try:
            found = importlib.util.find_spec(spec.module) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            out.append(spec)
    return out


@dataclass(frozen=True)
class DeclaredParam:
    """What validation reads of a node's :class:`viewplan_ros.ros.node_common.Param`."""

    name: str
    default: Any
    low: float | None = None
    high: float | None = None


def _sources_key() -> str:
    """A digest of every source file of the node packages (path, size, modification time) and
    the interpreter: the declared parameters cannot have changed while it is the same."""
    import hashlib

    h = hashlib.sha256(sys.version.encode())
    for package in ('viewplan_ros', 'sim_nodes'):
        spec = importlib.util.find_spec(package)
        for root in (spec.submodule_search_locations or []) if spec else []:
            for f in sorted(Path(root).rglob('*.py')):
                st = f.stat()
                h.update(f'{f}:{st.st_size}:{st.st_mtime_ns}\n'.encode())
    return h.hexdigest()


PARAMS_CACHE_KEEP = 8  # cache files kept, one per source tree (the newest)


def _params_cache_file(key: str) -> Path:
    """The cache file of one set of sources: one file per key, so that two source trees (a
    worktree and the installed package, say) used in turn do not evict each other's (measured
    with one shared file: each run after the other tree's imported all five node modules again,
    2.5-4.7 s on a loaded 2-core machine)."""
    base = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    return Path(base) / 'viewplan_ros' / f'declared_params-{key[:16]}.json'


def _prune_params_cache(keep: Path) -> None:
    """Remove all but the :data:`PARAMS_CACHE_KEEP` newest cache files (``keep`` stays)."""
    try:
        files = sorted(
            keep.parent.glob('declared_params-*.json'),
            key=lambda f: f.stat().st_mtime,
            reverse=True,
        )
        for f in files[PARAMS_CACHE_KEEP:]:
            if f != keep:
                f.unlink(missing_ok=True)
    except OSError:
        pass


_PARAMS_CACHE: dict[str, Any] = {}


def _node_params(module: str) -> dict[str, Any] | None:
    """``{name: DeclaredParam}`` of a node module's ``PARAMS`` (None if it declares none or won't
    load).

    Importing a node module to read them costs what the node's own start costs (measured on a
    loaded 2-core machine: 4.3 s for all five nodes, before any process could start), so they are
    cached in ``$XDG_CACHE_HOME/viewplan_ros/declared_params-KEY.json`` (``~/.cache``), keyed by
    the sources (:func:`_sources_key`): any edit, install or other Python reads them afresh."""
    if not _PARAMS_CACHE:
        _PARAMS_CACHE['key'] = key = _sources_key()
        try:
            data = json.loads(_params_cache_file(key).read_text(encoding='utf-8'))
            _PARAMS_CACHE['modules'] = data['modules'] if data.get('key') == key else {}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            _PARAMS_CACHE['modules'] = {}
    modules: dict[str, Any] = _PARAMS_CACHE['modules']
    if module not in modules:
        try:
            mod = importlib.import_module(module)
        except Exception:  # noqa: BLE001 - a module that fails to import is reported when it starts
            return None
        params = getattr(mod, 'PARAMS', None)
        modules[module] = (
            None if params is None else [[p.name, p.default, p.low, p.high] for p in params]
        )
        try:
            path = _params_cache_file(_PARAMS_CACHE['key'])
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f'{path.name}.{os.getpid()}.tmp')
            tmp.write_text(json.dumps({'key': _PARAMS_CACHE['key'], 'modules': modules}))
            os.replace(tmp, path)
            _prune_params_cache(path)
        except (OSError, TypeError, ValueError):
            pass  # no cache: validation imports the modules every time
    rows = modules[module]
    if rows is None:
        return None
    return {r[0]: DeclaredParam(*r) for r in rows}


def _check_value(where: str, param: Any, value: Any) -> None:
    """Type and range of one parameter value against its declared default and bounds."""
    default = param.default
    if isinstance(default, bool):
        ok = isinstance(value, bool)
        kind = 'a boolean'
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
        kind = 'an integer'
    elif isinstance(default, float):
        ok = isinstance(value, float)
        kind = 'a floating-point number (write 20.0, not 20: ROS refuses an integer here)'
    elif isinstance(default, str):
        ok = isinstance(value, str)
        kind = 'a string'
    else:
        ok, kind = True, ''
    if not ok:
        raise ParameterError(f'{where}: expected {kind}, got {value!r}')
    if isinstance(value, int | float) and not isinstance(value, bool):
        if isinstance(value, float) and not math.isfinite(value):
            raise ParameterError(f'{where}: must be finite, got {value!r}')
        low, high = param.low, param.high
        if low is not None and high is not None and not low <= value <= high:
            raise ParameterError(f'{where}: {value!r} is outside [{low:g}, {high:g}]')


def validate_params_file(path: str | Path, check_names: bool = True) -> dict[str, dict[str, Any]]:
    """Load a ROS 2 parameter file and check it; return ``{node: {param: value}}``.

    Sections must be ``NODE: {ros__parameters: {...}}`` with NODE one of :data:`NODE_NAMES`,
    ``recorder``, ``/**`` or a namespaced ``/ns/NODE``. With ``check_names``, each parameter is
    checked against the node's declared ``PARAMS`` (name, type, range). Raises ParameterError.
    """
    p = str(path)
    try:
        data = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except OSError as exc:
        raise ParameterError(f'{p}: cannot read: {exc.strerror or exc}') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f'line {mark.line + 1}' if mark else 'somewhere'
        raise ParameterError(f'{p}: not valid YAML at {where}') from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ParameterError(
            f'{p}: expected a mapping of node names to {{ros__parameters: ...}}, '
            f'got {type(data).__name__}'
        )
    known = {*NODE_NAMES, RECORDER.name, RELAY.name}
    specs = {n.name: n for n in (*NODES, RELAY)}
    out: dict[str, dict[str, Any]] = {}
    for key, section in data.items():
        node = str(key).rstrip('/').rsplit('/', 1)[-1] if key != '/**' else '/**'
        if node != '/**' and node not in known:
            raise ParameterError(
                f'{p}: {key}: unknown node name (expected one of {", ".join(sorted(known))}, '
                "or '/**')"
            )
        if not isinstance(section, dict) or set(section) != {'ros__parameters'}:
            raise ParameterError(f'{p}: {key}: expected exactly one key, ros__parameters')
        params = section['ros__parameters']
        if params is None:
            params = {}
        if not isinstance(params, dict):
            raise ParameterError(
                f'{p}: {key}.ros__parameters: expected a mapping, got {type(params).__name__}'
            )
        declared = _node_params(specs[node].module) if check_names and node in specs else None
        for name, value in params.items():
            where = f'{p}: {key}.ros__parameters.{name}'
            if name == 'use_sim_time':
                if not isinstance(value, bool):
                    raise ParameterError(f'{where}: expected a boolean, got {value!r}')
                continue
            if declared is None:
                continue
            if name not in declared:
                raise ParameterError(
                    f'{where}: {node} declares no such parameter '
                    f'(it has: {", ".join(sorted(declared))})'
                )
            _check_value(where, declared[name], value)
        out[str(key)] = dict(params)
    return out


def default_params_file() -> Path | None:
    """``config/viewplan.yaml`` of the source tree, else of the installed share directory."""
    here = Path(__file__).resolve().parents[2] / 'config' / 'viewplan.yaml'
    if here.is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory('viewplan_ros')) / 'config' / 'viewplan.yaml'
        return share if share.is_file() else None
    except Exception:  # noqa: BLE001 - no ament index: run without a parameter file
        return None


def base_sim_goal_tolerance(params: dict[str, dict[str, Any]]) -> float | None:
    """base_sim's ``goal_tolerance`` [m]: the last section of the parameter file that sets it
    (``/**``, ``base_sim`` or ``/ns/base_sim``), else its declared default."""
    value: Any = None
    for key, section in params.items():
        if (key == '/**' or key.rstrip('/').rsplit('/', 1)[-1] == 'base_sim') and (
            'goal_tolerance' in section
        ):
            value = section['goal_tolerance']
    if value is None:
        declared = _node_params('sim_nodes.base_sim_node') or {}
        value = getattr(declared.get('goal_tolerance'), 'default', None)
    return None if value is None else float(value)


def ros_environment(
    base: dict[str, str], discovery: str | None, pid: int | None = None
) -> dict[str, str]:
    """The children's environment: a domain id and discovery range as the module text says."""
    env = dict(base)
    if not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(1 + (os.getpid() if pid is None else pid) % 100)
    if discovery is not None:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery.upper()
    else:
        env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['PYTHONUNBUFFERED'] = '1'
    return env


# Fast DDS writers' default heartbeat period is 3 s. A reliable KEEP_LAST writer repairs a lost
# sample only after a heartbeat, and at 20x real time a depth-4 image/camera_info writer has
# overwritten it long before: measured with this package's IMAGE_QOS, 20 bursts of
# (2 camera_info + 2 640x480 images) 0.15 s apart to the recorder lost camera_info samples in 3 of
# 4 runs (up to 10 of 20) with the default, none in 4 runs with a 50 ms heartbeat.
# Participants announce themselves every 3 s by default (after 5 announcements 0.1 s apart at
# creation), and a participant that starts later than another often meets it only at that one's
# next announcement: measured, two nodes started 0.5-2.5 s apart saw each other after 2.2-3.4 s;
# with a 0.1 s announcement period after 0.01-0.35 s. bringup's children start within a second
# or two of each other and base_sim waits for all of them, so every run paid up to 3 s at
# start-up (and a restarted node as much again). The announcements are a few hundred bytes.
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by viewplan-bringup: faster discovery and reliable repair (see bringup.py) -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="viewplan_default_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>100000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <publisher profile_name="viewplan_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </publisher>
</profiles>
"""


def fastdds_environment(env: dict[str, str], directory: Path) -> dict[str, str]:
    """Add bringup's Fast DDS profile (:data:`FASTDDS_PROFILE`) unless the user has one or
    another RMW is chosen."""
    out = dict(env)
    rmw = out.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    if rmw != 'rmw_fastrtps_cpp' or out.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
        return out
    path = directory / 'fastdds_profile.xml'
    path.write_text(FASTDDS_PROFILE, encoding='utf-8')
    out['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(path)
    return out


def _float_or(text: object, default: float | None) -> float | None:
    """A diagnostics value as a finite float, else ``default``."""
    try:
        v = float(str(text))
    except ValueError:
        return default
    return v if math.isfinite(v) else default


def _float(v: float) -> str:
    return repr(float(v))


def node_command(
    spec: NodeSpec,
    scenario: str,
    params_file: str | None,
    seed: int | None = None,
    rate: float | str | None = None,
    namespace: str | None = None,
    python: str = sys.executable,
    await_nodes: Sequence[str] = (),
    extra: Sequence[str] = (),
) -> list[str]:
    """The command line of one node process (``await_nodes``: see base_sim's parameter;
    ``rate``: base_sim's ``rate_factor``, or :data:`MAX_RATE` for its ``skip_ahead``;
    ``extra``: more ROS arguments, e.g. ``-p name:=value`` or ``-r from:=to``)."""
    cmd = [python, '-m', spec.module, '--ros-args']
    if params_file:
        cmd += ['--params-file', params_file]
    cmd += ['-p', f'scenario:={scenario}', '-p', f'use_sim_time:={str(spec.sim_time).lower()}']
    if spec.name == 'base_sim':
        if seed is not None:
            cmd += ['-p', f'seed:={int(seed)}']
        if rate == MAX_RATE:
            cmd += ['-p', 'skip_ahead:=true']
        elif rate is not None:
            cmd += ['-p', f'rate_factor:={_float(float(rate))}']
        if await_nodes:
            # the start-up trigger waits until base_sim itself has discovered these nodes
            cmd += ['-p', f'await_nodes:=[{",".join(await_nodes)}]']
    cmd += list(extra)
    if namespace:
        cmd += ['-r', f'__ns:={namespace}']
    return cmd


def fault_arguments(spec: FaultSpec, seed: int) -> dict[str, list[str]]:
    """``--faults``: the extra ROS arguments of the detector (its output renamed
    ``detections_raw``), of base_sim (its lockstep waits for that output, not for the relay's,
    which drops and delays batches on purpose) and of the fault relay (the spec as parameters)."""
    relay = []
    for name in ('drop', 'delay', 'delay_prob', 'dup', 'reorder', 'nan'):
        v = getattr(spec, name)
        relay += ['-p', f'{name}:={int(v) if name == "delay" else _float(v)}']
    relay += ['-p', f'seed:={int(seed)}']
    raw = ['-r', 'detections:=detections_raw']
    return {'segment_detector': raw, 'base_sim': raw, RELAY.name: relay}


# --- process supervision -----------------------------------------------------------------------


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM if bringup itself dies (even by SIGKILL)."""
    try:
        import ctypes

        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001, S110 - not Linux: children may outlive a killed bringup
        pass


@dataclass
class Child:
    """A supervised child process."""

    name: str
    cmd: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    log: Any = None
    reported: bool = False

    def alive(self) -> bool:
        """Started and not yet exited."""
        return self.proc is not None and self.proc.poll() is None

    @property
    def pid(self) -> int:
        """The process id once started, -1 before."""
        return -1 if self.proc is None else self.proc.pid

    def start(self, env: dict[str, str]) -> None:
        """Start (or restart) the process, appending its output to its log file."""
        self.log = self.log_path.open('ab')
        self.proc = subprocess.Popen(
            self.cmd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # a terminal's Ctrl-C reaches bringup only; it stops us
            preexec_fn=_die_with_parent,  # noqa: PLW1509 - only prctl, no locks taken
        )
        self.reported = False

    @property
    def returncode(self) -> int | None:
        """Exit code, None while running."""
        return None if self.proc is None else self.proc.poll()

    def tail(self, lines: int = 5) -> str:
        """The last lines of the child's output."""
        try:
            text = self.log_path.read_text(encoding='utf-8', errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.rstrip().splitlines()[-lines:])


def stop_children(
    children: Sequence[Child], grace: float = GRACE_S, starting: Collection[str] = ()
) -> dict[str, int | None]:
    """SIGINT every running child, then SIGTERM and SIGKILL after ``grace`` each; exit codes.

    A child named in ``starting`` (not yet in the ROS graph, so perhaps still importing, before
    its ``main`` catches signals) gets SIGTERM first instead: there SIGINT is Python's
    ``KeyboardInterrupt``, which a library's bare ``except:`` can swallow (OpenCV's loader,
    ruamel.yaml's), while SIGTERM's default action ends the process at once. A child past that
    point treats SIGTERM as it treats SIGINT.
    """
    running = [c for c in children if c.proc is not None and c.proc.poll() is None]
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        for c in running:
            if c.proc is not None and c.proc.poll() is None:
                try:
                    c.proc.send_signal(
                        signal.SIGTERM if sig == signal.SIGINT and c.name in starting else sig
                    )
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(c.alive() for c in running):
            time.sleep(0.05)
        running = [c for c in running if c.alive()]
        if not running:
            break
    codes: dict[str, int | None] = {}
    for c in children:
        if c.proc is not None:
            try:
                c.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                pass
            codes[c.name] = c.proc.returncode
        if c.log is not None:
            c.log.close()
    return codes


# --- the monitor node (rclpy) ------------------------------------------------------------------


@dataclass
class EndState:
    """What the diagnostics said so far."""

    planner_goal: bool = False
    sim_goal: bool = False
    sim_goal_time: float | None = None
    collisions: int = 0
    no_safe_step: str | None = None
    sim_viewpoints: int = 0
    sim_path_length: float | None = None  # base_sim's true travel over the whole run [m]
    sim_min_clearance: float | None = None  # base_sim's smallest true clearance [m]
    sim_seen: bool = False
    planner_seen: bool = False
    notes: list[str] = field(default_factory=list)
    diagnostics: dict[str, dict[str, Any]] = field(default_factory=dict)  # node -> last values
    sim_mode: str = ''  # base_sim's mode: waiting, moving, stopped
    sim_time: float = 0.0  # base_sim's simulated time at its last diagnostics [s]
    waiting_since: float | None = None  # sim time the base began waiting at this viewpoint
    first_viewpoint: float | None = None  # wall s from bringup's start to the start-up trigger
    died: dict[str, Any] | None = None  # the child that died for good, for the summary

    def on_sim_mode(self, mode: str, sim_time: float | None, viewpoints: int) -> None:
        """Track how long (simulated time) the base has been waiting at one viewpoint."""
        if sim_time is None:
            return
        if mode != 'waiting' or self.sim_mode != 'waiting' or viewpoints != self.sim_viewpoints:
            self.waiting_since = sim_time if mode == 'waiting' else None
        self.sim_mode, self.sim_time = mode, sim_time

    def stopped_at_goal(self) -> bool:
        """The planner declared the goal, base_sim reported it and that it waits at a viewpoint:
        its last diagnostics and truth are in (it publishes them at every viewpoint, cycle
        start and the goal, so its last mode is current)."""
        return self.planner_goal and self.sim_goal and self.sim_mode == 'waiting'

    def last_capture_answered(self) -> bool:
        """The detections of the last capture have come (or there was none): the pipeline has
        finished the last viewpoint, so stopping the nodes loses none of its messages (measured
        before: a run ended at the goal as soon as the base waited there, and 2 of 4 bags on a
        loaded machine missed the goal pair's left image or camera_info)."""
        if len(self.captures) < self.sim_viewpoints:
            return False  # base_sim's diagnostics count a trigger not received here yet
        if not self.captures:
            return True
        last = round(self.captures[-1][0] * 1e9)
        return any(abs(k - last) <= 1_000_000 for k in self.detections)

    def localizer_caught_up(self) -> bool:
        """The localizer's last diagnostics count every detections message the monitor received
        (both read the same topic; it publishes diagnostics after every batch), or no localizer
        reports: its counters in the summary are final."""
        counted = self.diagnostics.get('localizer', {}).get('batches')
        return not isinstance(counted, int) or counted >= self.batches_seen

    def waited(self, seconds: float) -> bool:
        """The base has been waiting at one viewpoint for ``seconds`` of simulated time."""
        return (
            self.sim_mode == 'waiting'
            and self.waiting_since is not None
            and self.sim_time - self.waiting_since >= seconds
        )

    def stopped_at(self, log: RunLog) -> str:
        """Where the robot is: the last true pose (base_sim's ground_truth) and its mode."""
        if not log.truth:
            return 'no true pose received'
        t, x, y, yaw = log.truth[-1]
        mode = f', {self.sim_mode}' if self.sim_mode else ''
        return (
            f'robot at x={x:.3f} m y={y:.3f} m yaw={math.degrees(yaw):.1f} deg (true pose, '
            f'base_sim, t={t:.1f} s{mode}) after {self.sim_viewpoints} viewpoints'
        )

    batches_seen: int = 0  # detections messages the monitor received
    captures: list[tuple[float, float, float, float]] = field(default_factory=list)  # t x y yaw
    detections: dict[int, list[Any]] = field(default_factory=dict)  # stamp ns -> RosDetection


def _diag_values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _make_monitor(scenario: Scenario, log: RunLog, end: EndState, context: Any) -> Any:
    """The bringup's own node: fills ``log`` and ``end`` from the topics (imports rclpy)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from nav_msgs.msg import Path as PathMsg
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState, PointCloud2

    from viewplan_ros.estimation.localizer import RosDetection
    from viewplan_ros.ros import convert as ros_convert
    from viewplan_ros.ros import detections as ros_detections
    from viewplan_ros.ros.node_common import (
        LATCHED_QOS,
        LATCHED_READER_QOS,
        RELIABLE_QOS,
        TELEMETRY_QOS,
    )

    cycle_time = scenario.robot.cycle_time

    class MonitorNode(Node):
        """Subscribes to the run's topics for progress, summary and plot."""

        def __init__(self) -> None:
            super().__init__(
                'bringup_monitor',
                context=context,
                parameter_overrides=[Parameter('use_sim_time', Parameter.Type.BOOL, True)],
            )
            self.subscribed = False

        def subscribe(self) -> None:
            """Subscribe to the run's topics (once). base_sim awaits this node's readers: made
            when this node has discovered every other, so it sees the run from viewpoint 0."""
            if self.subscribed:
                return
            self.subscribed = True
            self.create_subscription(JointState, 'command', self._on_command, RELIABLE_QOS)
            self.create_subscription(
                PoseWithCovarianceStamped, 'pose', self._on_pose, LATCHED_READER_QOS
            )
            self.create_subscription(PoseStamped, 'ground_truth', self._on_truth, TELEMETRY_QOS)
            self.create_subscription(
                PoseStamped, 'camera_trigger', self._on_trigger, LATCHED_READER_QOS
            )
            self.create_subscription(PathMsg, 'target_trajectory', self._on_path, LATCHED_QOS)
            self.create_subscription(
                DiagnosticArray, 'diagnostics', self._on_diagnostics, TELEMETRY_QOS
            )
            self.create_subscription(PointCloud2, 'detections', self._on_detections, RELIABLE_QOS)
            # the pan, for the true camera pose of a detection without its camera_trigger
            self.create_subscription(JointState, 'joint_states', self._on_joints, TELEMETRY_QOS)

        def _on_joints(self, msg: JointState) -> None:
            if 'pan' in msg.name and len(msg.position) == len(msg.name):
                t = ros_convert.from_time(msg.header.stamp)
                log.pans.append((t, float(msg.position[list(msg.name).index('pan')])))

        def _on_detections(self, msg: PointCloud2) -> None:
            end.batches_seen += 1
            try:
                _stamp, rows = ros_detections.from_pointcloud2(msg)
            except ValueError as exc:
                end.notes.append(f'malformed detections: {exc}')
                return
            key = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            end.detections[key] = [
                RosDetection(r.landmark_id, np.array([r.x, r.y]), np.asarray(r.cov)) for r in rows
            ]

        def _on_command(self, msg: JointState) -> None:
            parsed = ros_convert.parse_command(msg)
            if isinstance(parsed, str):
                end.notes.append(f'malformed command: {parsed}')
                return
            stamp, u = parsed
            speed = float(msg.velocity[0]) if len(msg.velocity) else float(u[0]) / cycle_time
            log.commands.append(CommandSample(stamp, u, speed))

        def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
            parsed = ros_convert.parse_pose(msg)
            if not isinstance(parsed, str):
                log.poses.append(PoseSample(*parsed))

        def _on_truth(self, msg: PoseStamped) -> None:
            p = msg.pose
            t = ros_convert.from_time(msg.header.stamp)
            yaw = ros_convert.quaternion_yaw(p.orientation)
            log.truth.append((t, p.position.x, p.position.y, yaw))

        def _on_trigger(self, msg: PoseStamped) -> None:
            t = ros_convert.from_time(msg.header.stamp)
            if not log.triggers or abs(log.triggers[-1][0] - t) > 1e-6:
                p = msg.pose
                log.triggers.append((t, p.position.x, p.position.y))
                yaw = ros_convert.quaternion_yaw(p.orientation)
                end.captures.append((t, p.position.x, p.position.y, yaw))

        def _on_path(self, msg: PathMsg) -> None:
            log.trajectory = np.array(
                [(ps.pose.position.x, ps.pose.position.y) for ps in msg.poses], dtype=float
            ).reshape(-1, 2)

        def _on_diagnostics(self, msg: DiagnosticArray) -> None:
            for st in msg.status:
                name = st.name.rsplit('/', 1)[-1]
                v = _diag_values(st)
                end.diagnostics[name] = {k: _number_or_text(x) for k, x in v.items()}
                if name == 'base_sim':
                    end.sim_seen = True
                    end.on_sim_mode(
                        v.get('mode', ''),
                        _float_or(v.get('sim_time'), None),
                        _int(v.get('viewpoints')),
                    )
                    end.collisions = max(end.collisions, _int(v.get('collisions')))
                    end.sim_viewpoints = max(end.sim_viewpoints, _int(v.get('viewpoints')))
                    end.sim_path_length = _float_or(v.get('path_length'), end.sim_path_length)
                    end.sim_min_clearance = _float_or(
                        v.get('min_clearance'), end.sim_min_clearance
                    )
                    if v.get('goal_reached') == 'True':
                        end.sim_goal = True
                        if v.get('goal_time'):
                            end.sim_goal_time = float(v['goal_time'])
                elif name == 'planner':
                    end.planner_seen = True
                    if v.get('goal_reached') == 'True':
                        end.planner_goal = True
                    if v.get('no_safe_step') == 'True':
                        end.no_safe_step = v.get('reason') or st.message or 'no safe step'

    return MonitorNode()


def _number_or_text(text: str) -> int | float | str:
    """A diagnostics value as an int or float when it reads as one (for the summary JSON)."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        v = float(text)
    except ValueError:
        return text
    return v if math.isfinite(v) else text


def _int(value: str | None) -> int:
    try:
        return int(value) if value is not None else 0
    except ValueError:
        return 0


def fig11_ellipses(log: RunLog, end: EndState) -> list[ViewpointEllipses] | None:
    """Fig. 11's predicted (e2) and estimated (e3) ellipses at every viewpoint, from the
    localizer library replayed on the run's detections and commands
    (:func:`viewplan_ros.cli.replay.replay`); None without detections."""
    if not end.detections or not end.captures:
        return None
    from viewplan_ros.cli.replay import Recording, ViewpointState, replay

    rec = Recording(
        log.scenario,
        captures=sorted(end.captures),
        truth_t=[t for t, *_ in log.truth],
        truth_xyt=[(x, y, yaw) for _t, x, y, yaw in log.truth],
        commands=[(c.stamp, c.u) for c in log.commands],
        detections=end.detections,
    )
    states: list[ViewpointState] = []
    replay(rec, 'recorded', states)
    return [
        ViewpointEllipses(s.stamp, s.x[:3], s.cov[:3, :3], s.prior_x[:3], s.prior_cov[:3, :3])
        for s in states
    ]


# --- main --------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``viewplan-bringup``."""
    p = argparse.ArgumentParser(
        prog='viewplan-bringup',
        description='Run base_sim, stereo_camera_sim, segment_detector, localizer and planner '
        'as separate processes over DDS on one scenario; record, summarise, plot.',
    )
    p.add_argument('--scenario', required=True, help='scenario YAML (map and mission)')
    p.add_argument(
        '--params',
        help='ROS 2 parameter file for every node (default: config/viewplan.yaml)',
    )
    p.add_argument('--record', metavar='DIR', help='record every topic to this new MCAP bag')
    p.add_argument('--summary', metavar='FILE.json', help='write the summary JSON here')
    p.add_argument('--plot', metavar='FILE.png', help='plot the run (Fig. 11 and 12) here')
    p.add_argument('--seed', type=int, help="base_sim's control-noise seed")
    p.add_argument(
        '--rate',
        type=parse_rate,
        metavar='FACTOR',
        help="simulated s per real s, or 'max': as fast as the pipeline allows (base_sim's "
        'skip_ahead)',
    )
    p.add_argument(
        '--timeout', type=float, default=600.0, metavar='S', help='wall seconds (default 600)'
    )
    p.add_argument(
        '--respawn',
        type=int,
        nargs='?',
        const=3,
        default=0,
        metavar='N',
        help='restart a child that dies, up to N times each (N default 3)',
    )
    p.add_argument(
        '--discovery',
        choices=('localhost', 'subnet'),
        help='DDS discovery range (default: $ROS_AUTOMATIC_DISCOVERY_RANGE, else localhost)',
    )
    p.add_argument('--namespace', metavar='NS', help='run the whole robot under this namespace')
    p.add_argument('--log-dir', metavar='DIR', help="children's logs (default: a temp dir)")
    p.add_argument(
        '--only',
        nargs='+',
        choices=NODE_NAMES,
        metavar='NODE',
        help='debugging: start only these nodes (start the others yourself)',
    )
    p.add_argument(
        '--faults',
        metavar='SPEC',
        help='inject seeded faults between detector and localizer through a fault_relay node, '
        'e.g. drop=0.3,delay=2,delay_prob=0.3,dup=0.1,reorder=0.1,nan=0.05',
    )
    p.add_argument(
        '--fault-seed', type=int, default=0, metavar='N', help="the fault relay's seed (0)"
    )
    p.add_argument(
        '--nodes',
        type=_node_list,
        metavar='NAME,NAME,...',
        help='start only these nodes (comma-separated); the others run elsewhere on the same '
        'domain, and the start-up wait covers them too',
    )
    return p


def parse_rate(text: str) -> float | str:
    """``--rate``: a positive finite factor, or ``max`` (:data:`MAX_RATE`)."""
    if text.strip().lower() == MAX_RATE:
        return MAX_RATE
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a positive number or 'max', got {text!r}"
        ) from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'must be a positive number or max, got {text}')
    return value


def _node_list(text: str) -> list[str]:
    """``--nodes``: a comma-separated list of known node names, at least one."""
    names = [n.strip() for n in text.split(',') if n.strip()]
    unknown = [n for n in names if n not in NODE_NAMES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f'unknown node {", ".join(unknown) or "(none given)"} '
            f'(expected some of {",".join(NODE_NAMES)})'
        )
    return names


class _Progress:
    """The status line: refreshed in place on a terminal, plain lines (on change) otherwise."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.tty = stream.isatty()
        self.last = ''
        self.last_key: tuple[int, int] | None = None
        self.last_time = 0.0

    def show(self, log: RunLog, elapsed: float, force: bool = False) -> None:
        now = time.monotonic()
        if self.tty:
            if force or now - self.last_time >= 0.2:
                self.stream.write('\r' + status_line(log, elapsed) + '\x1b[K')
                self.stream.flush()
                self.last_time = now
            return
        key = (log.viewpoints, len(log.commands))
        if force or key != self.last_key or now - self.last_time >= 10.0:
            self.stream.write(status_line(log, elapsed) + '\n')
            self.stream.flush()
            self.last_key, self.last_time = key, now

    def message(self, text: str) -> None:
        if self.tty:
            self.stream.write('\r\x1b[K')
        self.stream.write(text + '\n')
        self.stream.flush()


# --- 1. validation: the run's plan (no ROS, nothing started) -----------------------------------


class InvalidRun(Exception):
    """Bad input: the message names what is wrong and where (printed as ``error: MESSAGE``)."""


@dataclass(frozen=True)
class RunPlan:
    """Everything a run needs, checked by :func:`validate` before anything starts.

    ``specs`` are the nodes started here (with ``--faults`` the relay too, where the detector
    runs); ``expected`` names every node of the run, with ``--nodes`` also those started
    elsewhere; ``extra`` holds each node's additional ROS arguments from ``--faults``."""

    scenario: Scenario
    scenario_path: str  # absolute
    params_file: str | None  # absolute; None: no parameter file
    param_values: dict[str, dict[str, Any]]  # the parameter file's sections, checked
    specs: tuple[NodeSpec, ...]
    expected: tuple[str, ...]
    extra: dict[str, tuple[str, ...]]
    seed: int | None
    rate: float | str | None
    timeout: float
    respawn: int
    discovery: str | None
    namespace: str | None  # fully qualified ('/robot1'), or None
    record: str | None
    summary: str | None
    plot: str | None
    log_dir: str | None
    ros_args: tuple[str, ...]  # for bringup's own monitor node

    @property
    def awaited(self) -> list[str]:
        """The nodes base_sim holds the start-up viewpoint for, but bringup's monitor: every
        other node of the run, and the recorder (with ``--record``: so the bag gets base_sim's
        first messages; measured by test_bag_integrity, without it 2 of 32 interrupted
        recordings had nothing from base_sim, which started 16 s after it)."""
        names = [name for name in self.expected if name != 'base_sim']
        return [*names, RECORDER.name] if self.record else names

    @property
    def base_here(self) -> bool:
        """base_sim is started by this bringup."""
        return any(spec.name == 'base_sim' for spec in self.specs)

    @property
    def awaited_by_base(self) -> list[str]:
        """base_sim's ``await_nodes``: :attr:`awaited`, and with base_sim here the monitor,
        which subscribes once it has discovered every node (see MonitorNode.subscribe):
        discovery is pairwise, and a run that is over in seconds (--rate max) can end before a
        late pair has met (measured: no localizer diagnostics, no perception in the summary)."""
        return [*self.awaited, 'bringup_monitor'] if self.base_here else self.awaited

    def _ns_args(self) -> list[str]:
        return ['-r', f'__ns:={self.namespace}'] if self.namespace else []

    def recorder_command(self) -> list[str]:
        """The recorder's command line (``--record``)."""
        return [
            sys.executable,
            '-m',
            RECORDER.module,
            '--output',
            str(self.record),
            '--custom',
            f'viewplan.scenario_path={self.scenario_path}',
            '--custom',
            f'viewplan.scenario_yaml={Path(self.scenario_path).read_text(encoding="utf-8")}',
            '--ros-args',
            *self._ns_args(),
        ]

    def node_commands(self, state_dir: Path) -> list[tuple[str, list[str]]]:
        """``(name, command line)`` of every node started here. The localizer and the planner
        get their restart hand-over file in ``state_dir``; a restarted planner holds its
        commands until base_sim and the localizer have matched its new writer."""
        extra = {name: list(args) for name, args in self.extra.items()}
        for name in HANDOVER_NODES:
            extra[name] = [*extra.get(name, []), '-p', f'state_file:={state_dir / f"{name}.json"}']
        extra['planner'] = [
            *extra.get('planner', []),
            '-p',
            'await_subscribers:=[base_sim,localizer]',
        ]
        return [
            (
                spec.name,
                node_command(
                    spec,
                    self.scenario_path,
                    self.params_file,
                    self.seed,
                    self.rate,
                    self.namespace,
                    await_nodes=self.awaited_by_base,
                    extra=extra.get(spec.name, ()),
                ),
            )
            for spec in self.specs
        ]


def parse_command_line(argv: Sequence[str] | None) -> tuple[argparse.Namespace, list[str]]:
    """The options, and the ROS arguments after ``--ros-args`` (``ros2 run ... --ros-args``:
    for bringup's own monitor node). A bad option exits 2 (argparse)."""
    args = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if '--ros-args' in args:
        i = args.index('--ros-args')
        args, ros_args = args[:i], args[i + 1 :]
    return build_parser().parse_args(args), ros_args


def _namespace(text: str) -> str:
    """``--namespace`` fully qualified (rcl wants it so: 'robot1' means '/robot1')."""
    ns_text = '/' + text.strip('/')
    parts = ns_text[1:].split('/')
    if not all(part and (part[0].isalpha() or part[0] == '_') for part in parts) or not all(
        ch.isalnum() or ch in '_/' for ch in ns_text
    ):
        raise InvalidRun(
            f'--namespace: {text!r} is not a ROS namespace (letters, digits '
            "and '_', each part starting with a letter or '_', parts separated by '/')"
        )
    return ns_text


def validate(opts: argparse.Namespace, ros_args: Sequence[str] = ()) -> RunPlan:
    """Check everything a run needs before anything starts (module text, step 1): the
    scenario, the option combinations, ``--faults``, the node modules, the parameter file,
    ``--timeout``, ``--namespace`` and that the ``--record`` bag is new. Raises
    :class:`InvalidRun` with the first problem."""
    try:
        scenario = load_scenario(opts.scenario)
    except ScenarioError as exc:
        raise InvalidRun(str(exc)) from None
    if opts.only is not None and opts.nodes is not None:
        raise InvalidRun('--only and --nodes: give one of them')
    domain_problem = domain_id_problem(os.environ.get('ROS_DOMAIN_ID'))
    if domain_problem is not None:
        raise InvalidRun(domain_problem)
    faults: FaultSpec | None = None
    if opts.faults is not None:
        try:
            faults = parse_spec(opts.faults)
        except ValueError as exc:
            raise InvalidRun(f'--faults: {exc}') from None
        if not 0 <= opts.fault_seed < 2**31:
            raise InvalidRun(f'--fault-seed: must lie in 0..2^31-1, got {opts.fault_seed}')
    system = (*NODES, RELAY) if faults is not None else NODES
    chosen = opts.nodes if opts.nodes is not None else opts.only
    if chosen is not None and faults is not None and 'segment_detector' in chosen:
        chosen = [*chosen, RELAY.name]  # the relay runs where the detector runs
    specs = tuple(n for n in system if chosen is None or n.name in chosen)
    # the nodes base_sim waits for: with --nodes also those running elsewhere
    expected = tuple(n.name for n in (system if opts.nodes is not None else specs))
    extra = fault_arguments(faults, opts.fault_seed) if faults is not None else {}
    missing = missing_modules([*specs, *([RECORDER] if opts.record else [])])
    if missing:
        names = ', '.join(f'{m.name} ({m.module})' for m in missing)
        raise InvalidRun(f'cannot start: node module not found: {names}')
    params_file = opts.params or default_params_file()
    try:
        param_values = validate_params_file(params_file) if params_file is not None else {}
        if opts.timeout <= 0 or not math.isfinite(opts.timeout):
            raise ParameterError(f'--timeout: must be a positive number, got {opts.timeout}')
    except ParameterError as exc:
        raise InvalidRun(str(exc)) from None
    namespace = _namespace(opts.namespace) if opts.namespace is not None else None
    if opts.record and Path(opts.record).exists():
        raise InvalidRun(f'--record: {opts.record} exists already (a bag must be new)')
    return RunPlan(
        scenario=scenario,
        scenario_path=str(Path(opts.scenario).resolve()),
        params_file=str(Path(params_file).resolve()) if params_file is not None else None,
        param_values=param_values,
        specs=specs,
        expected=expected,
        extra={name: tuple(args) for name, args in extra.items()},
        seed=opts.seed,
        rate=opts.rate,
        timeout=opts.timeout,
        respawn=opts.respawn,
        discovery=opts.discovery,
        namespace=namespace,
        record=opts.record,
        summary=opts.summary,
        plot=opts.plot,
        log_dir=opts.log_dir,
        ros_args=tuple(ros_args),
    )


# --- 2. supervision ------------------------------------------------------------------------------


@dataclass
class RunResult:
    """How a supervised run ended: the end reason and its detail, what the monitor saw, the
    children's exit codes, which of them were stopped while perhaps still starting (SIGTERM
    first), the wall clock at the end and the recorder's last log line (``--record``)."""

    reason: str
    detail: str
    log: RunLog
    end: EndState
    codes: dict[str, int | None]
    starting: set[str]
    ended: float
    bag_note: str | None = None


class Supervisor:
    """Starts the run's processes in order, waits for their readiness, restarts (``--respawn``)
    and drains after a death, ends on the first end event or signal, and stops every child
    (module text, steps 2-5).

    Signals: ``signals`` is the list the stop signals are recorded in. ``viewplan-bringup``
    (:mod:`viewplan_ros.cli.bringup_cli`) passes the list its early handler has filled since
    before the heavy imports, and keeps that handler installed until :meth:`run` installs this
    object's own, which appends to the same list: no signal is lost in between. A signal
    recorded before any process started ends the run there (``interrupted``); once children
    run, a signal ends the watch loop within one spin (50 ms), no further child is started, and
    every child and the recorder are stopped (:func:`stop_children`)."""

    def __init__(
        self,
        plan: RunPlan,
        signals: list[int] | None = None,
        t_start: float | None = None,
        err: TextIO | None = None,
    ) -> None:
        self.plan = plan
        self.signals: list[int] = [] if signals is None else signals
        self.t_start = T_START if t_start is None else t_start
        self.progress = _Progress(sys.stderr if err is None else err)
        self.children: list[Child] = []
        self.recorder: Child | None = None
        self.monitor: Any = None  # bringup's own node, and its executor (_start_monitor)
        self.executor: Any = None
        self.log = RunLog(plan.scenario)
        self.end = EndState()
        self.reason = 'interrupted'
        self.detail = ''
        # the watch loop's state
        self.settle_until: float | None = None
        self.died: Child | None = None  # the first child that died for good (no restart left)
        self.died_code: int | None = None
        self.drain_until = 0.0
        self.answered_at: float | None = None
        self.late_warned = False

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.signals.append(signum)

    # --- set-up ---------------------------------------------------------------------------

    def _prepare(self) -> None:
        """The children's environment (domain, discovery, the Fast DDS profile), the log
        directory, fresh restart hand-over files, and the children (not started)."""
        plan = self.plan
        env = ros_environment(dict(os.environ), plan.discovery)
        os.environ['ROS_DOMAIN_ID'] = env['ROS_DOMAIN_ID']
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env['ROS_AUTOMATIC_DISCOVERY_RANGE']
        self.log_dir = Path(plan.log_dir or tempfile.mkdtemp(prefix='viewplan_bringup_'))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = fastdds_environment(env, self.log_dir)
        for key in ('FASTRTPS_DEFAULT_PROFILES_FILE',):
            if key in env:
                os.environ[key] = env[key]
        self.env = env
        if plan.record:
            self.recorder = Child(
                RECORDER.name, plan.recorder_command(), self.log_dir / 'recorder.log'
            )
        # restart hand-over files of the localizer and the planner (see their modules), fresh
        state_dir = self.log_dir / 'state'
        state_dir.mkdir(exist_ok=True)
        for name in HANDOVER_NODES:
            for old in (state_dir / f'{name}.json', state_dir / f'{name}.json.tmp'):
                old.unlink(missing_ok=True)
        self.children = [
            Child(name, cmd, self.log_dir / f'{name}.log')
            for name, cmd in plan.node_commands(state_dir)
        ]
        # with --nodes, the nodes started elsewhere are waited for as well
        self.elsewhere = [n for n in plan.awaited if n not in {c.name for c in self.children}]

    def _all(self) -> list[Child]:
        return [*self.children, *([self.recorder] if self.recorder else [])]

    def spin_for(self, seconds: float, until: Callable[[], bool] = lambda: False) -> bool:
        """Spin the monitor until ``until()``, a signal, or ``seconds``; ``until()``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not self.signals:
            if until():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return until()

    def subscribed(self, name: str) -> bool:
        """Node ``name`` is in the graph with a subscription of its own."""
        try:
            subs = self.monitor.get_subscriber_names_and_types_by_node(
                name, self.plan.namespace or '/'
            )
        except Exception:  # noqa: BLE001 - not in the graph yet
            return False
        # /clock (use_sim_time) and /parameter_events come with the node itself, before its
        # constructor has built anything: wait for a subscription of its own
        return any(topic not in ('/clock', '/parameter_events') for topic, _types in subs)

    def all_discovered(self) -> bool:
        """Every child (or its exit) and every node started elsewhere is in the graph."""
        return all(
            self.subscribed(c.name) or c.returncode is not None for c in self.children
        ) and all(self.subscribed(n) for n in self.elsewhere)

    def _start_recorder(self, recorder: Child) -> None:
        """Start the recorder and wait until it has subscribed (RuntimeError if it does not)."""
        recorder.start(self.env)
        self.progress.message(f'started recorder (pid {recorder.pid}) -> {self.plan.record}')

        def recorder_ready() -> bool:
            infos = self.monitor.get_subscriptions_info_by_topic(
                self.monitor.resolve_topic_name('command')
            )
            return any(i.node_name == RECORDER.name for i in infos)

        if (
            not self.spin_for(
                RECORDER_READY_S, lambda: recorder_ready() or recorder.returncode is not None
            )
            and not self.signals
        ):
            raise RuntimeError('the recorder did not subscribe in time')
        if recorder.returncode is not None:
            raise RuntimeError(
                f'the recorder exited with code {recorder.returncode}: {recorder.tail(3)}'
            )

    def _start_children(self) -> None:
        """Every node at once, base_sim (the clock and the viewpoint trigger) too: it holds the
        start-up viewpoint until every other node (await_nodes, with --nodes also those started
        elsewhere) is in its graph with its own readers and they are matched, so the trigger
        reaches the camera live however late a node comes. (Before base_sim waited for the
        readers, the camera missed the start-up trigger in 2 of 4 runs started at once; bringup
        then started base_sim last, which cost its import time and a second.)"""
        for c in self.children:
            if self.signals:  # interrupted while starting: start nothing more
                break
            c.start(self.env)
            self.progress.message(f'started {c.name} (pid {c.pid})')

    # --- the run ----------------------------------------------------------------------------

    def run(self) -> RunResult | None:
        """Start, watch and stop the run; None if a signal came before any process started
        (the message says so)."""
        self._prepare()
        plan = self.plan
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        self.t0 = time.monotonic()
        env = self.env
        self.progress.message(
            f"bringup: scenario '{plan.scenario.name}', ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, "
            f'discovery {env["ROS_AUTOMATIC_DISCOVERY_RANGE"].lower()}, logs in {self.log_dir}'
        )
        if self.signals:  # a signal during validation (viewplan-bringup collects them early)
            for s, h in previous.items():
                signal.signal(s, h)
            self.progress.message(
                f'bringup: ended: interrupted ({signal.Signals(self.signals[0]).name}) before '
                'any process started'
            )
            return None
        starting: set[str] = set()  # children stopped while perhaps still starting
        context: Any = None
        try:
            # Without a recorder to wait for, the children start before bringup's own node:
            # they take a second or more to import and build theirs, and base_sim waits for
            # the monitor anyway (measured: importing rclpy, initialising and building the
            # monitor took 0.3-0.6 s, all of it before the first child started).
            if self.recorder is None:
                self._start_children()
            context = self._start_monitor()
            if self.recorder is not None:
                self._start_recorder(self.recorder)
                self._start_children()
            self.late_warned = not any(c.name == 'base_sim' for c in self.children)
            if not plan.base_here:
                self.monitor.subscribe()
            self._watch()
            if self.died is not None:
                self._explain_death(self.died)
        except RuntimeError as exc:
            self.reason, self.detail = 'failed', str(exc)
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            self.progress.show(self.log, time.monotonic() - self.t0, force=True)
            starting, codes = self._stop()
            if context is not None:
                self.executor.shutdown()
                self.monitor.destroy_node()
                context.try_shutdown()
        return RunResult(
            self.reason,
            self.detail,
            self.log,
            self.end,
            codes,
            starting,
            time.monotonic(),
            None if self.recorder is None else self.recorder.tail(1),
        )

    def _start_monitor(self) -> Any:
        """rclpy, bringup's own context and its monitor node (not yet subscribed); the
        context."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        context = rclpy.Context()
        rclpy.init(
            args=['bringup', '--ros-args', *self.plan._ns_args(), *self.plan.ros_args],
            context=context,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        self.monitor = _make_monitor(self.plan.scenario, self.log, self.end, context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.monitor)
        return context

    def _watch(self) -> None:
        """Spin until the first end event (module text, step 5); sets the reason and detail."""
        while True:
            if self.signals:
                self.reason = 'interrupted'
                self.detail = signal.Signals(self.signals[0]).name
                return
            self.executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            self._observe(now)
            deaths = self._deaths(now)
            if deaths == 'restarted':
                continue
            if deaths == 'ended' or self._ended(now):
                return

    def _observe(self, now: float) -> None:
        """Progress, the monitor's subscriptions, the start-up viewpoint and the warning when
        it is late."""
        log, end = self.log, self.end
        self.progress.show(log, now - self.t0)
        if not self.monitor.subscribed and self.all_discovered():
            self.monitor.subscribe()
        if end.first_viewpoint is None and log.triggers:
            end.first_viewpoint = now - self.t_start
            self.progress.message(f'bringup: viewpoint 0 at {end.first_viewpoint:.2f} s wall')
        if not self.late_warned and now - self.t0 > NODES_READY_S:
            self.late_warned = True
            if not log.triggers:
                missing = [c.name for c in self.children if not self.subscribed(c.name)] + [
                    f'{n} (elsewhere)' for n in self.elsewhere if not self.subscribed(n)
                ]
                self.progress.message(
                    f'bringup: warning: no start-up viewpoint after {NODES_READY_S:g} s: '
                    f'base_sim waits for {", ".join(self.plan.awaited_by_base)}; not discovered '
                    'by bringup: ' + (', '.join(missing) or 'none')
                )

    def _deaths(self, now: float) -> str:
        """A child that exited: restarted (``--respawn``: 'restarted'), or the first death for
        good, after which the run drains (or ends at once: 'ended'); '' otherwise."""
        dead = [c for c in self._all() if c.returncode is not None and not c.reported]
        if not dead or self.settle_until is not None:
            return ''
        c = dead[0]
        if c is not self.recorder and c.restarts < self.plan.respawn:
            c.restarts += 1
            self.progress.message(
                f'{c.name} exited with code {c.returncode}; restarting '
                f'({c.restarts}/{self.plan.respawn})'
            )
            c.log.close()
            c.start(self.env)
            return 'restarted'
        c.reported = True
        if self.died is not None:
            self.end.notes.append(f'{c.name} exited with code {c.returncode} as well')
            return ''
        self.died, self.died_code = c, c.returncode
        if c is self.recorder or c.name == 'base_sim' or not self.end.sim_seen:
            # nothing to watch: the simulator (or the bag) is gone, or no base_sim has
            # reported yet (none started, or it is still starting up)
            return 'ended'
        # watch on until the robot has stopped (see the module text)
        self.drain_until = now + DRAIN_S
        self.progress.message(
            f'{c.name} exited with code {c.returncode}; watching where the robot stops'
        )
        return ''

    def _ended(self, now: float) -> bool:
        """The end events, then the settling time after goal, collision or no safe step."""
        end = self.end
        if self.settle_until is not None:
            if now >= self.settle_until:
                return True
            done = (
                self.reason == 'goal'
                and end.stopped_at_goal()
                and end.last_capture_answered()
                and end.localizer_caught_up()
            )
            if not done or self.recorder is None:
                return done
            # recording: the writers stay up a little longer, so that the recorder gets what
            # they still repair (measured: a CI run's bag lacked the goal pair's two
            # camera_info, published before its images, which the bag had)
            if self.answered_at is None:
                self.answered_at = now
            return now >= self.answered_at + REPAIR_S
        if end.collisions > 0:
            self.reason, self.detail = 'collision', f'{end.collisions} collision(s) (base_sim)'
        elif end.no_safe_step is not None:
            self.reason, self.detail = 'no_safe_step', end.no_safe_step
        elif end.planner_goal or (
            end.sim_goal and 'planner' not in {c.name for c in self.children}
        ):
            self.reason = 'goal'
        elif self.died is not None and end.waited(2.0 * self.plan.scenario.robot.cycle_time):
            self.reason, self.detail = 'stopped', 'waiting for a command'
            return True  # the waiting base's diagnostics are the last word
        elif self.died is not None and now > self.drain_until:
            self.reason, self.detail = 'still_moving', f'still moving after {DRAIN_S:g} s wall'
            return True
        elif now - self.t0 > self.plan.timeout:
            self.reason, self.detail = 'timeout', f'{self.plan.timeout:g} s wall'
            return True
        else:
            return False
        self.settle_until = now + SETTLE_S  # let base_sim's last diagnostics and truth arrive
        return False

    def _explain_death(self, died: Child) -> None:
        """The run ends child_died whatever followed; the detail says what did."""
        reason, detail = self.reason, self.detail
        after = {
            'stopped': 'then the base stopped at a viewpoint, waiting for a command',
            'still_moving': f'the base was still moving {DRAIN_S:g} s later',
            'goal': 'the planner then reported the goal',
            'collision': f'then a collision: {detail}',
            'no_safe_step': f'then the planner found no safe step: {detail}',
            'timeout': f'then the run timed out ({detail})',
            'interrupted': f'then the run was interrupted ({detail})',
        }.get(reason, reason)
        where = self.end.stopped_at(self.log)
        detail = f'{died.name} exited with code {self.died_code}; {after}; {where}'
        self.end.died = {'node': died.name, 'exit_code': self.died_code, 'then': reason}
        tail = died.tail()
        if tail:
            detail += f'; last output:\n{tail}'
        self.reason, self.detail = 'child_died', detail

    def _stop(self) -> tuple[set[str], dict[str, int | None]]:
        """Stop every child, the recorder last; which were perhaps still starting (not in the
        graph: SIGTERM first, see :func:`stop_children`) and the exit codes."""
        try:
            in_graph = {n for n, _ns in self.monitor.get_node_names_and_namespaces()}
        except Exception:  # noqa: BLE001 - no graph (or no monitor): every child as starting
            in_graph = set()
        starting = {c.name for c in self._all()} - in_graph
        codes = stop_children(self.children, starting=starting)
        if self.recorder is not None:
            codes.update(stop_children([self.recorder], starting=starting))
        return starting, codes


# --- 3. the outputs: summary, plot, exit status ------------------------------------------------


def report(plan: RunPlan, result: RunResult, progress: _Progress, t_start: float) -> int:
    """Summarise the run (printed on stdout, and to ``--summary``), plot it (``--plot``), print
    how it ended; the exit status (module text)."""
    log, end, reason, detail = result.log, result.end, result.reason, result.detail
    log.reached_goal = end.sim_goal
    log.goal_time = end.sim_goal_time
    log.collisions = end.collisions
    log.viewpoint_counter = end.sim_viewpoints
    log.sim_path_length = end.sim_path_length
    log.sim_min_clearance = end.sim_min_clearance
    # perception against the truth (run_summary.perception)
    log.goal_declared = end.planner_goal
    log.goal_tolerance = base_sim_goal_tolerance(plan.param_values)
    log.localizer_counters = end.diagnostics.get('localizer')
    log.captures = sorted(end.captures)
    log.detections = {
        ns * 1e-9: [DetectionSample(d.landmark_id, d.xy, d.cov) for d in rows]
        for ns, rows in end.detections.items()
    }
    entry = run_entry(log)
    planner_only = reason == 'goal' and (not entry['reached_goal'] or entry['false_goals'])
    log.outcome = 'goal (planner only)' if planner_only else reason
    summary = summarize(plan.scenario.name, [entry])
    summary['outcome'] = log.outcome  # bringup only: the end reason (viewplan-sweep reads it)
    # every node's last diagnostics (counters of faults seen, commands, ...), by node name
    summary['node_diagnostics'] = {k: end.diagnostics[k] for k in sorted(end.diagnostics)}
    # bringup only: wall seconds from its start to the start-up viewpoint and to the end
    summary['wall_s'] = {
        'first_viewpoint': None if end.first_viewpoint is None else round(end.first_viewpoint, 3),
        'end': round(result.ended - t_start, 3),
    }
    if end.died is not None:
        stop = log.truth[-1] if log.truth else None
        summary['child_died'] = {
            **end.died,
            'viewpoints': end.sim_viewpoints,
            'base_mode': end.sim_mode,
            'true_pose': None if stop is None else [stop[1], stop[2], stop[3]],
        }
    if reason == 'goal' and not entry['reached_goal']:
        detail = 'the planner reports the goal, base_sim (true pose) does not'
    elif entry['false_goals']:
        detail = (
            'the planner reports the goal, the true pose is outside the goal tolerance '
            f'({log.goal_tolerance:g} m)'
        )
    progress.message(f'bringup: ended: {reason}' + (f': {detail}' if detail else ''))
    progress.message('bringup: perception: ' + perception_line(entry))
    codes, starting = result.codes, result.starting
    stopped = {n: -signal.SIGTERM if n in starting else -signal.SIGINT for n in codes}
    unclean = {n: c for n, c in codes.items() if c not in (0, None, stopped[n])}
    if unclean:
        progress.message(
            'bringup: exit codes: ' + ', '.join(f'{n} {c}' for n, c in unclean.items())
        )
    if result.bag_note is not None:
        progress.message(f'bringup: bag {plan.record} ({result.bag_note})')
    if plan.summary:
        Path(plan.summary).write_text(json.dumps(summary, indent=2) + '\n', encoding='utf-8')
    if plan.plot:
        try:
            log.ellipses = fig11_ellipses(log, end)
            plot_run(log, plan.plot)
        except Exception as exc:  # noqa: BLE001 - the summary matters more than the plot
            progress.message(f'bringup: plot failed: {exc}')
    print(json.dumps(summary, indent=2), flush=True)
    ok = entry['reached_goal'] and not entry['collisions'] and not entry['false_goals']
    return EXIT_GOAL if ok else EXIT_NOT_REACHED


def main(
    argv: Sequence[str] | None = None,
    signals: list[int] | None = None,
    t_start: float | None = None,
) -> int:
    """Run the system on one scenario; see the module text. Returns the exit status.

    ``signals``: the stop signals caught so far, and where later ones go until the
    :class:`Supervisor` installs its handler (``viewplan-bringup``'s early handler fills it);
    ``t_start``: bringup's start (monotonic), by default when this module was imported."""
    opts, ros_args = parse_command_line(argv)
    err = sys.stderr
    try:
        plan = validate(opts, ros_args)
    except InvalidRun as exc:
        print(f'error: {exc}', file=err)
        return EXIT_INVALID
    supervisor = Supervisor(plan, signals, t_start, err)
    result = supervisor.run()
    if result is None:  # interrupted before any process started
        return EXIT_NOT_REACHED
    return report(plan, result, supervisor.progress, supervisor.t_start)


if __name__ == '__main__':
    raise SystemExit(main())
