"""Malformed messages on every subscribed topic of every node, over DDS.

One test per node: the node runs as its own process; a probe publishes the bad messages one at a
time and, after each, waits until the node's ``diagnostics`` count it (so every one is known to
have arrived and been ignored, not lost); then good messages show the node still works. The
robot never moves on bad input (base_sim's ``ground_truth`` stays put). Each test prints how many
malformed inputs it tried; ``MALFORMED`` is the list.
"""

from __future__ import annotations

import math
import signal
import subprocess
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField

from sim_nodes import ros_messages as rm
from sim_nodes.render import StereoRenderer
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.ros import convert as ros_convert
from viewplan_ros.ros import detections as ros_detections
from viewplan_ros.ros.node_common import IMAGE_QOS, LATCHED_QOS, RELIABLE_QOS, TELEMETRY_QOS

from ros_harness import REPO, node_process, probe_node, spin_for, spin_until

SCENARIO_PATH = REPO / 'config' / 'scenarios' / 'corridor_8m.yaml'
SCENARIO = load_scenario(SCENARIO_PATH)
T = SCENARIO.robot.cycle_time
TIMEOUT = 30.0  # s real: start-up and discovery on a loaded machine
# A reliable, transient-local writer deep enough that no sample is overwritten before delivery.
DEEP_LATCHED = QoSProfile(
    depth=20,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    history=HistoryPolicy.KEEP_LAST,
)


