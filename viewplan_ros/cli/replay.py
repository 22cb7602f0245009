"""``viewplan-replay BAG``: re-run the detector and the localizer libraries on a recorded run.

::

    viewplan-replay BAG [--scenario FILE] [--detections {library,recorded}] [--json FILE]

Reads a bag written by ``viewplan-bringup --record`` (or any rosbag2 bag with the topics of
docs/interfaces.md) and replays, viewpoint by viewpoint in capture order:

1. the capture (``camera_trigger`` stamp) anchors the viewpoint in the localizer library
   (:class:`viewplan_ros.estimation.localizer.LocalizerCore`, the one the ``localizer`` node runs);
2. the detections of that viewpoint:

   * ``library`` (default): the detector library (:class:`SegmentDetector`, the
     ``segment_detector`` node's) on the recorded image pair, searching with the *replayed*
     prediction for that viewpoint and the recorded pan joint (``joint_states``), converted to
     the ``detections`` message and back exactly as the nodes do
     (:mod:`viewplan_ros.ros.detections`);
   * ``recorded``: the recorded ``detections`` message of that viewpoint;

3. the recorded ``command`` that left the viewpoint.

For every viewpoint it reports the error of the prediction (prior, Fig. 9's e2) and of the
estimate after its own observation (posterior, e3) against the truth at the capture instant: the
position of ``camera_trigger`` (the true head pose, stamped at the capture) and the heading of
``ground_truth`` interpolated there, with the 3-sigma size and the NEES of the (x, y) error. The
``pose`` the ``localizer`` node published for the same viewpoint is reported beside it, so a
replay with ``--detections recorded`` shows how closely the node's output is reproduced.

The replay is the on-time order of the cycle: it does not reproduce a localizer that published a
prediction before a late detection arrived (the fused result is the same; the retroactive
estimator guarantees it). The scenario comes from the bag's ``custom_data``
(``viewplan.scenario_yaml``, written by bringup) unless ``--scenario`` is given. The detector
uses :class:`DetectorConfig`'s defaults with the scenario's pixel noise; the node's parameter
file is not read.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from viewplan_ros.core.errors import ScenarioError, ViewplanError
from viewplan_ros.core.scenario import Scenario, load_scenario, parse_scenario
from viewplan_ros.core.types import FloatArray


@dataclass
class Recording:
    """The parts of a bag the replay needs (times in seconds, simulated)."""

    scenario: Scenario
    captures: list[tuple[float, float, float, float]] = field(default_factory=list)  # t x y yaw
    truth_t: list[float] = field(default_factory=list)
    truth_xyt: list[tuple[float, float, float]] = field(default_factory=list)
    commands: list[tuple[float, FloatArray]] = field(default_factory=list)
    images: dict[int, dict[str, NDArray[np.uint8]]] = field(default_factory=dict)  # stamp ns
    principal: dict[str, tuple[float, float]] = field(default_factory=dict)  # side -> (cx, cy)
    detections: dict[int, list[Any]] = field(default_factory=dict)  # stamp ns -> RosDetection
    pan_t: list[float] = field(default_factory=list)
    pan_v: list[float] = field(default_factory=list)
    poses: dict[int, tuple[FloatArray, FloatArray]] = field(default_factory=dict)  # last per stamp

    def heading_at(self, t: float) -> float:
        """True heading at ``t`` (linear between ``ground_truth`` samples, unwrapped)."""
        if not self.truth_t:
            return math.nan
        yaw = np.unwrap([v[2] for v in self.truth_xyt])
        return float(np.interp(t, self.truth_t, yaw))

    def pan_at(self, t: float, fallback: float) -> float:
        """The pan joint at ``t`` (linear between readings); ``fallback`` without readings."""
        if not self.pan_t:
            return fallback
        k = bisect.bisect_left(self.pan_t, t)
        if k == 0 or k >= len(self.pan_t):
            return self.pan_v[min(k, len(self.pan_v) - 1)]
        return float(np.interp(t, self.pan_t[k - 1 : k + 1], self.pan_v[k - 1 : k + 1]))


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def bag_scenario(bag: Path) -> Scenario:
    """The scenario stored in a bringup bag's metadata (``custom_data``)."""
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text(encoding='utf-8'))
    custom = meta['rosbag2_bagfile_information'].get('custom_data') or {}
    text = custom.get('viewplan.scenario_yaml')
    if not text:
        raise ScenarioError(
            str(bag),
            'custom_data',
            'the bag holds no scenario (not from bringup): pass --scenario',
        )
    return parse_scenario(yaml.safe_load(text), custom.get('viewplan.scenario_path', str(bag)))


