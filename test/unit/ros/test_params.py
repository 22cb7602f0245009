"""Bad parameters, for every node: refused with a reason, at start-up and at run time.

Start-up: a value out of range, of the wrong type, or not finite stops the node with exit status
2 and one line ``error: NODE: parameter NAME: reason``, never a traceback. Run time: all five
nodes run over DDS and a probe node's parameter client (the ``/NODE/set_parameters`` service) sets
bad values; each is refused (``successful`` False, a reason naming the problem) and
``get_parameters`` afterwards returns the old value. A good value on a settable parameter is
accepted, so the refusals are not a dead service.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from ros_harness import REPO, call_service, node_process, probe_node, spin_until

SCENARIO = REPO / 'config' / 'scenarios' / 'corridor_8m.yaml'
TIMEOUT = 30.0  # s real: process start-up and discovery on a loaded machine

MODULES = {
    'base_sim': 'sim_nodes.base_sim_node',
    'stereo_camera_sim': 'sim_nodes.stereo_camera_sim_node',
    'segment_detector': 'viewplan_ros.nodes.segment_detector_node',
    'localizer': 'viewplan_ros.nodes.localizer_node',
    'planner': 'viewplan_ros.nodes.planner_node',
}

# node -> (override, parameter, words the reason must contain)
STARTUP = [
    ('base_sim', 'rate_factor:=0.0', 'rate_factor', 'outside its range [0.01, 1000]'),
    ('base_sim', 'rate_factor:=20', 'rate_factor', 'write 20.0'),
    ('base_sim', 'seed:=1.5', 'seed', 'expected an integer'),
    ('stereo_camera_sim', 'wall_height:=1000.0', 'wall_height', 'outside its range'),
    ('stereo_camera_sim', 'frame_id:=[1,2]', 'frame_id', 'expected a string'),
    ('stereo_camera_sim', 'pole_radius:=.inf', 'pole_radius', 'not a finite number'),
    ('segment_detector', 'region_sigma:=0.1', 'region_sigma', 'outside its range'),
    ('segment_detector', 'min_length:=abc', 'min_length', 'expected an integer'),
    ('segment_detector', 'check_occlusion:=2', 'check_occlusion', 'expected a bool'),
    ('localizer', 'history:=1', 'history', 'outside its range [2, 64]'),
    ('localizer', 'detection_timeout:=true', 'detection_timeout', 'expected a float'),
    ('localizer', 'stamp_tolerance:=.nan', 'stamp_tolerance', 'not a finite number'),
    ('planner', 'k_sigma:=20.0', 'k_sigma', 'outside its range [1, 10]'),
    ('planner', 'stale_age:=5', 'stale_age', 'write 5.0'),
    ('planner', 'max_consecutive_stops:=-1', 'max_consecutive_stops', 'outside its range'),
]


def test_bad_parameter_at_start_up_stops_the_node_with_one_line(
    ros_env: dict[str, str],
) -> None:
    """15 start-ups (3 per node): exit status 2, one `error:` line naming node, parameter and
    reason, no traceback. Run five at a time, each bounded."""
    results: list[tuple[tuple[str, str, str, str], int, str]] = []
    for batch in range(0, len(STARTUP), 5):
        procs = []
        for case in STARTUP[batch : batch + 5]:
            node, override, _, _ = case
            cmd = [sys.executable, '-m', MODULES[node], '--ros-args']
            cmd += ['-p', f'scenario:={SCENARIO}', '-p', override]
            procs.append((case, subprocess.Popen(cmd, env=ros_env, cwd=REPO, text=True,
                                                 stdout=subprocess.PIPE,
                                                 stderr=subprocess.STDOUT)))  # fmt: skip
        for case, proc in procs:
            try:
                out, _ = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
            results.append((case, proc.returncode, out))
    problems = []
    for (node, override, name, words), code, out in results:
        errors = [line for line in out.splitlines() if line.startswith('error:')]
        ok = (
            code == 2
            and 'Traceback' not in out
            and len(errors) == 1
            and errors[0].startswith(f'error: {node}: parameter {name}: ')
            and words in errors[0]
        )
        if not ok:
            problems.append(f'{node} -p {override}: exit {code}\n{out}')
    print(f'\nparameters: {len(results)} start-ups with a bad value refused')
    assert not problems, '\n'.join(problems)


def _value(msg: Any) -> Any:
    """A ParameterValue message's value."""
    value = parameter_value_to_python(msg)
    return list(value) if not isinstance(value, str | bool | int | float) else value


