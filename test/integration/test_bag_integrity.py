"""Bag integrity when recording is stopped by SIGINT or SIGTERM at a random (seeded) moment.

Each run starts the recorder (alone, or through ``viewplan-bringup --record``), publishes from
this process on reliable topics while remembering exactly what it published and whether the
recorder's subscription had matched by then, and sends a signal at a moment drawn from a seeded
generator: during start-up (possibly before the bag exists) or while it writes. Then:

* a bag exists unless the signal came before the recorder had matched anything, and it opens
  with ``rosbags.rosbag2.Reader``;
* ``metadata.yaml``'s message counts (per topic and in total) equal the messages in the MCAP;
* every message published on a reliable topic after the recorder matched and before the signal
  is in the bag, exactly once, unchanged; nothing is in the bag that was not published.

Through bringup, the test also subscribes as a witness: every message it received on a reliable
system topic before the signal must be in the bag too.

Start-up, where a signal used to be lost (a SIGINT during an import became a ``KeyboardInterrupt``
that ruamel.yaml's bare ``except:`` swallowed, and the recorder recorded for ever), is covered
densely and, where it can be, without timing:

* real signals from this process at fixed delays over the recorder's first 0.5 s (SIGINT every
  20 ms, SIGTERM every 50 ms) and over a node's (``base_sim``, every 100 ms);
* real signals 4, 10 and 30 ms after this process's publisher first matched the recorder's
  subscription, when the recorder's side of discovery may not have matched yet (the recorder
  must then drain until it has);
* a signal the child sends itself at an exact point: the first import of one of the modules its
  start-up imports (an audit hook; spread over all of them, and ruamel.yaml's C extension), or
  the first call or return of one function of rclpy or rosbags (a profile hook: rclpy's context
  initialised, the bag opened, the first subscription or publisher, the first spin);
* ``viewplan-bringup --record`` signalled just after it started the recorder, and while its nodes
  start.

Whatever the moment, the assertion is the same and needs no luck: the process exits within
:data:`EXIT_TIMEOUT` (a lost signal is a process that never exits), leaving no bag or a bag that
opens and whose metadata matches its content; after ``main`` has started, with status 0 and no
traceback; through bringup, no child outlives it.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image, JointState, PointCloud2
from std_msgs.msg import String

from viewplan_ros.ros.node_common import COMMAND_QOS, IMAGE_QOS, LATCHED_QOS, RELIABLE_QOS

from ros_harness import private_context

SEED = 20261213
RECORDER_RUNS = 8  # seeded moments of the recorder alone (the start-up ones: STARTUP_DELAYS)
BRINGUP_RUNS = 3  # interruptions of viewplan-bringup --record
BRINGUP_EXIT_S = 40.0  # bringup stops its nodes and then the recorder within this [s]
EXIT_TIMEOUT = 10.0  # a signalled process must have exited (bag closed) by then [s]
START_TIMEOUT = 60.0  # a child signalling itself at a point of its start-up reaches it by then [s]
# start-up, densely: (signal, delay after the recorder's start [s])
STARTUP_DELAYS = [(int(signal.SIGINT), round(0.02 * i, 3)) for i in range(26)] + [
    (int(signal.SIGTERM), round(0.05 * i, 3)) for i in range(11)
]
# just after the publisher first matched the recorder, before the recorder may have matched it:
# (signal, delay after that match [s])
MATCHED_DELAYS = [
    (int(sig), d) for sig in (signal.SIGINT, signal.SIGTERM) for d in (0.004, 0.01, 0.03)
]
IMPORT_POINTS = 16  # first imports (spread over all the recorder imports) signalled at
RECORDER = 'viewplan_ros.nodes.recorder_node'
SCENARIO = Path(__file__).resolve().parents[2] / 'config' / 'scenarios' / 'corridor_8m.yaml'
TICK = 0.002  # publishing period of the fast topics [s]
AFTER_S = 1.0  # publishing goes on this long after the signal [s]


def _plan() -> list[tuple[str, int, float]]:
    """(phase, signal, delay) of every recorder run.

    ``writing``: the delay counts from the moment every publisher matched, drawn once from
    :data:`SEED`; ``startup``: from the recorder's start (so the signal comes while Python starts,
    the recorder imports, opens the bag or subscribes), :data:`STARTUP_DELAYS`; ``matched``: from
    the moment the first publisher matched, :data:`MATCHED_DELAYS`.
    """
    rng = np.random.default_rng(SEED)
    runs = []
    for i in range(RECORDER_RUNS):
        phase = 'startup' if i % 2 == 0 else 'writing'
        sig = (signal.SIGINT, signal.SIGTERM)[int(rng.integers(2))]
        delay = float(rng.uniform(0.0, 2.5) if phase == 'startup' else rng.uniform(0.0, 1.5))
        if phase == 'writing':  # (the same draws as before the start-up grid replaced the rest)
            runs.append((phase, int(sig), round(delay, 3)))
    return (
        runs
        + [('startup', sig, delay) for sig, delay in STARTUP_DELAYS]
        + [('matched', sig, delay) for sig, delay in MATCHED_DELAYS]
    )


@dataclass
class Published:
    """What the test published: per topic, sequence number -> (published before the signal,
    the recorder's subscription had matched)."""

    owed: dict[str, set[int]] = field(default_factory=lambda: defaultdict(set))
    sent: dict[str, set[int]] = field(default_factory=lambda: defaultdict(set))


PROBE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL)


