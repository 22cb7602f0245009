"""base_sim and stereo_camera_sim as real processes over DDS, checked from a test-side node."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState

from sim_nodes.base_sim_node import TRIGGER_QOS
from sim_nodes.render import StereoRenderer
from sim_nodes.ros_messages import from_time, quaternion_yaw, to_time
from viewplan_ros.core.scenario import load_scenario, paper_settings
from viewplan_ros.ros.node_common import IMAGE_QOS, RELIABLE_QOS, TELEMETRY_QOS

from ros_harness import private_context as harness_context
from ros_harness import probe_node, spin_for, spin_until

SCENARIO: dict[str, Any] = {
    'name': 'sim_nodes_test',
    **paper_settings(),
    'start': {'x': 0.0, 'y': 0.0, 'theta_deg': 0},
    'goal': {'x': 8.0, 'y': 0.0},
    'obstacles': [
        [[-1.0, 0.6], [9.0, 0.6], [9.0, 0.9], [-1.0, 0.9]],
        [[-1.0, -0.9], [9.0, -0.9], [9.0, -0.6], [-1.0, -0.6]],
    ],
    'landmarks': [
        {'id': 1, 'x': 2.0, 'y': 0.6, 'z_min': 0.2, 'z_max': 1.8},
        {'id': 2, 'x': 3.0, 'y': -0.6, 'z_min': 0.2, 'z_max': 1.8},
    ],
}
NAMES = ['travel', 'steering', 'pan']
TIMEOUT = 20.0  # s real, for anything that needs process start-up and discovery


@pytest.fixture
def scenario_file(tmp_path: Path) -> Path:
    """The test scenario as a file."""
    path = tmp_path / 'sim_nodes_test.yaml'
    path.write_text(yaml.safe_dump(SCENARIO), encoding='utf-8')
    return path


@pytest.fixture
def test_node(ros_env: dict[str, str]) -> Iterator[Node]:
    """A test-side node on the child's isolated domain, in a private rclpy context."""
    with probe_node(ros_env, 'sim_nodes_test') as (node, _spin_until):
        yield node


class Children:
    """Child node processes, always killed at the end."""

    def __init__(self, env: dict[str, str], logdir: Path) -> None:
        self.env = env
        self.logdir = logdir
        self.procs: list[tuple[str, subprocess.Popen[bytes], Path]] = []

    def start(self, module: str, *ros_args: str) -> subprocess.Popen[bytes]:
        log = self.logdir / f'{module.rsplit(".", 1)[-1]}_{len(self.procs)}.log'
        with log.open('wb') as out:
            proc = subprocess.Popen(
                [sys.executable, '-m', module, '--ros-args', *ros_args],
                env=self.env,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        self.procs.append((module, proc, log))
        return proc

    def logs(self) -> str:
        return '\n'.join(f'--- {m}\n{p.read_text(errors="replace")}' for m, _, p in self.procs)

    def stop(self) -> None:
        for _, proc, _ in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for _, proc, _ in self.procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)


@pytest.fixture
def children(ros_env: dict[str, str], tmp_path: Path) -> Iterator[Children]:
    """Start node processes; they are killed in the finally of the fixture."""
    kids = Children(ros_env, tmp_path)
    try:
        yield kids
    finally:
        kids.stop()


class Recorder:
    """Keeps every message of a topic with its wall arrival time."""

    def __init__(self, node: Node, kind: type, topic: str, qos: Any) -> None:
        self.msgs: list[Any] = []
        self.wall: list[float] = []
        node.create_subscription(kind, topic, self._cb, qos)

    def _cb(self, msg: Any) -> None:
        self.msgs.append(msg)
        self.wall.append(time.monotonic())


def diag_values(msg: DiagnosticArray) -> dict[str, str]:
    """The key/value pairs of the first status."""
    return {kv.key: kv.value for kv in msg.status[0].values}


def command(s: float, steering: float, pan: float, stamp: float) -> JointState:
    """A command message."""
    msg = JointState(name=list(NAMES), position=[s, steering, pan], velocity=[s / 3, 0.0, pan / 3])
    msg.header.stamp = to_time(stamp)
    return msg