class Diagnostics:
    """The newest key/value pairs a node published on ``diagnostics``."""

    def __init__(self, node: Node, name: str) -> None:
        self.name = name
        self.values: dict[str, str] = {}
        node.create_subscription(DiagnosticArray, 'diagnostics', self._cb, TELEMETRY_QOS)

    def _cb(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.rsplit('/', 1)[-1] == self.name:
                self.values = {kv.key: kv.value for kv in status.values}

    def count(self, *keys: str) -> int:
        return sum(int(float(self.values.get(k, '0') or 0)) for k in keys)


def feed(
    probe: Node,
    diag: Diagnostics,
    keys: tuple[str, ...],
    cases: list[tuple[str, Callable[[], None]]],
    logs: Callable[[], str],
) -> None:
    """Send each case and wait until the counters ``keys`` have grown by one."""
    for what, send in cases:
        before = diag.count(*keys)
        send()
        spin_until(
            probe,
            lambda b=before: diag.count(*keys) > b,
            TIMEOUT,
            f'{diag.name} to count {what} in {keys} (now {diag.values})',
            logs,
        )


def describe_all(procs: dict[str, Any]) -> Callable[[], str]:
    """For a failure message: stop the nodes (the test has failed) and show their output."""

    def text() -> str:
        out = []
        for name, p in procs.items():
            state = 'was running' if p.poll() is None else f'exited {p.returncode}'
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            out.append(f'--- {name} ({state}):\n{p.stdout.read() if p.stdout else ""}')
        return '\n'.join(out)

    return text


def command(stamp: float, names: list[str], position: list[float], **kw: Any) -> JointState:
    msg = JointState(name=names, position=position, **kw)
    msg.header.stamp = ros_convert.to_time(stamp)
    return msg


GOOD_NAMES = ['travel', 'steering', 'pan']


def bad_commands(t: float) -> list[tuple[str, JointState]]:
    """Commands no node may act on (stamped ``t``, a viewpoint's capture)."""
    n = GOOD_NAMES
    return [
        ('missing pan', command(t, ['travel', 'steering'], [0.5, 0.0])),
        ('no joints', command(t, [], [])),
        ('repeated joint', command(t, ['travel', 'travel', 'pan'], [0.5, 0.5, 0.0])),
        ('unknown joint', command(t, ['travel', 'steering', 'tilt'], [0.5, 0.0, 0.0])),
        ('fewer positions', command(t, n, [0.5, 0.0])),
        ('more positions', command(t, n, [0.5, 0.0, 0.0, 0.0])),
        ('velocity length', command(t, n, [0.5, 0.0, 0.0], velocity=[0.1, 0.0])),
        ('NaN travel', command(t, n, [math.nan, 0.0, 0.0])),
        ('NaN steering', command(t, n, [0.5, math.nan, 0.0])),
        ('infinite pan', command(t, n, [0.5, 0.0, math.inf])),
    ]


# --- base_sim: command ---------------------------------------------------------------------------


def test_base_sim_ignores_malformed_commands(ros_env: dict[str, str]) -> None:
    """15 malformed commands (joints, lengths, NaN, beyond s_max forward and reverse, steering and
    pan limits, a stamp far ahead) and 2 stale ones: each counted, the base never moves, and
    it still executes the good commands around them."""
    args = ['-p', f'scenario:={SCENARIO_PATH}', '-p', 'await_planner:=false']
    args += ['-p', 'trigger_delay:=0.3', '-p', 'rate_factor:=20.0']
    with (
        node_process('sim_nodes.base_sim_node', ros_env, *args) as proc,
        probe_node(ros_env, 'malformed_probe') as (probe, _spin),
    ):
        logs = describe_all({'base_sim': proc})
        triggers: list[PoseStamped] = []
        truth: list[PoseStamped] = []
        probe.create_subscription(PoseStamped, 'camera_trigger', triggers.append, LATCHED_QOS)
        probe.create_subscription(PoseStamped, 'ground_truth', truth.append, TELEMETRY_QOS)
        diag = Diagnostics(probe, 'base_sim')
        pub = probe.create_publisher(JointState, 'command', RELIABLE_QOS)
        spin_until(probe, lambda: triggers and pub.get_subscription_count(), TIMEOUT,
                   'the start-up viewpoint', logs)  # fmt: skip
        spin_for(probe, 1.0)  # this writer matched the node; let the node's reader match it too
        t0 = ros_convert.from_time(triggers[0].header.stamp)
        n = GOOD_NAMES
        cases = bad_commands(t0) + [
            ('travel beyond s_max', command(t0, n, [2.0, 0.0, 0.0])),
            ('reverse beyond s_max', command(t0, n, [-2.0, 0.0, 0.0])),
            ('steering beyond the limit', command(t0, n, [0.5, 1.0, 0.0])),
            ('pan beyond the limit', command(t0, n, [0.5, 0.0, 3.0])),
            ('stamp far ahead', command(t0 + 1e6, n, [0.5, 0.0, 0.0])),
        ]
        start = len(truth)
        feed(probe, diag, ('malformed',), [(w, lambda m=m: pub.publish(m)) for w, m in cases],
             logs)  # fmt: skip
        moved = {(m.pose.position.x, m.pose.position.y) for m in truth[start:]}
        assert moved == {(SCENARIO.start.x, SCENARIO.start.y)}, moved
        assert diag.values['mode'] == 'waiting' and diag.count('refused') == 0

        pub.publish(ros_convert.command_message(t0, np.array([0.5, 0.0, 0.0]), T))
        spin_until(probe, lambda: len(triggers) >= 2, TIMEOUT, 'the second viewpoint', logs)
        t1 = ros_convert.from_time(triggers[1].header.stamp)
        p1 = triggers[1].pose.position
        spin_until(probe, lambda: diag.values.get('mode') == 'waiting', TIMEOUT, 'waiting', logs)
        start = len(truth)
        stale = [
            ('duplicate stamp', ros_convert.command_message(t0, np.array([0.5, 0, 0]), T)),
            ('stamp in the past', ros_convert.command_message(t0 - 1, np.array([0.5, 0, 0]), T)),
        ]
        feed(probe, diag, ('stale',), [(w, lambda m=m: pub.publish(m)) for w, m in stale], logs)

        # telemetry from the end of the cycle may arrive after the trigger: judge by stamp, over
        # at least one simulated second of waiting
        def stamp(m: PoseStamped) -> float:
            return ros_convert.from_time(m.header.stamp)

        spin_until(probe, lambda: truth and stamp(truth[-1]) > t1 + 1.0, TIMEOUT, 'truth', logs)
        after = [m for m in truth[start:] if stamp(m) > t1 + 1e-6]
        moved = {(m.pose.position.x, m.pose.position.y) for m in after}
        assert after and moved == {(p1.x, p1.y)}, moved

        pub.publish(ros_convert.command_message(t1, np.array([0.3, 0.0, 0.0]), T))
        spin_until(probe, lambda: len(triggers) >= 3, TIMEOUT, 'the third viewpoint', logs)
        # a reverse step within s_max (the planner's back-up manoeuvre) is executed, backwards
        t2, p2 = ros_convert.from_time(triggers[2].header.stamp), triggers[2].pose.position
        pub.publish(ros_convert.command_message(t2, np.array([-0.4, 0.0, 0.0]), T))
        spin_until(probe, lambda: len(triggers) >= 4, TIMEOUT, 'the fourth viewpoint', logs)
        assert triggers[3].pose.position.x < p2.x - 0.2, (p2.x, triggers[3].pose.position.x)
        assert diag.count('malformed') == len(cases) and diag.count('stale') == len(stale)
        assert diag.count('collisions', 'refused') == 0 and proc.poll() is None
        print(f'\nmalformed: base_sim {len(cases) + len(stale)} commands ignored')


# --- stereo_camera_sim: camera_trigger -----------------------------------------------------------


def trigger(t: float, x: float = 0.0, y: float = 0.0, q: tuple = (0.0, 0.0, 0.0, 1.0)) -> Any:
    msg = rm.pose_stamped(t, x, y, 0.0, 1.0)
    msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z = q[:3]
    msg.pose.orientation.w = q[3]
    return msg


def test_camera_ignores_malformed_triggers(ros_env: dict[str, str]) -> None:
    """8 bad triggers (NaN and infinite positions, NaN, zero and non-unit quaternions, a
    repeated, an older and a far-future stamp): counted, no image; the next good trigger
    renders a pair."""
    with (
        node_process('sim_nodes.stereo_camera_sim_node', ros_env,
                     '-p', f'scenario:={SCENARIO_PATH}') as proc,
        probe_node(ros_env, 'malformed_probe') as (probe, _spin),
    ):  # fmt: skip
        logs = describe_all({'stereo_camera_sim': proc})
        left: list[Image] = []
        probe.create_subscription(Image, 'stereo/left/image_raw', left.append, IMAGE_QOS)
        diag = Diagnostics(probe, 'stereo_camera_sim')
        pub = probe.create_publisher(PoseStamped, 'camera_trigger', DEEP_LATCHED)
        spin_until(
            probe,
            lambda: (
                pub.get_subscription_count() and probe.count_publishers('stereo/left/image_raw')
            ),
            TIMEOUT,
            'the camera',
            logs,
        )
        feed(probe, diag, ('pairs',), [('good trigger', lambda: pub.publish(trigger(1.0)))], logs)
        spin_until(probe, lambda: len(left) == 1, TIMEOUT, 'the first image', logs)
        cases = [
            ('NaN x', trigger(2.0, x=math.nan)),
            ('infinite y', trigger(2.0, y=math.inf)),
            ('NaN quaternion', trigger(2.0, q=(0.0, 0.0, math.nan, 1.0))),
            ('zero quaternion', trigger(2.0, q=(0.0, 0.0, 0.0, 0.0))),
            ('non-unit quaternion', trigger(2.0, q=(0.0, 0.0, 0.0, 2.0))),
            ('repeated stamp', trigger(1.0)),
            ('older stamp', trigger(0.5)),
            ('stamp far ahead', trigger(time.time() + 1e6)),  # the camera runs on wall time here
        ]
        keys = ('bad_triggers', 'stale_triggers')
        feed(probe, diag, keys, [(w, lambda m=m: pub.publish(m)) for w, m in cases], logs)
        assert diag.count('pairs') == 1 and len(left) == 1
        feed(probe, diag, ('pairs',), [('good trigger', lambda: pub.publish(trigger(2.0)))], logs)
        spin_until(probe, lambda: len(left) == 2, TIMEOUT, 'the second image', logs)
        assert ros_convert.from_time(left[-1].header.stamp) == 2.0
        assert diag.count(*keys) == len(cases) and proc.poll() is None
        print(f'\nmalformed: stereo_camera_sim {len(cases)} triggers ignored')


# --- segment_detector: images, camera_info, pose, joint_states ----------------------------------


def image(t: float, w: int = 640, h: int = 480, enc: str = 'mono8', step: int | None = None,
          size: int | None = None) -> Image:  # fmt: skip
    step = w if step is None else step
    size = step * h if size is None else size
    msg = Image(header=rm.header(t, 'stereo_camera_optical'), height=h, width=w, encoding=enc)
    msg.step = step
    msg.data = bytes(size)
    return msg


def pose(t: float, x: float = 0.0, cov: np.ndarray | None = None, q: tuple | None = None) -> Any:
    c = np.diag([1e-4, 1e-4, 1e-4, 0.0]) if cov is None else cov
    msg = ros_convert.pose_message(t, np.array([x, 0.0, 0.0, 0.0]), c)
    if q is not None:
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = q
    return msg


def info(t: float, right: bool, **change: Any) -> CameraInfo:
    msg = rm.camera_info(t, 'stereo_camera_optical', SCENARIO.camera, right)
    for k, v in change.items():
        setattr(msg, k, v)
    return msg


def joints(t: float, names: list[str], position: list[float]) -> JointState:
    msg = JointState(name=names, position=position)
    msg.header.stamp = ros_convert.to_time(t)
    return msg


def bad_poses(t: float) -> list[tuple[str, PoseWithCovarianceStamped]]:
    """Poses no node may use."""
    skew = np.diag([1e-4, 1e-4, 1e-4, 0.0])
    skew[0, 1] = 1e-3  # not symmetric
    indefinite = np.diag([1e-4, 1e-4, 1e-4, 0.0])
    indefinite[0, 1] = indefinite[1, 0] = 1e-3  # symmetric, a negative eigenvalue
    return [
        ('NaN position', pose(t, x=math.nan)),
        ('NaN covariance', pose(t, cov=np.diag([math.nan, 1e-4, 1e-4, 0.0]))),
        ('negative variance', pose(t, cov=np.diag([-1e-4, 1e-4, 1e-4, 0.0]))),
        ('indefinite covariance', pose(t, cov=indefinite)),
        ('asymmetric covariance', pose(t, cov=skew)),
        ('zero quaternion', pose(t, q=(0.0, 0.0, 0.0, 0.0))),
    ]


def test_detector_ignores_malformed_inputs(ros_env: dict[str, str]) -> None:
    """On all six topics: 8 bad images, 5 bad camera_info, 6 bad poses, 3 bad joint_states,
    2 repeated images, 1 pair stamped far in the future (dropped without a prediction after
    pose_wait): each counted; good pairs before and after still give detections."""
    args = ['-p', f'scenario:={SCENARIO_PATH}', '-p', 'diagnostics_period:=0.1']
    args += ['-p', 'pose_wait:=5.0', '-p', 'pair_timeout:=5.0']  # slack for a loaded machine
    with (
        node_process('viewplan_ros.nodes.segment_detector_node', ros_env, *args) as proc,
        probe_node(ros_env, 'malformed_probe') as (probe, _spin),
    ):
        logs = describe_all({'segment_detector': proc})
        dets: list[PointCloud2] = []
        probe.create_subscription(PointCloud2, 'detections', dets.append, RELIABLE_QOS)
        diag = Diagnostics(probe, 'segment_detector')
        pubs = {
            'left': probe.create_publisher(Image, 'stereo/left/image_raw', IMAGE_QOS),
            'right': probe.create_publisher(Image, 'stereo/right/image_raw', IMAGE_QOS),
            'left_info': probe.create_publisher(CameraInfo, 'stereo/left/camera_info', IMAGE_QOS),
            'right_info': probe.create_publisher(
                CameraInfo, 'stereo/right/camera_info', IMAGE_QOS
            ),
            'pose': probe.create_publisher(PoseWithCovarianceStamped, 'pose', DEEP_LATCHED),
            'joints': probe.create_publisher(JointState, 'joint_states', TELEMETRY_QOS),
        }
        spin_until(
            probe,
            lambda: all(p.get_subscription_count() for p in pubs.values()) and diag.values,
            TIMEOUT,
            'the detector',
            logs,
        )
        spin_for(probe, 1.0)  # these writers matched the node; let its readers match them too

        start = np.array([SCENARIO.start.x, SCENARIO.start.y, SCENARIO.start.theta, 0.0])
        rendered = StereoRenderer(SCENARIO).render(start)  # noise-free, from the start pose

        def good_pair(t: float) -> None:
            # joint_states is volatile: repeat the reading while the detector's reader may still
            # be matching this writer (a sample sent before that is lost to it)
            for _ in range(5):
                pubs['joints'].publish(joints(t, ['steering', 'pan'], [0.0, 0.0]))
                spin_for(probe, 0.1)
            pubs['pose'].publish(pose(t, x=float(start[0])))
            n = len(dets)
            for side, img in zip(('left', 'right'), rendered, strict=True):
                pubs[side].publish(rm.mono8(t, 'stereo_camera_optical', img.astype(np.uint8)))
            spin_until(probe, lambda: len(dets) > n, TIMEOUT, f'detections at {t}', logs)
            assert ros_convert.from_time(dets[-1].header.stamp) == t
            assert dets[-1].width > 0  # the landmarks in view were found

        pubs['left_info'].publish(info(0.0, right=False))
        pubs['right_info'].publish(info(0.0, right=True))
        good_pair(10.0)

        def send(topic: str, msg: Any) -> Callable[[], None]:
            return lambda: pubs[topic].publish(msg)

        images = [
            ('rgb8 encoding', image(11.0, enc='rgb8', step=1920)),
            ('yuv422 encoding', image(11.0, enc='yuv422')),
            ('wrong size', image(11.0, w=320, h=240)),
            ('step below width', image(11.0, step=600)),
            ('one byte short', image(11.0, size=640 * 480 - 1)),
            ('one byte extra', image(11.0, size=640 * 480 + 1)),
            ('empty data', image(11.0, size=0)),
            ('zero size', image(11.0, w=0, h=0)),
        ]
        infos = [
            ('zero K', info(11.0, False, k=[0.0] * 9)),
            ('NaN K', info(11.0, True, k=[math.nan] * 9)),
            (
                'principal point outside',
                info(11.0, False, k=[400.0, 0, 1e6, 0, 400, 240, 0, 0, 1]),
            ),
            ('wrong size', info(11.0, True, width=320, height=240)),
            ('NaN P', info(11.0, False, p=[math.nan] * 12)),
        ]
        joint_cases = [
            ('NaN pan', joints(11.0, ['steering', 'pan'], [0.0, math.nan])),
            ('fewer positions', joints(11.0, ['steering', 'pan'], [0.0])),
            ('repeated pan', joints(11.0, ['pan', 'pan'], [0.0, 0.1])),
        ]
        feed(probe, diag, ('bad_image',),
             [(w, send('left' if i % 2 else 'right', m)) for i, (w, m) in enumerate(images)],
             logs)  # fmt: skip
        feed(probe, diag, ('bad_camera_info',),
             [(w, send('right_info' if i % 2 else 'left_info', m))
              for i, (w, m) in enumerate(infos)], logs)  # fmt: skip
        feed(probe, diag, ('bad_pose',), [(w, send('pose', m)) for w, m in bad_poses(11.0)], logs)
        feed(probe, diag, ('bad_joint_states',), [(w, send('joints', m)) for w, m in joint_cases],
             logs)  # fmt: skip
        repeats = [('left again', send('left', image(10.0))),
                   ('right again', send('right', image(10.0)))]  # fmt: skip
        feed(probe, diag, ('duplicate_image',), repeats, logs)
        future = image(1e6)

        def future_pair() -> None:
            pubs['left'].publish(future)
            pubs['right'].publish(future)

        feed(probe, diag, ('no_prediction', 'no_pan'), [('pair far ahead', future_pair)], logs)
        assert len(dets) == 1

        good_pair(20.0)
        tried = len(images) + len(infos) + len(bad_poses(0)) + len(joint_cases) + 2 + 1
        spin_until(probe, lambda: diag.count('pairs_processed') == 2, TIMEOUT, 'counters', logs)
        assert diag.count('errors') == 0
        assert proc.poll() is None
        print(f'\nmalformed: segment_detector {tried} inputs ignored')


# --- localizer: command, detections, camera_trigger ---------------------------------------------


def cloud(t: float, **change: Any) -> PointCloud2:
    """A one-point detections message (an unassociated segment), then ``change`` applied."""
    row = type('D', (), {'o': np.array([0.1, 3.0]), 'cov': np.diag([1e-4, 1e-3]), 'xl': 10.0,
                         'xr': -30.0, 'landmark_id': -1})()  # fmt: skip
    msg = ros_detections.to_pointcloud2(t, [row])
    for k, v in change.items():
        setattr(msg, k, v)
    return msg


def _patched(t: float, field: str, value: float) -> PointCloud2:
    msg = cloud(t)
    data = bytearray(msg.data)
    f = next(f for f in msg.fields if f.name == field)
    data[f.offset : f.offset + 8] = np.float64(value).tobytes()
    msg.data = bytes(data)
    return msg


IGNORED = (
    'malformed_command',
    'malformed_detections',
    'non_finite',
    'duplicate',
    'too_late',
    'out_of_order',
    'unmatched',
    'stale_commands',
    'bad_commands',
    'unmatched_captures',
)


def test_localizer_ignores_malformed_inputs(ros_env: dict[str, str]) -> None:
    """2 repeated or old triggers, 11 malformed commands, 9 malformed detections, and
    detections and commands with a repeated, an old or (detections) a future stamp: each
    counted among the localizer's ignored inputs; the good capture, detections and command
    around them are used (poses published)."""
    args = ['-p', f'scenario:={SCENARIO_PATH}', '-p', 'diagnostics_period:=0.1']
    args += ['-p', 'detection_timeout:=30.0']
    with (
        node_process('viewplan_ros.nodes.localizer_node', ros_env, *args) as proc,
        probe_node(ros_env, 'malformed_probe') as (probe, _spin),
    ):
        logs = describe_all({'localizer': proc})
        poses: list[PoseWithCovarianceStamped] = []
        probe.create_subscription(PoseWithCovarianceStamped, 'pose', poses.append, LATCHED_QOS)
        diag = Diagnostics(probe, 'localizer')
        trig = probe.create_publisher(PoseStamped, 'camera_trigger', DEEP_LATCHED)
        cmd = probe.create_publisher(JointState, 'command', RELIABLE_QOS)
        det = probe.create_publisher(PointCloud2, 'detections', RELIABLE_QOS)
        spin_until(
            probe,
            lambda: all(p.get_subscription_count() for p in (trig, cmd, det)) and diag.values,
            TIMEOUT,
            'the localizer',
            logs,
        )
        spin_for(probe, 1.0)  # this writer matched the node; let the node's reader match it too
        t0 = float(int(time.time()))  # whole seconds: exact through Time
        trig.publish(PoseStamped(header=ros_convert.header(t0, 'map')))
        spin_until(probe, lambda: diag.count('captures') == 1, TIMEOUT, 'the capture', logs)
        triggers = [
            ('repeated trigger', PoseStamped(header=ros_convert.header(t0, 'map'))),
            ('trigger from long ago', PoseStamped(header=ros_convert.header(t0 - 1000.0, 'map'))),
        ]
        feed(probe, diag, IGNORED, [(w, lambda m=m: trig.publish(m)) for w, m in triggers], logs)

        def send(pub: Any, msg: Any) -> Callable[[], None]:
            return lambda: pub.publish(msg)

        f64 = PointField.FLOAT64
        bad_clouds = [
            ('no fields', PointCloud2(header=ros_convert.header(t0, 'stereo_camera'))),
            ('missing cxx', cloud(t0, fields=[f for f in cloud(t0).fields if f.name != 'cxx'])),
            ('NaN x', _patched(t0, 'x', math.nan)),
            ('negative variance', _patched(t0, 'cyy', -1.0)),
            ('truncated data', cloud(t0, data=bytes(cloud(t0).data)[:-4])),
            ('extra data', cloud(t0, data=bytes(cloud(t0).data) + b'\0')),
            ('point_step 0', cloud(t0, point_step=0)),
            ('float landmark_id', cloud(t0, fields=[
                PointField(name=f.name, offset=f.offset, datatype=f64, count=1)
                if f.name == 'landmark_id' else f for f in cloud(t0).fields])),
            ('width beyond data', cloud(t0, width=5)),
        ]  # fmt: skip
        commands = bad_commands(t0)
        feed(probe, diag, IGNORED, [(w, send(cmd, m)) for w, m in commands], logs)
        feed(probe, diag, IGNORED, [(w, send(det, m)) for w, m in bad_clouds], logs)
        assert not poses  # nothing fused or published from bad input

        n = len(poses)
        det.publish(cloud(t0))  # good: one unassociated segment, fused as an empty batch
        spin_until(probe, lambda: len(poses) > n, TIMEOUT, 'the pose of viewpoint 0', logs)
        assert ros_convert.from_time(poses[-1].header.stamp) == t0
        stamps = [
            ('repeated detections', send(det, cloud(t0))),
            ('detections from long ago', send(det, cloud(t0 - 1000.0))),
            ('detections from the future', send(det, cloud(t0 + 1000.0))),
        ]
        feed(probe, diag, IGNORED, stamps, logs)
        n = len(poses)
        good = ros_convert.command_message(t0, np.array([0.5, 0.0, 0.0]), T)
        cmd.publish(good)
        spin_until(probe, lambda: diag.count('commands') >= 1, TIMEOUT, 'the command', logs)
        later = [
            ('repeated command', send(cmd, good)),
            ('command from long ago', send(cmd, ros_convert.command_message(
                t0 - 1000.0, np.array([0.5, 0.0, 0.0]), T))),
        ]  # fmt: skip
        feed(probe, diag, IGNORED, later, logs)
        tried = len(triggers) + len(commands) + len(bad_clouds) + len(stamps) + len(later)
        assert proc.poll() is None
        print(f'\nmalformed: localizer {tried} inputs ignored ({diag.values})')


# --- planner: pose ------------------------------------------------------------------------------


def test_planner_ignores_malformed_poses(ros_env: dict[str, str]) -> None:
    """6 malformed poses and 2 with a repeated or older stamp: counted, no command from them;
    the good pose plans one command."""
    with (
        node_process(
            'viewplan_ros.nodes.planner_node', ros_env, '-p', f'scenario:={SCENARIO_PATH}'
        ) as proc,
        probe_node(ros_env, 'malformed_probe') as (probe, _spin),
    ):  # fmt: skip
        logs = describe_all({'planner': proc})
        commands: list[JointState] = []
        probe.create_subscription(JointState, 'command', commands.append, LATCHED_QOS)
        diag = Diagnostics(probe, 'planner')
        pub = probe.create_publisher(PoseWithCovarianceStamped, 'pose', DEEP_LATCHED)
        spin_until(probe, lambda: pub.get_subscription_count() and diag.values, TIMEOUT * 2,
                   'the planner', logs)  # fmt: skip
        t0 = float(int(time.time()))  # whole seconds: exact through Time
        start = (SCENARIO.start.x, 0.0)

        def send(msg: Any) -> Callable[[], None]:
            return lambda: pub.publish(msg)

        cases = bad_poses(t0)
        feed(probe, diag, ('malformed_poses',), [(w, send(m)) for w, m in cases], logs)
        assert not commands
        good = pose(t0, x=start[0])
        feed(probe, diag, ('plans',), [('good pose', send(good))], logs)
        spin_until(probe, lambda: commands, TIMEOUT, 'a command', logs)
        stale = [('repeated pose', send(good)), ('older pose', send(pose(t0 - 5.0, x=start[0])))]
        feed(probe, diag, ('stale_poses',), stale, logs)
        assert len(commands) == 1 and diag.count('plans') == 1 and proc.poll() is None
        print(f'\nmalformed: planner {len(cases) + len(stale)} poses ignored')


# --- stamps far in the future (a clock that jumped, a bad publisher) ---------------------------


def test_planner_ignores_a_pose_stamped_far_ahead(ros_env: dict[str, str]) -> None:
    """A pose stamped 1e6 s ahead is not planned from, nor does it lock out the real poses."""
    from rclpy.parameter import Parameter

    from viewplan_ros.nodes.planner_node import PlannerNode

    from ros_harness import private_context

    with private_context(ros_env) as ctx:
        node = PlannerNode(
            context=ctx, parameter_overrides=[Parameter('scenario', value=str(SCENARIO_PATH))]
        )
        try:
            sent: list[float] = []
            node._publish = lambda command: sent.append(command.stamp)  # type: ignore[method-assign]
            now = time.time()
            node._on_pose(pose(now + 1e6))
            node._on_pose(pose(now))
            assert sent == [pytest.approx(now, abs=1e-6)]
            assert node.core.counts.future_poses == 1
        finally:
            node.destroy_node()


@pytest.mark.parametrize('which', ['capture', 'command'])
def test_localizer_ignores_a_stamp_far_ahead(which: str, ros_env: dict[str, str]) -> None:
    """A capture or command stamped 1e6 s ahead is counted and ignored: the real viewpoint that
    follows is still matched."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter

    from viewplan_ros.nodes.localizer_node import LocalizerNode
    from viewplan_ros.ros import convert as ros_convert

    from ros_harness import private_context

    with private_context(ros_env) as ctx:
        node = LocalizerNode(
            context=ctx, parameter_overrides=[Parameter('scenario', value=str(SCENARIO_PATH))]
        )
        try:
            t0 = time.time()

            def trigger(t: float) -> PoseStamped:
                msg = PoseStamped()
                msg.header.stamp = ros_convert.to_time(t)
                msg.pose.orientation.w = 1.0
                return msg

            node._on_trigger(trigger(t0))
            before = node.core.counters()
            if which == 'capture':
                node._on_trigger(trigger(t0 + 1e6))
            else:
                node._on_command(ros_convert.command_message(t0 + 1e6, np.array([0.5, 0, 0]), 3.0))
            assert node.malformed['future_stamps'] == 1
            assert node.core.counters() == before  # the core never saw it
        finally:
            node.destroy_node()