class Publisher:
    """Reliable publishers with a sequence number in every message; knows what it sent."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.pubs = {
            '/command': node.create_publisher(JointState, 'command', RELIABLE_QOS),
            # keep all: a reliable keep-last writer drops what a lagging reader has not
            # acknowledged once its history is full, which is DDS, not the recorder (seen once
            # in four full suites on a loaded machine: 1 of 332 probes missing mid-run)
            '/integrity_probe': node.create_publisher(String, 'integrity_probe', PROBE_QOS),
            '/stereo/left/image_raw': node.create_publisher(
                Image, 'stereo/left/image_raw', IMAGE_QOS
            ),
            '/pose': node.create_publisher(PoseWithCovarianceStamped, 'pose', LATCHED_QOS),
        }
        self.every = {'/command': 1, '/integrity_probe': 1, '/stereo/left/image_raw': 25}
        self.every['/pose'] = 10
        self.matched: dict[str, bool] = dict.fromkeys(self.pubs, False)
        self.record = Published()
        self.tick = 0
        self.seq: Counter[str] = Counter()
        self.signalled = False

    def all_matched(self) -> bool:
        return all(self._matched(t) for t in self.pubs)

    def _matched(self, topic: str) -> bool:
        if not self.matched[topic]:
            self.matched[topic] = self.pubs[topic].get_subscription_count() > 0
        return self.matched[topic]

    def step(self) -> None:
        """One tick: publish what is due, remembering for each whether it is owed."""
        for topic, pub in self.pubs.items():
            if self.tick % self.every[topic]:
                continue
            seq = self.seq[topic]
            self.seq[topic] += 1
            owed = self._matched(topic) and not self.signalled
            pub.publish(_message(topic, seq))
            self.record.sent[topic].add(seq)
            if owed:
                self.record.owed[topic].add(seq)
        self.tick += 1


def _message(topic: str, seq: int) -> object:
    if topic == '/command':
        return JointState(name=['travel', 'steering', 'pan'], position=[float(seq), 0.0, 0.0])
    if topic == '/integrity_probe':
        return String(data=str(seq))
    if topic == '/stereo/left/image_raw':
        img = Image(height=120, width=160, encoding='mono8', step=160)
        img.header.frame_id = str(seq)
        img.data = bytes([seq % 256]) * (120 * 160)
        return img
    msg = PoseWithCovarianceStamped()
    msg.pose.pose.position.x = float(seq)
    return msg


def _sequence(typestore: object, topic: str, msgtype: str, raw: bytes) -> int:
    m = typestore.deserialize_cdr(raw, msgtype)  # type: ignore[attr-defined]
    if topic == '/command':
        return int(m.position[0])
    if topic == '/integrity_probe':
        return int(m.data)
    if topic == '/stereo/left/image_raw':
        assert bytes(m.data) == bytes([int(m.header.frame_id) % 256]) * (m.height * m.width)
        return int(m.header.frame_id)
    return int(m.pose.pose.position.x)


def read_bag(bag: Path) -> dict[str, list[tuple[str, bytes]]]:
    """Open the bag with rosbags, check metadata.yaml against the MCAP, return its messages
    (``{topic: [(msgtype, raw), ...]}``)."""
    out: dict[str, list[tuple[str, bytes]]] = defaultdict(list)
    with Reader(bag) as reader:
        for conn, _t, raw in reader.messages():
            out[conn.topic].append((conn.msgtype, bytes(raw)))
        assert reader.message_count == sum(len(v) for v in out.values())
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    by_topic = {
        t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']
    }
    assert {t: n for t, n in by_topic.items() if n} == {t: len(v) for t, v in out.items()}
    assert meta['message_count'] == sum(len(v) for v in out.values())
    return out


def _stop_process(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


@pytest.mark.parametrize(('phase', 'sig', 'delay'), _plan())
def test_recorder_interrupted(
    tmp_path: Path, ros_env: dict[str, str], phase: str, sig: int, delay: float
) -> None:
    """The recorder alone, signalled at a seeded moment of start-up or writing."""
    bag = tmp_path / 'bag'
    with private_context(ros_env) as ctx:
        node = rclpy.create_node('integrity_publisher', context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        pub = Publisher(node)
        proc = subprocess.Popen(
            [sys.executable, '-m', 'viewplan_ros.nodes.recorder_node', '--output', str(bag)],
            env=ros_env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            start = time.monotonic()
            if phase == 'writing':
                # starting and matching is not stopping: START_TIMEOUT (seen at load 12 on 2
                # cores: 2 of 12 recorders had not matched within EXIT_TIMEOUT, 10 s)
                while not pub.all_matched():
                    assert time.monotonic() - start < START_TIMEOUT, 'recorder never matched'
                    assert proc.poll() is None, proc.communicate()
                    pub.step()
                    executor.spin_once(timeout_sec=TICK)
                start = time.monotonic()
            elif phase == 'matched':
                # the first publisher to match: the recorder's subscriptions exist, but
                # discovery is two-sided and they may not have matched this publisher yet
                while not any(pub._matched(t) for t in pub.pubs):
                    assert time.monotonic() - start < START_TIMEOUT, 'recorder never matched'
                    assert proc.poll() is None, proc.communicate()
                    pub.step()
                    executor.spin_once(timeout_sec=TICK)
                start = time.monotonic()
            while time.monotonic() - start < delay:
                pub.step()
                executor.spin_once(timeout_sec=TICK)
            pub.signalled = True
            proc.send_signal(sig)
            stopped = time.monotonic()
            while proc.poll() is None and time.monotonic() - stopped < EXIT_TIMEOUT:
                if time.monotonic() - stopped < AFTER_S:
                    pub.step()  # traffic goes on while the recorder drains
                executor.spin_once(timeout_sec=TICK)
            assert proc.poll() is not None, f'recorder still running {EXIT_TIMEOUT} s after signal'
            _out, err = proc.communicate(timeout=5)
        finally:
            _stop_process(proc)
            executor.shutdown()
            node.destroy_node()

    if not bag.exists():
        # stopped before the bag was opened: then the recorder had subscribed to nothing
        assert not any(pub.record.owed.values()), f'no bag, but publishers had matched: {err}'
        assert_stopped_at_startup(proc.returncode, err)
        print(f'integrity: {phase} {signal.Signals(sig).name} +{delay} s: no bag (before start)')
        return
    assert proc.returncode == 0, err
    figures = check_bag(bag, pub.record)
    print(f'integrity: {phase} {signal.Signals(sig).name} +{delay} s: {figures}')


def assert_stopped_at_startup(status: int, err: str) -> None:
    """A process stopped before it had anything to close: 0 (its ``main`` had caught the signal),
    or killed by the signal's default action (before ``main``), or Python's own start-up failing
    with the ``KeyboardInterrupt`` in one of its phases (``init_import_site``,
    ``init_sys_streams``: before any code of ours ran; seen 1 in 3 full suites under load)."""
    assert status in (0, -signal.SIGINT, -signal.SIGTERM) or (
        status == 1 and 'Fatal Python error: init_' in err and 'KeyboardInterrupt' in err
    ), f'exit status {status}: {err[-2000:]}'


def check_bag(bag: Path, record: Published) -> dict[str, int]:
    """The bag against what was published: opens, metadata matches, nothing owed is missing.

    Owed: published before the signal, after the publisher matched the recorder's subscription,
    and not before the first message of that topic in the bag. (Discovery is two-sided: between
    the publisher matching the recorder and the recorder matching the publisher, a volatile
    topic's messages are not delivered; ROS 2 promises nothing before both sides have matched.
    Every topic that had matched before the signal must have reached the bag, though: the
    publishers go on after the signal, while the recorder drains, and the recorder drains until
    its side of discovery has had its time.)
    """
    typestore = get_typestore(Stores.ROS2_JAZZY)
    content = read_bag(bag)
    figures = Counter(topics=0, in_bag=0, owed=0, missing=0, before_match=0)
    for topic, sent in record.sent.items():
        seqs = [_sequence(typestore, topic, m, raw) for m, raw in content.get(topic, [])]
        assert len(seqs) == len(set(seqs)), f'{topic}: duplicates'
        assert set(seqs) <= sent, f'{topic}: messages never published'
        matched = record.owed[topic]
        if not matched:
            continue
        assert seqs, f'{topic}: matched before the signal, but nothing in the bag'
        owed = {q for q in matched if q >= min(seqs)}
        missing = owed - set(seqs)
        figures['topics'] += 1
        figures['in_bag'] += len(seqs)
        figures['owed'] += len(owed)
        figures['missing'] += len(missing)
        figures['before_match'] += len(matched) - len(owed)
        assert not missing, f'{topic}: {len(missing)} of {len(owed)} missing: {sorted(missing)}'
    return dict(figures)


# Runs MODULE in a child and signals itself at one exact point of its start-up, no timing involved:
#   imports - the import statements MODULE's module code runs, in order, one 'NAME#K' a line
#             (the K-th import of NAME; nothing is signalled, main is not run)
#   import  - at the import WHERE ('NAME#K'), running MODULE as `python -m` does
#   call / return - at the first call of (return from) the function WHERE ('file/suffix.py:name'),
#             in MODULE.main(ARGS) called after MODULE was imported
_INJECT = r"""
import collections, importlib, os, runpy, signal, sys
how, where, sig, module, *args = sys.argv[1:]
sig = int(sig)
def fire():
    print(f'inject: {signal.Signals(sig).name} at {how} {where}', file=sys.stderr, flush=True)
    os.kill(os.getpid(), sig)