def test_base_and_camera_over_dds(
    test_node: Node, children: Children, scenario_file: Path
) -> None:
    """Namespaced base and camera: the start-up pair, one commanded cycle, waiting, a command
    beyond the limits ignored (the base stays put, then executes the next good one), and
    simulated time at the rate factor."""
    ns = '/robot1'
    rate = 10.0
    common = ['-r', f'__ns:={ns}', '-p', f'scenario:={scenario_file}']
    children.start('sim_nodes.stereo_camera_sim_node', *common, '-p', 'seed:=3')
    n = test_node
    trig = Recorder(n, PoseStamped, f'{ns}/camera_trigger', TRIGGER_QOS)
    left = Recorder(n, Image, f'{ns}/stereo/left/image_raw', IMAGE_QOS)
    right = Recorder(n, Image, f'{ns}/stereo/right/image_raw', IMAGE_QOS)
    linfo = Recorder(n, CameraInfo, f'{ns}/stereo/left/camera_info', IMAGE_QOS)
    rinfo = Recorder(n, CameraInfo, f'{ns}/stereo/right/camera_info', IMAGE_QOS)
    truth = Recorder(n, PoseStamped, f'{ns}/ground_truth', TELEMETRY_QOS)
    odom = Recorder(n, Odometry, f'{ns}/odom', TELEMETRY_QOS)
    joints = Recorder(n, JointState, f'{ns}/joint_states', TELEMETRY_QOS)
    diags = Recorder(n, DiagnosticArray, f'{ns}/diagnostics', TELEMETRY_QOS)
    clock = Recorder(n, Clock, '/clock', TELEMETRY_QOS)
    cmd_pub = n.create_publisher(JointState, f'{ns}/command', RELIABLE_QOS)
    # images are volatile: let the camera discover this node before the base triggers
    spin_until(
        n,
        lambda: all(
            n.count_publishers(f'{ns}/stereo/{side}/{topic}') == 1
            for side in ('left', 'right')
            for topic in ('image_raw', 'camera_info')
        ),
        TIMEOUT,
        'the camera',
        children.logs,
    )
    spin_for(n, 0.5)
    children.start(
        'sim_nodes.base_sim_node',
        *common,
        '-p',
        f'rate_factor:={rate}',
        '-p',
        'trigger_delay:=0.5',
        '-p',
        'seed:=4',
    )

    # --- the start-up viewpoint: one pair, stamped with the trigger
    spin_until(
        n,
        lambda: all(len(r.msgs) >= 1 for r in (left, right, linfo, rinfo)),
        TIMEOUT,
        'pair',
        children.logs,
    )
    t0 = from_time(trig.msgs[0].header.stamp)
    for rec in (left, right, linfo, rinfo):
        assert from_time(rec.msgs[0].header.stamp) == t0
    img = left.msgs[0]
    assert (img.width, img.height, img.encoding, img.step) == (640, 480, 'mono8', 640)
    assert rinfo.msgs[0].p[3] == pytest.approx(-400 * 0.3)
    assert linfo.msgs[0].p[3] == 0.0 and linfo.msgs[0].k[2] == 320.0

    sc = load_scenario(scenario_file)
    p = trig.msgs[0].pose
    state = np.array([p.position.x, p.position.y, quaternion_yaw(p.orientation), 0.0])
    np.testing.assert_allclose(state[:3], [0.0, 0.0, 0.0], atol=1e-12)
    clean_l, clean_r = StereoRenderer(sc).render(state)
    got_l = np.frombuffer(bytes(left.msgs[0].data), np.uint8).reshape(480, 640)
    got_r = np.frombuffer(bytes(right.msgs[0].data), np.uint8).reshape(480, 640)
    for got, clean in ((got_l, clean_l), (got_r, clean_r)):
        residual = got.astype(float) - clean
        assert abs(residual.mean()) < 0.05 and 0.9 < residual.std() < 1.2  # sigma_pixel = 1

    # --- one commanded cycle
    cmd_pub.publish(command(0.5, 0.0, 0.0, t0))
    spin_until(
        n,
        lambda: len(left.msgs) >= 2 and len(right.msgs) >= 2,
        TIMEOUT,
        'second pair',
        children.logs,
    )
    assert len(trig.msgs) == 2
    t1 = from_time(trig.msgs[1].header.stamp)
    assert t1 - t0 >= sc.robot.cycle_time - 1e-6
    assert from_time(left.msgs[1].header.stamp) == t1
    x1 = trig.msgs[1].pose.position
    assert x1.x == pytest.approx(0.5, abs=3 * 0.1 * math.sqrt(0.5) + 1e-6)  # 3 sigma of Eq. (4)
    spin_for(n, 0.3)
    o = odom.msgs[-1]
    assert o.header.frame_id == 'odom' and o.child_frame_id == 'base_link'
    assert o.pose.pose.position.x == pytest.approx(0.5, abs=1e-9)  # dead reckoning: commanded
    assert o.pose.covariance[0] == pytest.approx(0.1**2 * 0.5 / 1.0)  # Eq. (4), sigma_s^2 s/s_max
    assert list(joints.msgs[-1].name) == ['steering', 'pan']

    # --- no next command: the base waits at the viewpoint (never extrapolates)
    k = len(truth.msgs)
    spin_for(n, 0.6)
    poses = {(m.pose.position.x, m.pose.position.y) for m in truth.msgs[k:]}
    assert len(truth.msgs) - k >= 10 and poses == {(x1.x, x1.y)}

    # --- a command beyond the limits: counted as malformed and ignored (the base stays put, no
    # latched fault), and the next good command is executed
    cmd_pub.publish(command(2.0, 0.0, 0.0, t1))  # s > s_max
    spin_until(
        n,
        lambda: any(diag_values(m).get('malformed') == '1' for m in diags.msgs),
        TIMEOUT,
        'malformed-command diagnostics',
        children.logs,
    )
    d = diag_values(next(m for m in diags.msgs if diag_values(m).get('malformed') == '1'))
    assert d['mode'] == 'waiting' and d['refused'] == '0' and 's_max' in d['last_malformed']
    k = len(truth.msgs)
    spin_for(n, 0.6)
    assert {(m.pose.position.x, m.pose.position.y) for m in truth.msgs[k:]} == {(x1.x, x1.y)}
    cmd_pub.publish(command(0.3, 0.0, 0.0, t1))
    spin_until(n, lambda: len(trig.msgs) >= 3, TIMEOUT, 'third viewpoint', children.logs)

    # --- simulated time advanced at the rate factor
    sim = np.array([from_time(m.clock) for m in clock.msgs])
    wall = np.array(clock.wall)
    keep = wall > wall[0] + 0.5  # skip discovery
    slope = np.polyfit(wall[keep], sim[keep], 1)[0]
    assert slope == pytest.approx(rate, rel=0.15), slope  # ticks drop only under load


