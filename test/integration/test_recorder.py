"""The rosbag2 recorder over real DDS: recorder process, test-side publisher, signal, read back."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String

from viewplan_ros.ros.node_common import IMAGE_QOS, LATCHED_QOS, RELIABLE_QOS

from ros_harness import private_context

TIMEOUT = 20.0


def _start_recorder(bag: Path, env: dict[str, str], *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, '-m', 'viewplan_ros.nodes.recorder_node', '--output', str(bag), *extra],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait(pred: object, executor: SingleThreadedExecutor, timeout: float = TIMEOUT) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():  # type: ignore[operator]
            return True
        executor.spin_once(timeout_sec=0.05)
    return bool(pred())  # type: ignore[operator]


def _stop(proc: subprocess.Popen[str], sig: int = signal.SIGINT) -> tuple[int, str]:
    proc.send_signal(sig)
    try:
        _out, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        _out, err = proc.communicate()
    return proc.returncode, err


@pytest.fixture
def ros_context(ros_env: dict[str, str]) -> Iterator[rclpy.Context]:
    """A private rclpy context on the test's own domain (set before init)."""
    with private_context(ros_env) as ctx:
        yield ctx


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_recorder_counts_types_and_metadata(
    tmp_path: Path, ros_env: dict[str, str], ros_context: rclpy.Context, sig: int
) -> None:
    """Every message published after the recorder matched (and the latched one before) is in the
    bag with the right type and QoS, and metadata.yaml agrees with the MCAP contents."""
    node = rclpy.create_node('bag_publisher', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    cmd_pub = node.create_publisher(JointState, 'command', RELIABLE_QOS)
    img_pub = node.create_publisher(Image, 'stereo/left/image_raw', IMAGE_QOS)
    pose_pub = node.create_publisher(PoseWithCovarianceStamped, 'pose', LATCHED_QOS)
    extra_pub = node.create_publisher(String, 'extra_topic', RELIABLE_QOS)  # found by discovery
    path_pub = node.create_publisher(PathMsg, 'target_trajectory', LATCHED_QOS)
    latched = PathMsg()
    latched.poses = [PoseStamped() for _ in range(3)]
    path_pub.publish(latched)  # before the recorder exists: must arrive through transient local

    bag = tmp_path / 'bag'
    proc = _start_recorder(bag, ros_env)
    try:
        pubs = (cmd_pub, img_pub, pose_pub, extra_pub, path_pub)
        assert _wait(lambda: all(p.get_subscription_count() >= 1 for p in pubs), executor), (
            'recorder never subscribed to every topic'
        )
        n_cmd, n_img, n_pose, n_extra = 7, 5, 4, 3
        rng = np.random.default_rng(0)
        images = []
        for i in range(max(n_cmd, n_img, n_pose, n_extra)):
            if i < n_cmd:
                cmd_pub.publish(
                    JointState(name=['travel', 'steering', 'pan'], position=[0.1 * i, 0.0, 0.0])
                )
            if i < n_img:
                data = rng.integers(0, 256, (48, 64), dtype=np.uint8)
                images.append(data)
                img = Image(height=48, width=64, encoding='mono8', step=64)
                img.data = data.tobytes()
                img_pub.publish(img)
            if i < n_pose:
                msg = PoseWithCovarianceStamped()
                msg.pose.pose.position.x = float(i)
                pose_pub.publish(msg)
            if i < n_extra:
                extra_pub.publish(String(data=f'extra {i}'))
            executor.spin_once(timeout_sec=0.01)
        for p in pubs:
            assert p.wait_for_all_acked(Duration(seconds=10.0))
        hashes = {
            t: str(node.get_publishers_info_by_topic(t)[0].topic_type_hash)
            for t in ('/command', '/stereo/left/image_raw', '/pose', '/extra_topic')
        }
        time.sleep(0.3)  # acked by the reader's DDS layer; give the callback time to write
        code, err = _stop(proc, sig)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        node.destroy_node()
    assert code == 0, err
    assert (bag / 'metadata.yaml').is_file()
    assert (bag / 'bag.mcap').is_file()

    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts: Counter[str] = Counter()
        poses: list[float] = []
        paths: list[int] = []
        got_images = []
        for conn, _t, raw in reader.messages():
            counts[conn.topic] += 1
            if conn.topic == '/pose':
                poses.append(typestore.deserialize_cdr(raw, conn.msgtype).pose.pose.position.x)
            if conn.topic == '/target_trajectory':
                paths.append(len(typestore.deserialize_cdr(raw, conn.msgtype).poses))
            if conn.topic == '/stereo/left/image_raw':
                m = typestore.deserialize_cdr(raw, conn.msgtype)
                got_images.append(np.asarray(m.data, dtype=np.uint8).reshape(m.height, m.width))
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        digests = {c.topic: c.digest for c in reader.connections}
        meta_count = reader.message_count
    assert types['/command'] == 'sensor_msgs/msg/JointState'
    assert types['/stereo/left/image_raw'] == 'sensor_msgs/msg/Image'
    assert types['/pose'] == 'geometry_msgs/msg/PoseWithCovarianceStamped'
    assert types['/extra_topic'] == 'std_msgs/msg/String'
    for topic, digest in hashes.items():  # the type hash rclpy's type support announces
        assert digests[topic] == digest, topic
    assert counts['/command'] == n_cmd
    assert counts['/stereo/left/image_raw'] == n_img
    assert counts['/extra_topic'] == n_extra
    assert poses == [float(i) for i in range(n_pose)]
    assert paths == [3]  # published once, before the recorder started: latched

    for a, b in zip(images, got_images, strict=True):
        np.testing.assert_array_equal(a, b)
    assert qos['/pose'][0].durability.name == 'TRANSIENT_LOCAL'
    assert qos['/target_trajectory'][0].durability.name == 'TRANSIENT_LOCAL'
    assert qos['/command'][0].durability.name == 'VOLATILE'

    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'mcap'
    assert meta['version'] == 9
    by_topic = {
        t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']
    }
    assert by_topic == dict(counts)
    assert meta['message_count'] == sum(counts.values()) == meta_count
    assert meta['duration']['nanoseconds'] >= 0


def test_recorder_refuses_existing_directory(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """A bag directory that exists already is refused (rosbags never overwrites) with one line."""
    proc = _start_recorder(tmp_path, ros_env)
    _out, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 2
    assert err.strip().startswith('error: ') and 'exists already' in err
    assert len(err.strip().splitlines()) == 1


def test_reliable_subscriptions_keep_all() -> None:
    """Reliable topics are recorded keep-all (an acknowledged message is never dropped from the
    recorder's queue before it is written); best-effort ones keep-last, deep."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from viewplan_ros.nodes.recorder_node import SYSTEM_TOPICS, matching_qos, spec_qos

    assert all(spec_qos(s).history == HistoryPolicy.KEEP_ALL for s in SYSTEM_TOPICS)

    class Info:  # the one field matching_qos reads of a TopicEndpointInfo
        def __init__(self, qos: QoSProfile) -> None:
            self.qos_profile = qos

    reliable = Info(RELIABLE_QOS)
    best_effort = Info(QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert matching_qos([reliable]).history == HistoryPolicy.KEEP_ALL  # type: ignore[list-item]
    mixed = matching_qos([reliable, best_effort])  # type: ignore[list-item]
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT
    assert mixed.history == HistoryPolicy.KEEP_LAST and mixed.depth >= 100