if how in ('imports', 'import'):
    seen, fired = collections.Counter(), []
    def hook(event, a):
        if event == 'import':
            seen[a[0]] += 1
            point = f'{a[0]}#{seen[a[0]]}'
            if how == 'imports':
                print(point)
            elif point == where and not fired:
                fired.append(point)
                fire()
    sys.addaudithook(hook)
    sys.argv = [module, *args]
    runpy.run_module(module, run_name='__main__' if how == 'import' else '_', alter_sys=True)
else:
    path, name = where.split(':')
    main = importlib.import_module(module).main
    def profile(frame, event, arg):
        code = frame.f_code
        if event == how and code.co_name == name and code.co_filename.endswith(path):
            sys.setprofile(None)
            fire()
    sys.setprofile(profile)
    raise SystemExit(main(args))
"""


def _inject(
    log: Path, env: dict[str, str], how: str, where: str, sig: int, module: str, *args: str
) -> tuple[int, str]:
    """Run :data:`_INJECT` with its output in ``log``; (exit status, output). Fails if the child
    is still running :data:`EXIT_TIMEOUT` after it signalled itself (:data:`START_TIMEOUT` after
    its start if it never did)."""
    mark = f'inject: {signal.Signals(sig).name} at {how} {where}' if how != 'imports' else ''
    with log.open('w') as out:
        proc = subprocess.Popen(
            [sys.executable, '-c', _INJECT, how, where, str(sig), module, *args],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        since, limit = time.monotonic(), START_TIMEOUT
        while proc.poll() is None and time.monotonic() - since < limit:
            if mark and limit == START_TIMEOUT and mark in log.read_text(errors='replace'):
                since, limit = time.monotonic(), EXIT_TIMEOUT
            time.sleep(0.02)
        running = proc.poll() is None
    finally:
        _stop_process(proc)
    text = log.read_text(errors='replace')
    assert not running, f'{module} still running after a signal at {how} {where}: {text[-2000:]}'
    assert mark in text, f'{module} never reached {how} {where}: {text[-2000:]}'
    return proc.returncode, text


@pytest.fixture(scope='module')
def recorder_imports(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    """The imports of the recorder's start-up, in order ('NAME#K': the K-th import of NAME)."""
    log = tmp_path_factory.mktemp('imports') / 'imports.txt'
    status, out = _inject(log, dict(os.environ), 'imports', '-', 0, RECORDER)
    points = out.split()
    assert status == 0 and '_ruamel_yaml#1' in points and len(points) > 100, out[-2000:]
    return points