def test_collision_over_dds(test_node: Node, children: Children, scenario_file: Path) -> None:
    """Steering into a wall: diagnostics report the collision with time and place; the base
    stops there."""
    children.start(
        'sim_nodes.base_sim_node',
        '-p',
        f'scenario:={scenario_file}',
        '-p',
        'rate_factor:=20.0',
        '-p',
        'trigger_delay:=0.2',
    )
    n = test_node
    trig = Recorder(n, PoseStamped, 'camera_trigger', TRIGGER_QOS)
    truth = Recorder(n, PoseStamped, 'ground_truth', TELEMETRY_QOS)
    diags = Recorder(n, DiagnosticArray, 'diagnostics', TELEMETRY_QOS)
    cmd_pub = n.create_publisher(JointState, 'command', RELIABLE_QOS)
    spin_until(n, lambda: len(trig.msgs) >= 1, TIMEOUT, 'start-up trigger', children.logs)
    t0 = from_time(trig.msgs[0].header.stamp)
    cmd_pub.publish(command(1.0, math.radians(30), 0.0, t0))
    spin_until(
        n,
        lambda: any(diag_values(m).get('collisions') == '1' for m in diags.msgs),
        TIMEOUT,
        'collision diagnostics',
        children.logs,
    )
    d = diag_values(next(m for m in diags.msgs if diag_values(m).get('collisions') == '1'))
    fields = dict(item.split('=') for item in d['collision'].split())
    assert float(fields['t']) > t0
    assert float(fields['y']) == pytest.approx(0.35, abs=1e-4)  # the region's boundary
    assert d['mode'] == 'stopped'
    k = len(truth.msgs)
    spin_for(n, 0.5)
    stopped = truth.msgs[k:]
    assert len(stopped) > 5
    assert len({(m.pose.position.x, m.pose.position.y) for m in stopped}) == 1
    assert stopped[0].pose.position.x == pytest.approx(float(fields['x']), abs=1e-3)
    assert stopped[0].pose.position.y == pytest.approx(0.35, abs=1e-3)