def read_bag(bag: str | Path, scenario: Scenario | None = None) -> Recording:
    """Read a recorded run (messages deserialised with rclpy's own type support)."""
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader

    from viewplan_ros.estimation.localizer import RosDetection
    from viewplan_ros.nodes.recorder_node import message_class
    from viewplan_ros.ros import convert as ros_convert
    from viewplan_ros.ros import detections as ros_detections

    bag = Path(bag)
    rec = Recording(scenario if scenario is not None else bag_scenario(bag))
    wanted = {
        'camera_trigger',
        'ground_truth',
        'command',
        'stereo/left/image_raw',
        'stereo/right/image_raw',
        'stereo/left/camera_info',
        'stereo/right/camera_info',
        'detections',
        'joint_states',
        'pose',
    }
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.lstrip('/').split('/', 1)[-1] in wanted
                 or c.topic.lstrip('/') in wanted]  # fmt: skip
        classes = {c.msgtype: message_class(c.msgtype) for c in conns}
        for conn, _t, raw in reader.messages(connections=conns):
            msg = deserialize_message(bytes(raw), classes[conn.msgtype])
            topic = conn.topic
            if topic.endswith('camera_trigger'):
                p = msg.pose
                yaw = ros_convert.quaternion_yaw(p.orientation)
                rec.captures.append(
                    (ros_convert.from_time(msg.header.stamp), p.position.x, p.position.y, yaw)
                )
            elif topic.endswith('ground_truth'):
                p = msg.pose
                rec.truth_t.append(ros_convert.from_time(msg.header.stamp))
                rec.truth_xyt.append(
                    (p.position.x, p.position.y, ros_convert.quaternion_yaw(p.orientation))
                )
            elif topic.endswith('command'):
                parsed = ros_convert.parse_command(msg)
                if not isinstance(parsed, str):
                    rec.commands.append(parsed)
            elif topic.endswith('image_raw'):
                side = 'left' if '/left/' in topic else 'right'
                img = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)
                rec.images.setdefault(_ns(msg.header.stamp), {})[side] = img[:, : msg.width]
            elif topic.endswith('camera_info'):
                side = 'left' if '/left/' in topic else 'right'
                rec.principal[side] = (float(msg.k[2]), float(msg.k[5]))
            elif topic.endswith('detections'):
                stamp, rows = ros_detections.from_pointcloud2(msg)
                rec.detections[_ns(msg.header.stamp)] = [
                    RosDetection(r.landmark_id, np.array([r.x, r.y]), np.asarray(r.cov))
                    for r in rows
                ]
            elif topic.endswith('joint_states'):
                names = list(msg.name)
                if 'pan' in names and names.index('pan') < len(msg.position):
                    rec.pan_t.append(ros_convert.from_time(msg.header.stamp))
                    rec.pan_v.append(float(msg.position[names.index('pan')]))
            elif topic.endswith('pose'):
                pose = ros_convert.parse_pose(msg)
                if not isinstance(pose, str):
                    rec.poses[_ns(msg.header.stamp)] = (pose[1], pose[2])
    rec.captures.sort()
    order = np.argsort(rec.truth_t, kind='stable')
    rec.truth_t = [rec.truth_t[i] for i in order]
    rec.truth_xyt = [rec.truth_xyt[i] for i in order]
    order = np.argsort(rec.pan_t, kind='stable')
    rec.pan_t = [rec.pan_t[i] for i in order]
    rec.pan_v = [rec.pan_v[i] for i in order]
    rec.commands.sort(key=lambda c: c[0])
    return rec


@dataclass(frozen=True)
class ViewpointError:
    """Estimation error at one viewpoint (m, deg; NEES of the (x, y) error, 2 dof)."""

    index: int
    stamp: float
    detections: int
    outcome: str
    prior_error_m: float
    prior_sigma3_m: float
    error_m: float
    error_x_m: float
    error_y_m: float
    heading_error_deg: float
    sigma3_m: float
    nees_xy: float
    node_error_m: float | None  # the localizer node's published pose for this viewpoint


