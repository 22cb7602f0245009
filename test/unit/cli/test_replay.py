"""viewplan-replay on a synthetic bag: a simulated run written with the nodes' own messages."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from sim_nodes import ros_messages as rm
from sim_nodes.render import StereoRenderer
from viewplan_ros.cli import replay
from viewplan_ros.core import ekf, motion
from viewplan_ros.core.scenario import Scenario, load_scenario
from viewplan_ros.perception.detector import Detection
from viewplan_ros.ros import convert as ros_convert
from viewplan_ros.ros import detections as ros_detections

T0 = 10.0
STEPS = 5


def _write_bag(repo: Path, path: Path, seed: int = 4) -> tuple[Scenario, list[int]]:
    """A 5-step run of corridor_8m with images, detections, commands and truth; returns the
    scenario and the number of simulated landmark observations per viewpoint."""
    scenario_file = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    sc = load_scenario(scenario_file)
    rng = np.random.default_rng(seed)
    renderer = StereoRenderer(sc, noise_sigma=sc.noise.sigma_pixel, noise_seed=seed)
    rig, cam, d, T = sc.camera.rig, sc.camera, sc.robot.wheelbase, sc.robot.cycle_time
    typestore = get_typestore(Stores.ROS2_JAZZY)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    writer.set_custom_data('viewplan.scenario_yaml', scenario_file.read_text())
    conns = {
        topic: writer.add_connection(topic, msgtype, typestore=typestore)
        for topic, msgtype in [
            ('/camera_trigger', 'geometry_msgs/msg/PoseStamped'),
            ('/ground_truth', 'geometry_msgs/msg/PoseStamped'),
            ('/command', 'sensor_msgs/msg/JointState'),
            ('/stereo/left/image_raw', 'sensor_msgs/msg/Image'),
            ('/stereo/right/image_raw', 'sensor_msgs/msg/Image'),
            ('/stereo/left/camera_info', 'sensor_msgs/msg/CameraInfo'),
            ('/detections', 'sensor_msgs/msg/PointCloud2'),
            ('/joint_states', 'sensor_msgs/msg/JointState'),
        ]
    }
    clock = [0]

    def put(topic: str, msg: object) -> None:
        clock[0] += 1_000_000
        writer.write(conns[topic], clock[0], serialize_message(msg))

    x = np.array([sc.start.x, sc.start.y, sc.start.theta, 0.0])
    seen = []
    for k in range(STEPS + 1):
        t = T0 + T * k
        put('/camera_trigger', rm.pose_stamped(t, x[0], x[1], float(x[2] + x[3]), cam.height))
        put('/ground_truth', rm.pose_stamped(t, x[0], x[1], float(x[2])))
        put('/joint_states', rm.joint_state(t, 0.0, float(x[3]), 0.0))
        left, right = renderer.render(x, rng)
        put('/stereo/left/camera_info', rm.camera_info(t, 'cam', cam, right=False))
        put('/stereo/left/image_raw', rm.mono8(t, 'cam', left))
        put('/stereo/right/image_raw', rm.mono8(t, 'cam', right))
        dets = []
        for lm in sc.landmarks:
            obs = ekf.simulate_observation(
                x, np.array([lm.x, lm.y]), rig, sc.noise.sigma_pixel, rng,
                image_width=cam.image_width, landmark_id=lm.id,
            )  # fmt: skip
            if obs is not None and np.hypot(lm.x - x[0], lm.y - x[1]) < 4.0:
                dets.append(Detection(lm.id, obs.o, obs.cov, 0.0, 0.0, 0.0, 0.0, 1, 1.0))
        seen.append(len(dets))
        put('/detections', ros_detections.to_pointcloud2(t, dets))
        if k == STEPS:
            break
        u = np.array([1.0, math.radians(2.0) * (-1) ** k, 0.0])
        put('/command', ros_convert.command_message(t, u, T))
        executed = motion.sample_input(u, sc.motion_noise, rng, sc.noise.truncate_sigma)
        x = motion.motion_model(x, executed, d)
    writer.close()
    return sc, seen


@pytest.fixture(scope='module')
def synthetic_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Scenario, list[int]]:
    """The synthetic bag, written once for this module."""
    repo = Path(__file__).resolve().parents[3]
    path = tmp_path_factory.mktemp('replay') / 'bag'
    sc, seen = _write_bag(repo, path)
    return path, sc, seen


def test_replay_recorded_detections(synthetic_bag: tuple[Path, Scenario, list[int]]) -> None:
    """Recorded detections through the localizer library: every viewpoint fused with all its
    observations, the error within 3σ and far below the prediction's 3σ."""
    path, _sc, seen = synthetic_bag
    rec = replay.read_bag(path)  # the scenario comes from the bag's custom_data
    assert len(rec.captures) == STEPS + 1 and len(rec.commands) == STEPS
    rows = replay.replay(rec, 'recorded')
    assert [r.detections for r in rows] == seen
    assert all(r.outcome in ('fused', 'fused_late') for r in rows)
    for r in rows:
        assert r.error_m <= r.sigma3_m, r
        assert r.sigma3_m < r.prior_sigma3_m or r.index == 0
    assert max(r.error_m for r in rows) < 0.05
    assert max(r.prior_sigma3_m for r in rows[1:]) > 0.1  # a 1 m step with 3 deg steering noise
    rep = replay.report(rows)
    assert rep['within_3sigma'] == STEPS + 1
    assert 0.0 < rep['mean_nees_xy'] < 6.0


def test_replay_library_detector_on_images(
    synthetic_bag: tuple[Path, Scenario, list[int]],
) -> None:
    """The detector library on the recorded rendered images finds associated landmarks at most
    viewpoints; the localizer's error against truth stays within its 3σ."""
    path, _sc, _seen = synthetic_bag
    rows = replay.replay(replay.read_bag(path), 'library')
    assert len(rows) == STEPS + 1
    assert sum(r.detections > 0 for r in rows) >= STEPS
    for r in rows:
        assert r.error_m <= max(r.sigma3_m, 0.02), r


def test_replay_cli(
    synthetic_bag: tuple[Path, Scenario, list[int]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The command line prints the table and a JSON report; a non-bag is one error line."""
    path, _sc, _seen = synthetic_bag
    out_json = tmp_path / 'r.json'
    assert replay.main([str(path), '--detections', 'recorded', '--json', str(out_json)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split()[:3] == ['k', 'stamp[s]', 'det']
    data = json.loads(out_json.read_text())
    assert data['viewpoints'] == STEPS + 1 and len(data['per_viewpoint']) == STEPS + 1
    assert replay.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('error: ') and 'not a rosbag2 bag' in err


def test_bag_without_scenario_needs_the_flag(tmp_path: Path, repo: Path) -> None:
    """A bag not written by bringup has no scenario: a clear error unless --scenario is given."""
    path = tmp_path / 'bag'
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conn = w.add_connection(
        '/joint_states', 'sensor_msgs/msg/JointState', typestore=get_typestore(Stores.ROS2_JAZZY)
    )
    w.write(conn, 1, serialize_message(JointState()))
    w.close()
    with pytest.raises(replay.ScenarioError, match='pass --scenario'):
        replay.read_bag(path)
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    assert replay.main([str(path), '--scenario', str(scenario)]) == 2  # no viewpoints in it