# node -> [(parameter, bad value, words the reason must contain)]; settable -> a good new value
RUNTIME: dict[str, list[tuple[str, Any, str]]] = {
    'base_sim': [
        ('rate_factor', 5000.0, 'range'),
        ('rate_factor', 'fast', 'type'),
        ('rate_factor', math.nan, 'range'),
        ('rate_factor', math.inf, 'range'),
        ('rate_factor', 20, 'type'),
        ('diagnostic_period', -1.0, 'range'),
        ('seed', 7, 'read-only'),
        ('goal_tolerance', 0.5, 'read-only'),
        ('use_sim_time', True, 'fixed at start-up'),
    ],
    'stereo_camera_sim': [
        ('wall_height', 3.0, 'read-only'),
        ('wall_height', math.nan, ''),
        ('seed', 'one', 'read-only'),
        ('noise_sigma', 100.0, ''),
        ('use_sim_time', True, 'fixed at start-up'),
    ],
    'segment_detector': [
        ('min_length', 20, 'read-only'),
        ('region_sigma', math.inf, ''),
        ('edge_threshold', 'high', 'read-only'),
        ('check_occlusion', 1, 'read-only'),
        ('use_sim_time', False, 'fixed at start-up'),
    ],
    'localizer': [
        ('detection_timeout', 120.0, 'range'),
        ('detection_timeout', -0.5, 'range'),
        ('detection_timeout', math.nan, 'range'),
        ('detection_timeout', '1.5', 'type'),
        ('detection_timeout', 2, 'type'),
        ('history', 16, 'read-only'),
        ('use_sim_time', False, 'fixed at start-up'),
    ],
    'planner': [
        ('stale_age', 0.0, 'range'),
        ('stale_age', math.inf, 'range'),
        ('stale_age', 'old', 'type'),
        ('k_sigma', 3.0, 'read-only'),
        ('max_consecutive_stops', 20, 'read-only'),
        ('use_sim_time', False, 'fixed at start-up'),
    ],
}
GOOD = {'base_sim': ('rate_factor', 10.0), 'localizer': ('detection_timeout', 1.0),
        'planner': ('stale_age', 20.0)}  # fmt: skip


def test_bad_parameter_at_run_time_is_refused_and_the_old_value_kept(
    ros_env: dict[str, str], tmp_path: Path
) -> None:
    """All five nodes over DDS; 32 bad set_parameters calls through their parameter services:
    each refused with a reason, the old value read back; a good value is accepted."""
    common = ['-p', f'scenario:={SCENARIO}']
    with (
        node_process(MODULES['base_sim'], ros_env, *common, '-p', 'await_planner:=false') as b,
        node_process(MODULES['stereo_camera_sim'], ros_env, *common) as c,
        node_process(MODULES['segment_detector'], ros_env, *common,
                     '-p', 'use_sim_time:=true') as d,
        node_process(MODULES['localizer'], ros_env, *common, '-p', 'use_sim_time:=true') as lo,
        node_process(MODULES['planner'], ros_env, *common, '-p', 'use_sim_time:=true') as pl,
        probe_node(ros_env, 'param_probe') as (probe, _spin),
    ):  # fmt: skip
        procs = {'base_sim': b, 'stereo_camera_sim': c, 'segment_detector': d,
                 'localizer': lo, 'planner': pl}  # fmt: skip

        def logs() -> str:
            return '\n'.join(f'{n}: {"running" if p.poll() is None else p.returncode}'
                             for n, p in procs.items())  # fmt: skip

        def call(future_fn: Any, *args: Any) -> Any:
            what = f'{future_fn.__name__}{args!r:.80}'
            return call_service(probe, lambda: future_fn(*args), TIMEOUT, what, logs)

        clients = {n: AsyncParameterClient(probe, n) for n in procs}
        spin_until(
            probe,
            lambda: all(cl.services_are_ready() for cl in clients.values()),
            TIMEOUT * 2,
            'every node parameter service',
            logs,
        )
        refused: dict[str, int] = {}
        problems: list[str] = []
        for node, cases in RUNTIME.items():
            client = clients[node]
            names = sorted({name for name, _, _ in cases})
            before = [_value(v) for v in call(client.get_parameters, names).values]
            refused[node] = 0
            for name, bad, words in cases:
                result = call(client.set_parameters, [Parameter(name, value=bad)]).results[0]
                if result.successful or not result.reason.strip() or words not in result.reason:
                    problems.append(f'{node}.{name} = {bad!r}: {result}')
                else:
                    refused[node] += 1
            after = [_value(v) for v in call(client.get_parameters, names).values]
            if after != before:
                was, now = (dict(zip(names, v, strict=True)) for v in (before, after))
                problems.append(f'{node}: values changed {was} -> {now}')
            if node in GOOD:
                name, good = GOOD[node]
                result = call(client.set_parameters, [Parameter(name, value=good)]).results[0]
                got = _value(call(client.get_parameters, [name]).values[0])
                if not result.successful or got != good:
                    problems.append(f'{node}.{name} = {good!r} not accepted: {result}, {got!r}')
        for node, proc in procs.items():
            if proc.poll() is not None:
                problems.append(f'{node} exited with {proc.returncode}')
        print(f'\nparameters: run-time refusals per node {refused} '
              f'({sum(refused.values())} in all)')  # fmt: skip
        assert not problems, '\n'.join(problems)
        assert sum(refused.values()) == sum(len(c) for c in RUNTIME.values())


@pytest.mark.parametrize('value', [math.nan, math.inf, [1.0, math.nan]])
def test_non_finite_values_are_refused_by_the_common_check(value: Any) -> None:
    """node_common's check refuses non-finite numbers even without a declared range."""
    from viewplan_ros.ros.node_common import _non_finite

    assert _non_finite(value)
    assert not _non_finite(1.0) and not _non_finite([1.0, 2.0]) and not _non_finite('nan')