def _nees(err: FloatArray, cov: FloatArray) -> float:
    try:
        return float(err @ np.linalg.solve(cov, err))
    except np.linalg.LinAlgError:
        return math.nan


def _sigma3(cov: FloatArray) -> float:
    from viewplan_ros.core.motion import ellipse_axes

    return ellipse_axes(np.asarray(cov)[:2, :2])[0]


@dataclass(frozen=True)
class ViewpointState:
    """The replayed localizer at one viewpoint: prediction (e2) and estimate after its own
    observation (e3), ``[x, y, theta, phi]`` and 4x4 covariances."""

    stamp: float
    prior_x: FloatArray
    prior_cov: FloatArray
    x: FloatArray
    cov: FloatArray


def replay(
    rec: Recording, detections: str = 'library', states: list[ViewpointState] | None = None
) -> list[ViewpointError]:
    """Replay the run; one :class:`ViewpointError` per captured viewpoint (see module text).

    ``states``, if given, receives the :class:`ViewpointState` of every viewpoint.
    """
    from viewplan_ros.estimation.localizer import LocalizerCore, RosDetection
    from viewplan_ros.ros import detections as ros_detections

    sc = rec.scenario
    core = LocalizerCore(sc)
    detector = None
    geometry = None
    if detections == 'library':
        from viewplan_ros.perception.detector import DetectorConfig, SegmentDetector
        from viewplan_ros.perception.segments import ImageGeometry

        detector = SegmentDetector.from_scenario(
            sc, DetectorConfig(sigma_pixel=float(sc.noise.sigma_pixel))
        )
        cam = sc.camera
        g = ImageGeometry.centred(cam.image_width, cam.image_height, cam.height)
        left, right = rec.principal.get('left'), rec.principal.get('right')
        geometry = ImageGeometry(
            cx_left=left[0] if left else g.cx_left,
            cx_right=right[0] if right else g.cx_right,
            cy=left[1] if left else g.cy,
            width=g.width,
            height=g.height,
            camera_height=g.camera_height,
        )
    tol = 0.25 * sc.robot.cycle_time
    out: list[ViewpointError] = []
    pan_sum = 0.0
    used_commands: set[int] = set()
    for index, (t, tx, ty, _head) in enumerate(rec.captures):
        if hasattr(core, 'on_capture'):
            core.on_capture(t)
        else:  # pragma: no cover - an older LocalizerCore without capture anchoring
            core._ensure(t)
        est = core.estimator
        assert est is not None
        view = est.find(t)
        if view is None:
            break  # the capture matches no predicted viewpoint: the replay cannot go on
        prior_x, prior_cov = view.prior_x.copy(), view.prior_cov.copy()
        key = int(round(t * 1e9))
        batch: list[Any] = []
        if detector is not None:
            pair = rec.images.get(key)
            if pair is not None and 'left' in pair and 'right' in pair:
                x = prior_x.copy()
                x[3] = rec.pan_at(t, pan_sum)
                cov = prior_cov.copy()
                result = detector.detect(pair['left'], pair['right'], x, cov, geometry)
                _stamp, rows = ros_detections.from_pointcloud2(
                    ros_detections.to_pointcloud2(t, result.detections)
                )
                batch = [
                    RosDetection(r.landmark_id, np.array([r.x, r.y]), np.asarray(r.cov))
                    for r in rows
                ]
            outcome = core.on_detections(t, batch) if pair is not None else 'no_images'
        else:
            found = rec.detections.get(key)
            if found is None:  # stamps may differ by rounding: nearest within the tolerance
                near = min(rec.detections, key=lambda k: abs(k - key), default=None)
                if near is not None and abs(near - key) * 1e-9 <= tol:
                    found = rec.detections[near]
            batch = found or []
            outcome = core.on_detections(t, batch) if found is not None else 'no_detections'
        view = est.find(t)
        assert view is not None
        if states is not None:
            states.append(ViewpointState(t, prior_x, prior_cov, view.x.copy(), view.cov.copy()))
        truth = np.array([tx, ty])
        theta = rec.heading_at(t)
        err = view.x[:2] - truth
        prior_err = prior_x[:2] - truth
        node = rec.poses.get(key)
        if node is None and rec.poses:
            near = min(rec.poses, key=lambda k: abs(k - key))
            node = rec.poses[near] if abs(near - key) * 1e-9 <= tol else None
        out.append(
            ViewpointError(
                index=index,
                stamp=t,
                detections=sum(1 for d in batch if d.landmark_id >= 0),
                outcome=outcome,
                prior_error_m=float(np.hypot(*prior_err)),
                prior_sigma3_m=_sigma3(prior_cov),
                error_m=float(np.hypot(*err)),
                error_x_m=float(err[0]),
                error_y_m=float(err[1]),
                heading_error_deg=math.degrees(float(view.x[2]) - theta),
                sigma3_m=_sigma3(view.cov),
                nees_xy=_nees(err, view.cov[:2, :2]),
                node_error_m=None if node is None else float(np.hypot(*(node[0][:2] - truth))),
            )
        )
        cmd = next(
            (
                (i, c)
                for i, c in enumerate(rec.commands)
                if i not in used_commands and abs(c[0] - t) <= tol
            ),
            None,
        )
        if cmd is None:
            continue
        used_commands.add(cmd[0])
        stamp, u = cmd[1]
        core.on_command(stamp, u)
        pan_sum += float(u[2])
    return out