@pytest.mark.parametrize('module', ['sim_nodes.base_sim_node', 'sim_nodes.stereo_camera_sim_node'])
def test_bad_scenario_exits_with_one_clear_error(
    module: str, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """A broken scenario file: one message naming file and key, non-zero exit, no traceback."""
    bad = copy.deepcopy(SCENARIO)
    bad['robot']['wheelbase'] = -1.0
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(bad), encoding='utf-8')
    res = subprocess.run(
        [sys.executable, '-m', module, '--ros-args', '-p', f'scenario:={path}'],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert res.returncode != 0
    assert 'robot.wheelbase' in res.stderr and str(path) in res.stderr
    assert 'Traceback' not in res.stderr


def test_out_of_range_parameter_is_refused(ros_env: dict[str, str], scenario_file: Path) -> None:
    """A parameter outside its declared range stops the node with a reason."""
    res = subprocess.run(
        [
            sys.executable,
            '-m',
            'sim_nodes.base_sim_node',
            '--ros-args',
            '-p',
            f'scenario:={scenario_file}',
            '-p',
            'rate_factor:=0.0',
        ],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert res.returncode != 0 and 'rate_factor' in res.stderr


@pytest.fixture
def private_context(ros_env: dict[str, str]) -> Iterator[Any]:
    """A private rclpy context on an isolated domain, for nodes constructed in this process."""
    with harness_context(ros_env) as ctx:
        yield ctx


def test_each_tick_advances_rate_factor_over_publish_rate(
    private_context: Any, scenario_file: Path
) -> None:
    """Simulated time per tick is rate_factor / publish_rate, also after a run-time change."""
    from rclpy.parameter import Parameter

    from sim_nodes.base_sim_node import BaseSimNode

    node = BaseSimNode(
        context=private_context,
        parameter_overrides=[
            Parameter('scenario', value=str(scenario_file)),
            Parameter('rate_factor', value=8.0),
            Parameter('publish_rate', value=50.0),
            Parameter('start_time', value=100.0),
        ],
    )
    try:
        node._timer.cancel()  # tick by hand
        for _ in range(50):
            node._tick()
        assert node.core.time == pytest.approx(100.0 + 8.0, abs=1e-9)  # 1 real s at 8x
        result = node.set_parameters([Parameter('rate_factor', value=2.0)])
        assert result[0].successful
        for _ in range(25):
            node._tick()
        assert node.core.time == pytest.approx(108.0 + 1.0, abs=1e-9)
        refused = node.set_parameters([Parameter('rate_factor', value=5000.0)])  # out of range
        assert not refused[0].successful
        assert node.get_parameter('rate_factor').value == 2.0
    finally:
        node.destroy_node()


def test_base_sim_refuses_sim_time(private_context: Any, scenario_file: Path) -> None:
    """base_sim owns /clock: use_sim_time true is a parameter error, not a silent deadlock."""
    from rclpy.parameter import Parameter

    from sim_nodes.base_sim_node import BaseSimNode
    from viewplan_ros.core.errors import ParameterError

    with pytest.raises(ParameterError, match='use_sim_time'):
        BaseSimNode(
            context=private_context,
            parameter_overrides=[
                Parameter('scenario', value=str(scenario_file)),
                Parameter('use_sim_time', value=True),
            ],
        )


def test_start_up_viewpoint_awaits_the_planner(private_context: Any, scenario_file: Path) -> None:
    """With await_planner the start-up trigger waits for a command publisher and a trigger
    subscriber, then trigger_delay; without, it fires after trigger_delay alone."""
    from rclpy.parameter import Parameter

    from sim_nodes.base_sim_node import BaseSimNode

    def make(await_planner: bool) -> BaseSimNode:
        node = BaseSimNode(
            context=private_context,
            parameter_overrides=[
                Parameter('scenario', value=str(scenario_file)),
                Parameter('trigger_delay', value=0.1),
                Parameter('publish_rate', value=100.0),
                Parameter('await_planner', value=await_planner),
            ],
        )
        node._timer.cancel()  # tick by hand
        return node

    eager = make(False)
    try:
        for _ in range(10):
            eager._tick()
        assert eager.core.started and eager.core.time == pytest.approx(10 * 0.2)
    finally:
        eager.destroy_node()

    node = make(True)
    peer = rclpy.create_node('fake_planner', context=private_context)
    try:
        for _ in range(50):
            node._tick()
        assert not node.core.started  # nobody is listening or commanding yet
        peer.create_publisher(JointState, 'command', RELIABLE_QOS)
        peer.create_subscription(PoseStamped, 'camera_trigger', lambda _m: None, TRIGGER_QOS)
        end = time.monotonic() + TIMEOUT
        while node._ready_tick is None and time.monotonic() < end:
            node._tick()
            time.sleep(0.005)
        assert node._ready_tick is not None, 'never saw the peer'
        ready = node._ready_tick
        while not node.core.started and time.monotonic() < end:
            node._tick()
        assert node._ticks - ready == 10  # trigger_delay 0.1 s at 100 Hz
    finally:
        peer.destroy_node()
        node.destroy_node()


def _detections(node: Any, stamp: float) -> None:
    """An empty detections message stamped ``stamp``, handed to base_sim's callback."""
    from sensor_msgs.msg import PointCloud2

    msg = PointCloud2()
    msg.header.stamp = to_time(stamp)
    node._on_detections(msg)


def test_skip_ahead_holds_time_until_the_viewpoints_detections(
    private_context: Any, scenario_file: Path
) -> None:
    """skip_ahead: from a viewpoint's trigger (not the start-up one) simulated time stands still
    until detections stamped with its capture come, then the cycle is skipped once the next
    command is pending; without detections time runs on after hold_timeout (counted). The
    joint_states at the capture instant comes before the trigger."""
    from rclpy.parameter import Parameter

    from sim_nodes.base_sim_node import BaseSimNode

    node = BaseSimNode(
        context=private_context,
        parameter_overrides=[
            Parameter('scenario', value=str(scenario_file)),
            Parameter('skip_ahead', value=True),
            Parameter('await_planner', value=False),
            Parameter('trigger_delay', value=0.0),
            Parameter('hold_timeout', value=0.3),
        ],
    )
    sent: list[tuple[str, float]] = []
    node.trigger_pub.publish = lambda m: sent.append(('trigger', from_time(m.header.stamp)))
    node.joint_pub.publish = lambda m: sent.append(('joints', from_time(m.header.stamp)))

    try:
        node._timer.cancel()  # tick by hand
        node._tick()
        assert node.core.started
        t0 = node._left_from
        for _ in range(5):
            node._tick()
        assert node.core.time > t0  # the start-up viewpoint is not held
        # leaves viewpoint 0 at once (the base waited there)
        node._on_command(command(0.2, 0.0, 0.0, t0))
        _detections(node, t0)
        # pending for viewpoint 1: skip to it
        node._on_command(command(0.2, 0.0, 0.0, t0 + node.core.cycle_time))
        t1 = node._left_from
        assert node._skips == 1 and t1 > t0 and node.core.time == pytest.approx(t1)
        assert sent.index(('joints', t1)) < sent.index(('trigger', t1))
        for _ in range(10):
            node._tick()
        assert node.core.time == t1  # held: viewpoint 1's detections have not come
        _detections(node, t1)
        node._tick()
        assert node.core.time > t1
        # skip to viewpoint 2, held again
        node._on_command(command(0.2, 0.0, 0.0, t1 + node.core.cycle_time))
        t2 = node._left_from
        assert node._skips == 2 and t2 > t1
        end = time.monotonic() + 0.2  # within hold_timeout 0.3 s of the trigger
        while time.monotonic() < end:
            node._tick()
            assert node.core.time == t2
        time.sleep(0.15)
        node._tick()
        node._tick()
        assert node.core.time > t2 and node._hold_timeouts == 1
    finally:
        node.destroy_node()


def test_lockstep_holds_time_from_lockstep_after_until_the_detections(
    private_context: Any, scenario_file: Path
) -> None:
    """lockstep (the timed mode's default): simulated time runs at rate_factor after a
    viewpoint's trigger, stands still from lockstep_after until detections stamped with its
    capture come, and runs on after hold_timeout without them (counted); nothing is held while
    no node publishes detections, nor at the start-up viewpoint."""
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2

    from sim_nodes.base_sim_node import BaseSimNode

    node = BaseSimNode(
        context=private_context,
        parameter_overrides=[
            Parameter('scenario', value=str(scenario_file)),
            Parameter('await_planner', value=False),
            Parameter('trigger_delay', value=0.0),
            Parameter('lockstep_after', value=1.0),
            Parameter('hold_timeout', value=0.3),
        ],
    )
    step = 20.0 / 100.0  # rate_factor / publish_rate [s simulated per tick]

    def arrive(after: float) -> float:
        """Tick until the base has triggered a viewpoint after ``after``; its capture time."""
        for _ in range(200):
            node._tick()
            if node._left_from is not None and node._left_from > after:
                return node._left_from
        raise AssertionError('no viewpoint')

    peer = rclpy.create_node('fake_detector', context=private_context)
    try:
        node._timer.cancel()  # tick by hand
        node._tick()
        t0 = node._left_from
        assert node.core.started and t0 is not None
        for _ in range(10):
            node._tick()
        assert node.core.time == pytest.approx(t0 + 10 * step)  # the start-up one: not held
        # no detections publisher: a viewpoint without its detections is not waited for
        node._on_command(command(0.2, 0.0, 0.0, t0))
        t1 = arrive(t0)
        for _ in range(10):
            node._tick()
        assert node.core.time > t1 + 1.0 and node._lockstep_holds == 0
        _detections(node, t1)  # (else viewpoint 1 would be held once a detector is there)
        # a detector on the graph: time stands still from t2 + lockstep_after
        peer.create_publisher(PointCloud2, 'detections', RELIABLE_QOS)
        end = time.monotonic() + TIMEOUT
        while node.count_publishers('detections') == 0 and time.monotonic() < end:
            time.sleep(0.01)
        node._on_command(command(0.2, 0.0, 0.0, t1))
        t2 = arrive(t1)
        for _ in range(5):  # 1.0 s simulated at 0.2 s a tick
            node._tick()
        held = node.core.time
        assert t2 + 1.0 - 1e-6 <= held < t2 + 1.0 + step + 1e-6
        for _ in range(10):
            node._tick()
        assert node.core.time == held and node._lockstep_holds == 1
        _detections(node, t2)
        node._tick()
        assert node.core.time == pytest.approx(held + step)
        # no detections come: held for hold_timeout real seconds, then time runs on (counted)
        node._on_command(command(0.2, 0.0, 0.0, t2))
        t3 = arrive(t2)
        for _ in range(6):
            node._tick()
        held = node.core.time
        assert node._lockstep_holds == 2 and node._hold_timeouts == 0
        time.sleep(0.35)
        node._tick()
        node._tick()
        assert node.core.time > held and node._hold_timeouts == 1
        assert held >= t3 + 1.0 - 1e-6
    finally:
        peer.destroy_node()
        node.destroy_node()