def _check_stopped_recorder(bag: Path, status: int, err: str) -> str:
    """No bag, or a bag that opens with its metadata matching; exit status as it should be."""
    if not bag.exists():
        assert_stopped_at_startup(status, err)
        return 'no bag'
    assert status == 0, err[-2000:]
    assert 'Traceback' not in err, err[-2000:]
    return f'bag with {sum(len(v) for v in read_bag(bag).values())} messages'


@pytest.mark.parametrize('point', [*range(IMPORT_POINTS), '_ruamel_yaml'])
def test_recorder_signal_during_import(
    tmp_path: Path, ros_env: dict[str, str], recorder_imports: list[str], point: int | str
) -> None:
    """SIGINT at one import of the recorder's start-up (spread over all of them; and every
    import of ruamel.yaml's C extension): it exits at once, with no bag. (Before, SIGINT was a
    KeyboardInterrupt there; raised at ruamel.yaml's second import of its C extension, in a bare
    ``except:``, it was swallowed, and the recorder recorded until killed.)"""
    if isinstance(point, str):
        where = [p for p in recorder_imports if p.split('#')[0] == point]
    else:
        where = [recorder_imports[point * len(recorder_imports) // IMPORT_POINTS]]
    for i, at in enumerate(where):
        bag = tmp_path / f'bag{i}'
        status, err = _inject(
            tmp_path / f'out{i}.txt',
            ros_env,
            'import',
            at,
            signal.SIGINT,
            RECORDER,
            '--output',
            str(bag),
        )
        print(f'integrity: SIGINT at import {at}: {_check_stopped_recorder(bag, status, err)}')


# (how, where): points of a start-up after main began, in rclpy and rosbags
RECORDER_STAGES = [
    ('return', 'rclpy/context.py:init'),  # rclpy initialised (rclpy would install handlers now)
    ('call', 'rosbags/rosbag2/writer.py:open'),  # the bag being opened
    ('call', 'rclpy/node.py:create_subscription'),  # the first subscription
    ('call', 'viewplan_ros/ros/node_common.py:new_executor'),  # before the first spin
]
NODE_STAGES = [
    ('return', 'rclpy/context.py:init'),
    ('call', 'rclpy/node.py:create_publisher'),  # the node being built
    ('call', 'viewplan_ros/ros/node_common.py:new_executor'),  # before the first spin
]


@pytest.mark.parametrize('sig', [int(signal.SIGINT), int(signal.SIGTERM)])
@pytest.mark.parametrize(('how', 'where'), RECORDER_STAGES)
def test_recorder_signal_at_stage(
    tmp_path: Path, ros_env: dict[str, str], how: str, where: str, sig: int
) -> None:
    """A signal at an exact point of the recorder's start-up, after its ``main`` began: it
    exits with 0, no traceback, and no bag or a readable one."""
    bag = tmp_path / 'bag'
    status, err = _inject(
        tmp_path / 'out.txt', ros_env, how, where, sig, RECORDER, '--output', str(bag)
    )
    figures = _check_stopped_recorder(bag, status, err)
    assert status == 0 and 'Traceback' not in err, err[-2000:]
    print(f'integrity: {signal.Signals(sig).name} at {how} {where}: {figures}')


@pytest.mark.parametrize('sig', [int(signal.SIGINT), int(signal.SIGTERM)])
@pytest.mark.parametrize(('how', 'where'), NODE_STAGES)
def test_node_signal_at_stage(
    tmp_path: Path, ros_env: dict[str, str], how: str, where: str, sig: int
) -> None:
    """A signal at an exact point of a node's start-up (``run_node``, shared by every node):
    while rclpy initialises, while the node is built, before it spins. It exits with 0 and no
    traceback (before, one right after rclpy's context init, before rclpy installed its handlers,
    ended in a KeyboardInterrupt traceback)."""
    status, err = _inject(
        tmp_path / 'out.txt',
        ros_env,
        how,
        where,
        sig,
        'sim_nodes.base_sim_node',
        '--ros-args',
        '-p',
        f'scenario:={SCENARIO}',
    )
    assert status == 0 and 'Traceback' not in err, f'exit status {status}: {err[-2000:]}'


@pytest.mark.parametrize('sig', [int(signal.SIGINT), int(signal.SIGTERM)])
@pytest.mark.parametrize('delay', [0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
def test_node_signalled_during_startup(ros_env: dict[str, str], delay: float, sig: int) -> None:
    """``base_sim`` signalled from outside in its first 0.5 s (its imports): it exits."""
    proc = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'sim_nodes.base_sim_node',
            '--ros-args',
            '-p',
            f'scenario:={SCENARIO}',
        ],
        env=ros_env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(delay)
        proc.send_signal(sig)
        try:
            _out, err = proc.communicate(timeout=EXIT_TIMEOUT)
        except subprocess.TimeoutExpired:
            pytest.fail(f'base_sim still running {EXIT_TIMEOUT} s after a signal at +{delay} s')
    finally:
        _stop_process(proc)
    # before run_node, base_sim imports under Python's own SIGINT handling: a KeyboardInterrupt,
    # which a C extension being imported may turn into an ImportError (numpy's does): status 1
    if not (sig == signal.SIGINT and proc.returncode == 1 and 'Error' in err):
        assert_stopped_at_startup(proc.returncode, err)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` still runs (a zombie has ended)."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] != 'Z'


@pytest.mark.parametrize('run', range(BRINGUP_RUNS))
def test_bringup_record_interrupted(
    tmp_path: Path, repo: Path, ros_env: dict[str, str], run: int
) -> None:
    """``viewplan-bringup --record`` signalled mid-run: the bag is complete up to the signal.

    A witness node subscribes to the system's reliable topics (raw); whatever it received before
    the signal was published before it, so it must be in the bag byte for byte.
    """
    rng = np.random.default_rng([SEED, run])
    sig = (signal.SIGINT, signal.SIGTERM)[run % 2]
    # run 0: during start-up, a moment after bringup started the recorder (while it and the nodes
    # start); run 1: while driving, a moment after the k-th command (counted by the witness);
    # run 2: a moment after bringup started the localizer (the nodes importing, initialising).
    # Counted from events, so the moment's phase does not depend on the machine's load.
    delay = float(rng.uniform(0.0, 2.0) if run % 2 == 0 else rng.uniform(0.0, 0.5))
    if run == 2:
        delay = float(rng.uniform(0.0, 0.3))
    after_commands = 0 if run % 2 == 0 else int(rng.integers(2, 10))
    anchor = 'started localizer' if run == 2 else 'started recorder'
    bag = tmp_path / 'bag'
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    cmd = [sys.executable, '-m', 'viewplan_ros.cli.bringup', '--scenario', str(scenario)]
    cmd += ['--record', str(bag), '--seed', '0', '--timeout', '60']
    cmd += ['--log-dir', str(tmp_path / 'logs')]
    witnessed: dict[str, list[bytes]] = defaultdict(list)
    # commands with the planner's own history (its last 10): the system does not wait for the
    # witness, and with a volatile reader a witness the planner discovered late (a loaded
    # machine, the run started sooner) saw 4 of 18 commands, the k-th never before the end
    topics = {
        '/command': (JointState, COMMAND_QOS),
        '/detections': (PointCloud2, RELIABLE_QOS),
        '/pose': (PoseWithCovarianceStamped, LATCHED_QOS),
        '/camera_trigger': (PoseStamped, IMAGE_QOS),
    }
    with private_context(ros_env) as ctx:
        node = rclpy.create_node('integrity_witness', context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        for topic, (cls, qos) in topics.items():
            node.create_subscription(
                cls, topic, lambda raw, t=topic: witnessed[t].append(bytes(raw)), qos, raw=True
            )
        pub = Publisher(node)
        pub.every = {'/integrity_probe': 5}
        pub.pubs = {'/integrity_probe': pub.pubs['/integrity_probe']}
        pub.matched = {'/integrity_probe': False}
        with (
            (tmp_path / 'bringup.out').open('w') as out,
            (tmp_path / 'bringup.err').open('w') as e,
        ):
            proc = subprocess.Popen(cmd, env=ros_env, cwd=tmp_path, stdout=out, stderr=e)
        try:
            start = time.monotonic()
            while proc.poll() is None and not (
                anchor in (tmp_path / 'bringup.err').read_text(errors='replace')
                and len(witnessed['/command']) >= after_commands
            ):
                assert time.monotonic() - start < BRINGUP_EXIT_S, 'no recorder, or no commands'
                pub.step()
                executor.spin_once(timeout_sec=TICK)
            start = time.monotonic()
            while time.monotonic() - start < delay and proc.poll() is None:
                pub.step()
                executor.spin_once(timeout_sec=TICK)
            assert proc.poll() is None, (
                f'bringup ended before the signal ({after_commands} commands +{delay:.2f} s; '
                f'witnessed { {t: len(v) for t, v in witnessed.items()} })'
            )
            before = {t: len(v) for t, v in witnessed.items()}
            pub.signalled = True
            proc.send_signal(sig)
            stopped = time.monotonic()
            while proc.poll() is None and time.monotonic() - stopped < BRINGUP_EXIT_S:
                pub.step()  # the probe goes on (owing nothing) until the recorder has stopped
                executor.spin_once(timeout_sec=TICK)
            assert proc.poll() is not None, (
                f'bringup still running {BRINGUP_EXIT_S} s after signal'
            )
        finally:
            _stop_process(proc)
            executor.shutdown()
            node.destroy_node()

    err = (tmp_path / 'bringup.err').read_text(errors='replace')
    pids = dict(re.findall(r'started (\w+) \(pid (\d+)\)', err))
    assert pids and not [n for n, pid in pids.items() if _alive(int(pid))], (
        f'children still running after bringup ended: {err[-2000:]}'
    )
    if not bag.is_dir():  # acceptable only if the recorder had not subscribed to anything yet
        assert not any(before.values()) and not any(pub.record.owed.values()), err[-2000:]
        print(f'integrity: bringup {signal.Signals(sig).name} at start-up: no bag (before start)')
        return
    content = read_bag(bag)
    for topic, n in before.items():
        in_bag = {raw for _m, raw in content.get(topic, [])}
        missing = [raw for raw in witnessed[topic][:n] if raw not in in_bag]
        assert not missing, (
            f'{topic}: {len(missing)} of {n} witnessed messages missing '
            f'(bag: { {t: len(v) for t, v in content.items()} }; {err[-1500:]})'
        )
    figures = check_bag(bag, pub.record)
    print(
        f'integrity: bringup {signal.Signals(sig).name} {after_commands} commands +{delay:.2f} s: '
        f'{sum(len(v) for v in content.values())} messages on {len(content)} topics in the bag; '
        f'witnessed before the signal {sum(before.values())} ({before}), none missing; '
        f'probe {figures}'
    )