def report(rows: Sequence[ViewpointError]) -> dict[str, object]:
    """Means and maxima over the viewpoints (the JSON of ``--json``)."""
    errs = [r.error_m for r in rows]
    nees = [r.nees_xy for r in rows if math.isfinite(r.nees_xy)]
    return {
        'viewpoints': len(rows),
        'mean_error_m': float(np.mean(errs)) if errs else None,
        'max_error_m': float(np.max(errs)) if errs else None,
        'mean_nees_xy': float(np.mean(nees)) if nees else None,
        'within_3sigma': int(sum(r.error_m <= r.sigma3_m for r in rows)),
        'detections': int(sum(r.detections for r in rows)),
        'per_viewpoint': [asdict(r) for r in rows],
    }


def _table(rows: Sequence[ViewpointError]) -> str:
    head = (
        '  k   stamp[s]  det  outcome      prior_err  prior_3σ  err[m]  3σ[m]  dθ[deg]  '
        'NEES  node_err'
    )
    lines = [head]
    for r in rows:
        node = '      -' if r.node_error_m is None else f'{r.node_error_m:7.3f}'
        lines.append(
            f'{r.index:3d} {r.stamp:10.3f} {r.detections:4d}  {r.outcome:<12s} '
            f'{r.prior_error_m:9.3f} {r.prior_sigma3_m:9.3f} {r.error_m:7.3f} {r.sigma3_m:6.3f} '
            f'{r.heading_error_deg:8.2f} {r.nees_xy:5.2f}  {node}'
        )
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Replay a bag and print the per-viewpoint error table; exit 2 on bad input."""
    p = argparse.ArgumentParser(prog='viewplan-replay', description=__doc__.splitlines()[0])
    p.add_argument('bag', help='rosbag2 directory recorded by viewplan-bringup --record')
    p.add_argument('--scenario', help='scenario YAML (default: the one stored in the bag)')
    p.add_argument(
        '--detections',
        choices=('library', 'recorded'),
        default='library',
        help='re-detect on the images (library, default) or use the recorded detections',
    )
    p.add_argument('--json', metavar='FILE', help='write the report here')
    opts = p.parse_args(argv)
    bag = Path(opts.bag)
    if not (bag / 'metadata.yaml').is_file():
        print(f'error: {bag}: not a rosbag2 bag (no metadata.yaml)', file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(opts.scenario) if opts.scenario else None
        rec = read_bag(bag, scenario)
    except ViewplanError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if not rec.captures:
        print(f'error: {bag}: no camera_trigger messages (no viewpoints)', file=sys.stderr)
        return 2
    rows = replay(rec, opts.detections)
    print(_table(rows))
    summary = report(rows)
    brief = {k: v for k, v in summary.items() if k != 'per_viewpoint'}
    print(json.dumps(brief, indent=2))
    if opts.json:
        Path(opts.json).write_text(json.dumps(summary, indent=2) + '\n', encoding='utf-8')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
