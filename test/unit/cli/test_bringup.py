"""viewplan-bringup: validation before anything starts (no DDS), and supervision over DDS."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from sensor_msgs.msg import Image

from viewplan_ros.cli import bringup
from viewplan_ros.cli.bringup import (
    NODES,
    NodeSpec,
    build_parser,
    missing_modules,
    node_command,
    parse_rate,
    ros_environment,
    validate_params_file,
)
from viewplan_ros.ros.node_common import IMAGE_QOS

from ros_harness import probe_node

TIMEOUT = 60.0


@pytest.fixture
def no_children(monkeypatch: pytest.MonkeyPatch) -> list[object]:
    """Fail the test if bringup tries to start any process."""
    started: list[object] = []

    def refuse(*args: object, **kwargs: object) -> None:
        started.append(args)
        raise AssertionError(f'a child was started: {args}')

    monkeypatch.setattr(subprocess, 'Popen', refuse)
    return started


def _one_error_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1, err
    assert lines[0].startswith('error: '), err
    return lines[0]


# --- validation, in-process (nothing may start) ------------------------------------------------


def test_bad_scenario_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_children: list[object]
) -> None:
    """A scenario with an unknown key: exit 2, one line naming file and key, no child."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('name: x\nbogus: 1\n')
    assert bringup.main(['--scenario', str(bad)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(bad) in line and 'bogus' in line
    assert no_children == []


def test_unusable_domain_id_exits_2_before_anything_starts(
    repo: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    no_children: list[object],
) -> None:
    """ROS_DOMAIN_ID=240: exit 2 with one line naming it, no child (Fast DDS has no ports for
    it, and every node would end at its first participant, saying nothing)."""
    monkeypatch.setenv('ROS_DOMAIN_ID', '240')
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    assert bringup.main(['--scenario', str(scenario)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert 'ROS_DOMAIN_ID=240' in line and '232' in line
    assert no_children == []


def test_missing_scenario_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_children: list[object]
) -> None:
    """A scenario path that does not exist: exit 2, one line."""
    assert bringup.main(['--scenario', str(tmp_path / 'nope.yaml')]) == 2
    assert 'cannot read' in _one_error_line(capsys.readouterr().err)


@pytest.mark.parametrize(
    ('text', 'needle'),
    [
        ('- just a list\n', 'expected a mapping'),
        ('plannr:\n  ros__parameters: {}\n', 'plannr: unknown node name'),
        ('planner:\n  params: {}\n', 'expected exactly one key, ros__parameters'),
        ('planner:\n  ros__parameters: [1, 2]\n', 'expected a mapping, got list'),
        ('base_sim:\n  ros__parameters:\n    rate_factr: 20.0\n', 'declares no such parameter'),
        ('base_sim:\n  ros__parameters:\n    rate_factor: 20\n', 'floating-point'),
        ('base_sim:\n  ros__parameters:\n    rate_factor: 5000.0\n', 'outside [0.01, 1000]'),
        ('base_sim:\n  ros__parameters:\n    seed: 1.5\n', 'expected an integer'),
        ('localizer:\n  ros__parameters:\n    use_sim_time: 1\n', 'expected a boolean'),
        ('planner: [unclosed\n', 'not valid YAML'),
    ],
)
def test_bad_params_file_is_refused(
    tmp_path: Path,
    repo: Path,
    capsys: pytest.CaptureFixture[str],
    no_children: list[object],
    text: str,
    needle: str,
) -> None:
    """Each defect of a parameter file: exit 2, one line that names it, nothing started."""
    params = tmp_path / 'params.yaml'
    params.write_text(text)
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    assert bringup.main(['--scenario', str(scenario), '--params', str(params)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert needle in line, line
    assert str(params) in line


def test_repository_params_file_is_valid(repo: Path) -> None:
    """config/viewplan.yaml passes the same validation (every section is a known node)."""
    sections = validate_params_file(repo / 'config' / 'viewplan.yaml')
    # keys are `/**/NODE`, so the file applies under any namespace (-r __ns:=/robot1)
    assert {k.removeprefix('/**/') for k in sections} <= {
        *bringup.NODE_NAMES,
        'recorder',
        'fault_relay',
    }
    assert all(k.startswith('/**/') for k in sections)
    assert sections['/**/base_sim']['use_sim_time'] is False


def test_missing_node_module_is_refused_by_name(
    repo: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    no_children: list[object],
) -> None:
    """A node whose module does not exist: refused, naming it; nothing started (never faked)."""
    ghost = NodeSpec('planner', 'viewplan_ros.no_such_planner_node')
    monkeypatch.setattr(bringup, 'NODES', (*NODES[:-1], ghost))
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    assert bringup.main(['--scenario', str(scenario)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert 'planner (viewplan_ros.no_such_planner_node)' in line
    assert missing_modules([ghost, NodeSpec('x', 'nope.deeper.module')]) == [
        ghost,
        NodeSpec('x', 'nope.deeper.module'),
    ]
    assert missing_modules(NODES[:2]) == []


def test_environment_and_command_lines() -> None:
    """Domain from the environment when set, else 1..100 from the pid; discovery flag; the
    node command carries the parameter file, scenario, sim time, seed and a float rate."""
    env = ros_environment({'ROS_DOMAIN_ID': '42'}, None)
    assert env['ROS_DOMAIN_ID'] == '42' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    env = ros_environment({}, 'subnet', pid=12345)
    assert env['ROS_DOMAIN_ID'] == str(1 + 12345 % 100)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    env = ros_environment({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}, None)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    base = node_command(NODES[0], '/s.yaml', '/p.yaml', seed=7, rate=20, namespace='/r1')
    assert base[1:3] == ['-m', 'sim_nodes.base_sim_node']
    joined = ' '.join(base)
    assert '--params-file /p.yaml' in joined and 'scenario:=/s.yaml' in joined
    assert 'use_sim_time:=false' in joined and 'seed:=7' in joined
    assert 'rate_factor:=20.0' in joined and '__ns:=/r1' in joined
    cam = ' '.join(node_command(NODES[1], '/s.yaml', None, seed=7, rate=20))
    assert 'use_sim_time:=true' in cam and 'seed' not in cam and 'params-file' not in cam


def test_rate_max() -> None:
    """--rate max: base_sim gets skip_ahead (and keeps its rate_factor); numbers stay numbers;
    anything else, zero or negative is refused by the parser (exit 2)."""
    base = node_command(NODES[0], '/s.yaml', None, rate=parse_rate('max'))
    assert 'skip_ahead:=true' in base and not any('rate_factor' in a for a in base)
    assert parse_rate('MAX') == 'max' and parse_rate('12.5') == 12.5
    for bad in ('0', '-1', 'nan', 'inf', 'fast'):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_rate(bad)
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(['--scenario', 's.yaml', '--rate', 'fast'])
    assert exc.value.code == 2


# --- supervision over DDS ----------------------------------------------------------------------


def _bringup(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, '-m', 'viewplan_ros.cli.bringup', *args],
        env=env,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_line(proc: subprocess.Popen[str], pattern: str, timeout: float) -> tuple[str, str]:
    """Read stderr until a line matches; returns (match line, everything read)."""
    assert proc.stderr is not None
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        seen.append(line)
        if re.search(pattern, line):
            return line, ''.join(seen)
    raise AssertionError(f'no line matching {pattern!r} in:\n{"".join(seen)}')


def _finish(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err


def _kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _no_planner_params(repo: Path, tmp_path: Path) -> Path:
    """The repository's parameter file with base_sim not waiting for a planner to start."""
    params = yaml.safe_load((repo / 'config' / 'viewplan.yaml').read_text())
    params['/**/base_sim']['ros__parameters']['await_planner'] = False
    out = tmp_path / 'params.yaml'
    out.write_text(yaml.safe_dump(params))
    return out


def _bag_counts(bag: Path) -> dict[str, int]:
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return {
        t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']
    }


def test_sigterm_stops_children_closes_bag_and_prints_summary(
    tmp_path: Path, repo: Path, ros_env: dict[str, str]
) -> None:
    """SIGTERM after the first viewpoint: exit 1, every child stopped, the bag closed with
    metadata, the summary so far printed and written (its viewpoints = the bag's triggers)."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    bag, summary = tmp_path / 'bag', tmp_path / 'summary.json'
    args = ['--scenario', str(scenario), '--only', 'base_sim', 'stereo_camera_sim']
    args += ['--params', str(_no_planner_params(repo, tmp_path))]
    args += ['--record', str(bag), '--summary', str(summary), '--log-dir', str(tmp_path / 'logs')]
    proc = _bringup(args, ros_env, tmp_path)
    try:
        _line, head = _wait_line(proc, r'viewpoints +1 ', TIMEOUT)
        pids = [int(p) for p in re.findall(r'started \S+ \(pid (\d+)\)', head)]
        assert len(pids) == 3  # recorder, camera, base
        # the camera renders its pair once it has discovered base_sim, which under load can
        # take seconds: wait for the pair itself (transient local, so a late probe gets it)
        with probe_node(ros_env) as (node, spin_until):
            images: list[Image] = []
            node.create_subscription(Image, 'stereo/right/image_raw', images.append, IMAGE_QOS)
            assert spin_until(lambda: images, TIMEOUT), 'the camera rendered no pair'
        time.sleep(1.0)  # and the recorder, subscribed since before, has written it
        proc.send_signal(signal.SIGTERM)
        code, out, err = _finish(proc)
    finally:
        _kill(proc)
    assert code == 1, err
    assert 'ended: interrupted: SIGTERM' in err
    for pid in pids:  # every child was stopped and reaped
        assert not Path(f'/proc/{pid}').exists(), pid
    printed = json.loads(out)
    written = json.loads(summary.read_text())
    assert printed == written
    assert written['runs'] == 1 and written['reached_goal'] == 0
    counts = _bag_counts(bag)
    assert counts['/camera_trigger'] == written['viewpoints'] >= 1
    assert counts['/stereo/left/image_raw'] == counts['/stereo/right/image_raw']
    assert counts['/stereo/left/image_raw'] == counts['/camera_trigger']
    assert counts['/clock'] > 0 and counts['/ground_truth'] > 0


def test_child_death_is_reported_by_name(
    tmp_path: Path, repo: Path, ros_env: dict[str, str]
) -> None:
    """Killing base_sim ends the run with its name and exit code; exit status 1."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    args = ['--scenario', str(scenario), '--only', 'base_sim', '--log-dir', str(tmp_path / 'l')]
    proc = _bringup(args, ros_env, tmp_path)
    try:
        line, _ = _wait_line(proc, r'started base_sim \(pid \d+\)', TIMEOUT)
        pid = int(re.search(r'pid (\d+)', line).group(1))  # type: ignore[union-attr]
        time.sleep(1.0)
        os.kill(pid, signal.SIGKILL)
        code, _out, err = _finish(proc)
    finally:
        _kill(proc)
    assert code == 1
    assert f'ended: child_died: base_sim exited with code {-signal.SIGKILL}' in err


def test_respawn_restarts_a_dead_child(
    tmp_path: Path, repo: Path, ros_env: dict[str, str]
) -> None:
    """With --respawn 1 a killed child is restarted once, then the second death ends the run."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    args = ['--scenario', str(scenario), '--only', 'stereo_camera_sim', '--respawn', '1']
    args += ['--log-dir', str(tmp_path / 'l'), '--timeout', '40']
    proc = _bringup(args, ros_env, tmp_path)
    try:
        line, _ = _wait_line(proc, r'started stereo_camera_sim \(pid \d+\)', TIMEOUT)
        os.kill(int(re.search(r'pid (\d+)', line).group(1)), signal.SIGKILL)  # type: ignore[union-attr]
        _wait_line(proc, r'restarting \(1/1\)', TIMEOUT)
        deadline = time.monotonic() + TIMEOUT
        second = None
        while second is None and time.monotonic() < deadline:
            out = subprocess.run(
                ['pgrep', '-f', 'sim_nodes.stereo_camera_sim_node', '-P', str(proc.pid)],
                capture_output=True,
                text=True,
            ).stdout.split()
            second = int(out[0]) if out else None
            time.sleep(0.1)
        assert second is not None, 'no restarted camera process'
        time.sleep(0.5)
        os.kill(second, signal.SIGKILL)
        code, _out, err = _finish(proc)
    finally:
        _kill(proc)
    assert code == 1
    assert 'ended: child_died: stereo_camera_sim exited with code -9' in err


def test_nodes_option_refuses_unknown_names(
    tmp_path: Path, repo: Path, capsys: pytest.CaptureFixture[str], no_children: list[object]
) -> None:
    """--nodes takes known node names, comma-separated; anything else: exit 2, nothing started."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    with pytest.raises(SystemExit) as exc:
        bringup.main(['--scenario', str(scenario), '--nodes', 'base_sim,bogus'])
    assert exc.value.code == 2
    assert 'unknown node bogus' in capsys.readouterr().err
    code = bringup.main(['--scenario', str(scenario), '--nodes', 'base_sim', '--only', 'base_sim'])
    assert code == 2
    assert _one_error_line(capsys.readouterr().err) == (
        'error: --only and --nodes: give one of them'
    )
    assert bringup.build_parser().parse_args(
        ['--scenario', 's', '--nodes', 'base_sim, stereo_camera_sim']
    ).nodes == ['base_sim', 'stereo_camera_sim']


def test_bad_fault_spec_exits_2_before_anything_starts(
    repo: Path, capsys: pytest.CaptureFixture[str], no_children: list[object]
) -> None:
    """--faults is parsed before any process starts: a bad spec is one error line, exit 2."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    code = bringup.main(['--scenario', str(scenario), '--faults', 'drop=0.3,jitter=2'])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("error: --faults: 'jitter': unknown fault")


def test_fault_arguments_remap_the_detector_and_configure_the_relay() -> None:
    """--faults: the detector publishes detections_raw, base_sim's lockstep waits for it (not for
    the relay's output, which drops batches on purpose); the relay gets the spec and the seed."""
    from viewplan_ros.evaluation.faults import parse_spec

    extra = bringup.fault_arguments(parse_spec('drop=0.3,delay=2,nan=0.05'), 7)
    assert extra['segment_detector'] == ['-r', 'detections:=detections_raw']
    assert extra['base_sim'] == ['-r', 'detections:=detections_raw']
    relay = extra['fault_relay']
    assert relay[1::2] == [
        'drop:=0.3',
        'delay:=2',
        'delay_prob:=0.3',
        'dup:=0.0',
        'reorder:=0.0',
        'nan:=0.05',
        'seed:=7',
    ]
    # the relay's section of the shipped parameter file is valid (names, types, ranges)
    shipped = Path(bringup.__file__).parents[2] / 'config' / 'viewplan.yaml'
    assert '/**/fault_relay' in validate_params_file(shipped)


def test_a_run_ends_once_the_last_capture_is_answered() -> None:
    """At the goal bringup stops the nodes only when the monitor has every trigger base_sim
    counted and the last one's detections: stopping earlier lost the goal pair's camera_info
    and detections from the bag."""
    end = bringup.EndState()
    assert end.last_capture_answered()  # nothing triggered yet
    end.sim_viewpoints = 2
    end.captures = [(10.0, 0.0, 0.0, 0.0)]
    end.detections = {10_000_000_000: []}
    assert not end.last_capture_answered()  # base_sim counts a trigger the monitor lacks
    end.captures.append((13.2, 1.0, 0.0, 0.0))
    assert not end.last_capture_answered()  # its detections are still on their way
    end.detections[13_200_000_001] = []  # the detector's stamp: the capture's, to the ns
    assert end.last_capture_answered()


def test_a_run_ends_once_the_localizer_counted_every_batch() -> None:
    """...and when the localizer's last diagnostics count every detections message the monitor
    saw (measured before: the relay's last batch was missing from the localizer's counters)."""
    end = bringup.EndState()
    assert end.localizer_caught_up()  # no localizer reports (a split run, --nodes)
    end.batches_seen = 3
    end.diagnostics['localizer'] = {'batches': 2}
    assert not end.localizer_caught_up()
    end.diagnostics['localizer'] = {'batches': 3}
    assert end.localizer_caught_up()


# --- the run plan and the supervisor's signals ---------------------------------------------------


def _plan(*args: str) -> bringup.RunPlan:
    opts, ros_args = bringup.parse_command_line(list(args))
    return bringup.validate(opts, ros_args)


def test_validate_gives_the_checked_run_plan(repo: Path, tmp_path: Path) -> None:
    """validate: the scenario loaded, paths absolute, the namespace qualified; the command
    lines carry the hand-over files and base_sim's await list (the monitor, the recorder)."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    plan = _plan(
        '--scenario', str(scenario), '--namespace', 'r1', '--record', str(tmp_path / 'bag'),
        '--seed', '3', '--faults', 'drop=0.5', '--fault-seed', '4', '--ros-args', '-p', 'x:=1',
    )  # fmt: skip
    assert plan.scenario.name == 'corridor_8m' and plan.scenario_path == str(scenario.resolve())
    assert plan.namespace == '/r1' and plan.ros_args == ('-p', 'x:=1')
    assert [s.name for s in plan.specs] == [*bringup.NODE_NAMES, 'fault_relay']
    assert plan.awaited[-1] == 'recorder' and 'base_sim' not in plan.awaited
    assert plan.awaited_by_base == [*plan.awaited, 'bringup_monitor']
    commands = dict(plan.node_commands(tmp_path / 'state'))
    for name in bringup.HANDOVER_NODES:
        assert f'state_file:={tmp_path / "state" / f"{name}.json"}' in commands[name]
    assert 'await_subscribers:=[base_sim,localizer]' in commands['planner']
    assert 'detections:=detections_raw' in commands['segment_detector']
    assert 'seed:=3' in commands['base_sim'] and 'seed:=4' in commands['fault_relay']
    assert plan.recorder_command()[3:5] == ['--output', str(tmp_path / 'bag')]
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.timeout = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ('args', 'needle'),
    [
        (['--only', 'base_sim', '--nodes', 'base_sim'], '--only and --nodes: give one of them'),
        (['--faults', 'drop=2'], '--faults: '),
        (['--faults', 'drop=0.1', '--fault-seed', '-1'], '--fault-seed: must lie in'),
        (['--timeout', '0'], '--timeout: must be a positive number, got 0.0'),
        (['--namespace', '1robot'], "--namespace: '1robot' is not a ROS namespace"),
    ],
)
def test_validate_names_what_is_wrong(
    repo: Path, no_children: list[object], args: list[str], needle: str
) -> None:
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    with pytest.raises(bringup.InvalidRun) as exc:
        _plan('--scenario', str(scenario), *args)
    assert needle in str(exc.value)


def test_record_bag_must_be_new(repo: Path, tmp_path: Path, no_children: list[object]) -> None:
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    with pytest.raises(bringup.InvalidRun, match='exists already'):
        _plan('--scenario', str(scenario), '--record', str(tmp_path))


def test_a_signal_handed_over_before_start_ends_the_run_before_any_child(
    repo: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    no_children: list[object],
    ros_env: dict[str, str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """viewplan-bringup's early handler hands its signals to main: a SIGTERM caught during the
    imports or validation ends the run there (exit 1, nothing started), and the handlers in
    place before are put back."""
    for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        monkeypatch.setenv(key, ros_env[key])  # bringup sets them for its monitor: put back
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '')  # and its Fast DDS profile
    before = signal.getsignal(signal.SIGTERM)
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    args = ['--scenario', str(scenario), '--log-dir', str(tmp_path / 'logs')]
    assert bringup.main(args, signals=[signal.SIGTERM]) == 1
    assert 'interrupted (SIGTERM) before any process started' in capsys.readouterr().err
    assert no_children == []
    assert signal.getsignal(signal.SIGTERM) is before
