"""``segment_detector``: the landmark detector of section 4 as a ROS 2 node.

Subscribes

* ``stereo/left/image_raw``, ``stereo/right/image_raw`` (sensor_msgs/Image, mono8): paired here
  by identical header stamp (no message_filters);
* ``stereo/left/camera_info``, ``stereo/right/camera_info``: the principal points (``K[2]``,
  ``K[5]``); without them the centre of the image is used;
* ``pose`` (geometry_msgs/PoseWithCovarianceStamped, transient local, from the localizer): the
  predicted pose ``[x, y, theta]`` and its covariance for the viewpoint whose images arrive;
* ``joint_states`` (sensor_msgs/JointState, from base_sim): the pan angle ``phi``.

Publishes ``detections`` (sensor_msgs/PointCloud2, see :mod:`viewplan_ros.ros.detections`) stamped
with the images' capture stamp, and ``diagnostics``.

Which prediction goes with which pair (the rule): the localizer stamps the pose for viewpoint k
with that viewpoint's capture time, and publishes it before the images of k arrive (or, when it
waited for late detections, soon after). A pair stamped ``t`` therefore takes, among the poses
received, the one whose stamp is closest to ``t`` and within ``pose_stamp_tolerance`` (a quarter
cycle by default, the localizer's own matching tolerance); a re-published pose with the same
stamp replaces the earlier one. A pair with no such pose waits up to ``pose_wait`` seconds (wall
clock, so a paused simulation does not expire it) and is then dropped and counted
(``no_prediction``): searching with the prediction of another viewpoint would associate the wrong
segments.

The pan angle: ``base_link`` is the front wheel (the pan axis) and ``stereo_camera`` the head after
pan, so the base pose on ``pose`` has no room for ``phi`` (its yaw is the body heading theta). The
pan joint of ``joint_states`` (the head's encoder, ``pan_joint``) is what the head actually did,
interpolated at the capture stamp (a pair waits for a reading at or after its capture, so a pan
moving on is never held at an older reading; only a pair that waited ``pose_wait`` in vain takes
the nearest reading within ``pan_stamp_tolerance``, counted ``pan_unbracketed``); its variance is
``sigma_pan_deg``^2 (0: the reading is exact, as the paper's sigma_psi = 0), uncorrelated with the
pose. ``pan_joint: ''`` means a fixed head, ``phi = 0``.

Bad input (an image of the wrong encoding or size, one that never gets its partner, a pair with
no prediction or no pan reading, a detector failure) is counted and logged, never fatal.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from numpy.typing import NDArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from viewplan_ros.core.errors import ParameterError
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.perception.detector import (
    CHI2_3SIGMA_2DOF,
    CHI2_3SIGMA_3DOF,
    DetectorConfig,
    SegmentDetector,
)
from viewplan_ros.perception.matching import MatchParams
from viewplan_ros.perception.segments import ExtractionParams, ImageGeometry
from viewplan_ros.ros import contract
from viewplan_ros.ros import convert as ros_convert
from viewplan_ros.ros import detections as ros_detections
from viewplan_ros.ros.node_common import (
    IMAGE_QOS,
    LATCHED_READER_QOS,
    RELIABLE_QOS,
    TELEMETRY_QOS,
    Param,
    declare_parameters,
    diagnostic_array,
    run_node,
)

# A pan reading this close to a capture stamp is at the capture (seconds as float vs nanoseconds).
_SAME_STAMP = 1e-6

# camera_info: the latest matters, and a late joiner should still get one.
CAMERA_INFO_QOS = IMAGE_QOS

_PARAMS = (
    Param('scenario', '', 'scenario file: the map (landmarks, obstacles), camera and noise'),
    Param('pan_joint', 'pan', "pan joint in joint_states; '' for a fixed head (phi = 0)"),
    Param('sigma_pan_deg', 0.0, 'standard deviation of the pan reading [deg]', 0.0, 30.0),
    Param(
        'sigma_pixel',
        -1.0,
        'pixel error of Eq. (6) [px]; negative: the scenario noise.sigma_pixel',
        -1.0,
        20.0,
    ),
    Param(
        'pose_stamp_tolerance',
        0.75,
        'largest |pose stamp - image stamp| for the pose to be that viewpoint prediction [s]',
        0.0,
        60.0,
    ),
    Param(
        'pan_stamp_tolerance', 0.5, 'largest gap to a pan reading at the capture [s]', 0.0, 60.0
    ),
    Param('pose_wait', 2.0, 'wall time a pair waits for its predicted pose [s]', 0.0, 600.0),
    Param('pair_timeout', 2.0, 'wall time an image waits for its partner [s]', 0.0, 600.0),
    Param('region_sigma', 3.0, 'half width of the search region [sigma] (Eq. 14)', 0.5, 10.0),
    Param('edge_threshold', 20.0, 'smallest edge contrast [grey levels]', 1.0, 255.0),
    Param('min_length', 12, 'shortest vertical segment [px]', 3, 1000),
    Param('max_gap', 8, 'rows a segment may miss and stay one segment [px]', 0, 100),
    Param('max_slope', 0.1, 'largest |du/dv| of a vertical segment', 0.0, 1.0),
    Param('row_step', 2, 'examine every n-th image row (1: all; 2: half the work)', 1, 8),
    Param('min_similarity', 0.85, 'smallest stereo similarity of a match (0..1)', 0.0, 1.0),
    Param('gate_chi2', CHI2_3SIGMA_2DOF, 'candidate gate, chi-square 2 dof', 0.1, 1000.0),
    Param('pair_gate_chi2', CHI2_3SIGMA_3DOF, 'implied-pose gate, chi-square 3 dof', 0.1, 1000.0),
    Param('extent_tolerance_px', 4.0, 'segment ends vs landmark z range [px]', 0.0, 200.0),
    Param('min_coverage', 0.6, 'fraction of the landmark length a segment covers', 0.0, 1.0),
    Param('check_occlusion', True, 'skip landmarks hidden behind obstacles at the prediction'),
    Param('max_range', 8.0, 'landmarks farther than this are not reported [m]', 0.5, 100.0),
    Param(
        'corner_margin_deg',
        8.0,
        'corner landmarks seen this close to edge-on (or by one camera) are not reported [deg]',
        0.0,
        45.0,
    ),
    Param('diagnostics_period', 1.0, 'wall time between diagnostics [s]', 0.05, 3600.0),
)
# The detector is built from these once, at start-up: all read-only, so that `ros2 param set`
# is refused with that reason instead of succeeding and changing nothing.
PARAMS = tuple(dataclasses.replace(p, read_only=True) for p in _PARAMS)


@dataclass(frozen=True)
class DetectorParams:
    """The node's parameters, read once."""

    scenario: str
    pan_joint: str
    sigma_pan_deg: float
    sigma_pixel: float
    pose_stamp_tolerance: float
    pan_stamp_tolerance: float
    pose_wait: float
    pair_timeout: float
    region_sigma: float
    edge_threshold: float
    min_length: int
    max_gap: int
    max_slope: float
    row_step: int
    min_similarity: float
    gate_chi2: float
    pair_gate_chi2: float
    extent_tolerance_px: float
    min_coverage: float
    check_occlusion: bool
    max_range: float
    corner_margin_deg: float
    diagnostics_period: float


def detector_config(p: DetectorParams, scenario_sigma_pixel: float) -> DetectorConfig:
    """The detector's configuration from the node's parameters (a negative ``sigma_pixel``:
    the scenario's ``noise.sigma_pixel``)."""
    sigma_pixel = p.sigma_pixel if p.sigma_pixel >= 0.0 else scenario_sigma_pixel
    return DetectorConfig(
        extraction=ExtractionParams(
            edge_threshold=p.edge_threshold,
            min_length=p.min_length,
            max_gap=p.max_gap,
            max_slope=p.max_slope,
            row_step=p.row_step,
        ),
        matching=MatchParams(min_similarity=p.min_similarity),
        region_sigma=p.region_sigma,
        sigma_pixel=float(sigma_pixel),
        gate_chi2=p.gate_chi2,
        pair_gate_chi2=p.pair_gate_chi2,
        extent_tolerance_px=p.extent_tolerance_px,
        min_coverage=p.min_coverage,
        check_occlusion=p.check_occlusion,
        max_range=p.max_range,
        corner_margin_deg=p.corner_margin_deg,
    )


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def decode_mono8(msg: Image) -> NDArray[np.uint8] | str:
    """The image as an (H, W) uint8 array, or the reason it cannot be read."""
    if msg.encoding.lower() not in ('mono8', '8uc1'):
        return f'encoding {msg.encoding!r} (expected mono8)'
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        return f'size {w}x{h}'
    if step < w:
        return f'step {step} < width {w}'
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if data.size != step * h:
        return f'{data.size} bytes for {h} rows of step {step}'
    img = data.reshape(h, step)[:, :w]
    return np.ascontiguousarray(img)


def camera_info_problem(msg: CameraInfo, width: int, height: int) -> str:
    """Why a rectified ``camera_info`` cannot be used for a ``width`` x ``height`` camera, or
    ``''``: K must be finite with positive focal lengths and the principal point inside the
    image; a size, when given (non-zero), must be the scenario's."""
    k = list(msg.k)
    if len(k) != 9 or not all(math.isfinite(v) for v in k):
        return f'K {k} is not 9 finite numbers'
    if k[0] <= 0.0 or k[4] <= 0.0:
        return f'focal lengths K[0] = {k[0]}, K[4] = {k[4]} must be > 0'
    if not (0.0 <= k[2] <= width and 0.0 <= k[5] <= height):
        return f'principal point ({k[2]}, {k[5]}) outside the {width}x{height} image'
    if (msg.width or msg.height) and (msg.width, msg.height) != (width, height):
        return f'size {msg.width}x{msg.height}, the scenario camera is {width}x{height}'
    if not all(math.isfinite(v) for v in msg.p):
        return 'P is not finite'
    return ''


class SegmentDetectorNode(Node):
    """Pairs stereo images, looks up the prediction, runs the detector, publishes detections."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('segment_detector', **kwargs)
        self.params = declare_parameters(self, PARAMS, DetectorParams)
        p = self.params
        if not p.scenario:
            raise ParameterError('parameter scenario: a scenario file is required')
        self.scenario = load_scenario(p.scenario)
        cam = self.scenario.camera
        config = detector_config(p, self.scenario.noise.sigma_pixel)
        self.detector = SegmentDetector.from_scenario(self.scenario, config)
        self.size = (int(cam.image_height), int(cam.image_width))

        self.images: dict[int, dict[str, Any]] = {}  # stamp ns -> side -> (array, wall time)
        self._paired: deque[int] = deque(maxlen=256)  # stamps of the pairs already formed
        self.pending: list[tuple[int, Any, NDArray[np.uint8], NDArray[np.uint8], float]] = []
        self.poses: deque[tuple[float, NDArray[np.float64], NDArray[np.float64]]] = deque(
            maxlen=32
        )
        self.pan_t: list[float] = []
        self.pan_v: list[float] = []
        self.info: dict[str, CameraInfo] = {}
        self.counters: dict[str, Any] = {
            'pairs_processed': 0,
            'segments_found': 0,
            'detections': 0,
            'associations': 0,
            'rejections': 0,
            'unpaired': 0,
            'no_prediction': 0,
            'no_pan': 0,
            'pan_unbracketed': 0,
            'bad_image': 0,
            'duplicate_image': 0,
            'bad_pose': 0,
            'bad_camera_info': 0,
            'camera_info_mismatch': 0,
            'bad_joint_states': 0,
            'no_pan_joint': 0,
            'errors': 0,
            'last_mode': '',
            'last_detect_ms': 0.0,
            'last_stamp': '',
        }
        self._warned: set[str] = set()

        self.det_pub = self.create_publisher(PointCloud2, contract.DETECTIONS, RELIABLE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, TELEMETRY_QOS)
        self.create_subscription(
            Image, contract.LEFT_IMAGE, lambda m: self._on_image('left', m), IMAGE_QOS
        )
        self.create_subscription(
            Image, contract.RIGHT_IMAGE, lambda m: self._on_image('right', m), IMAGE_QOS
        )
        self.create_subscription(
            CameraInfo,
            contract.LEFT_CAMERA_INFO,
            lambda m: self._on_info('left', m),
            CAMERA_INFO_QOS,
        )
        self.create_subscription(
            CameraInfo,
            contract.RIGHT_CAMERA_INFO,
            lambda m: self._on_info('right', m),
            CAMERA_INFO_QOS,
        )
        self.create_subscription(
            PoseWithCovarianceStamped, contract.POSE, self._on_pose, LATCHED_READER_QOS
        )
        if p.pan_joint:
            self.create_subscription(
                JointState, contract.JOINT_STATES, self._on_joints, TELEMETRY_QOS
            )
        # Wall-clock timers: housekeeping must go on when simulated time stands still.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.05, self._housekeeping, clock=steady)
        self.create_timer(p.diagnostics_period, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f'segment_detector on {self.scenario.name}: {len(self.scenario.landmarks)} landmarks'
        )

    # --- inputs -------------------------------------------------------------------------------

    def _warn(self, key: str, text: str) -> None:
        """Log a problem: the first time as a warning, later ones at debug level."""
        if key in self._warned:
            self.get_logger().debug(text)
        else:
            self._warned.add(key)
            self.get_logger().warning(text + ' (further ones are counted in diagnostics)')

    def _on_image(self, side: str, msg: Image) -> None:
        img = decode_mono8(msg)
        if isinstance(img, str):
            self.counters['bad_image'] += 1
            self._warn('bad_image', f'{side} image ignored: {img}')
            return
        if img.shape != self.size:
            self.counters['bad_image'] += 1
            self._warn(
                'bad_size',
                f'{side} image ignored: {img.shape[1]}x{img.shape[0]}, the scenario camera is '
                f'{self.size[1]}x{self.size[0]}',
            )
            return
        key = _stamp_ns(msg)
        slot = self.images.get(key, {})
        if key in self._paired or side in slot:
            self.counters['duplicate_image'] += 1
            self._warn('duplicate', f'{side} image stamped {key * 1e-9:.3f} s again: ignored')
            return
        self.images[key] = slot
        slot[side] = (img, time.monotonic(), msg.header.stamp)
        if 'left' in slot and 'right' in slot:
            del self.images[key]
            self._paired.append(key)
            left, _, stamp = slot['left']
            right = slot['right'][0]
            self.pending.append((key, stamp, left, right, time.monotonic()))
            self._drain()

    def _on_info(self, side: str, msg: CameraInfo) -> None:
        problem = camera_info_problem(msg, self.scenario.camera.image_width,
                                      self.scenario.camera.image_height)  # fmt: skip
        if problem:
            self.counters['bad_camera_info'] += 1
            self._warn('bad_info', f'{side} camera_info ignored: {problem}')
            return
        f = float(self.scenario.camera.focal_length_px)
        if abs(msg.k[0] - f) > 1e-3 * f:
            self.counters['camera_info_mismatch'] += 1
            self._warn(
                'info_mismatch',
                f'{side} camera_info focal length {msg.k[0]} differs from the scenario {f}; '
                'using the scenario',
            )
        self.info[side] = msg

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        parsed = ros_convert.parse_pose(msg)
        if isinstance(parsed, str):
            self.counters['bad_pose'] += 1
            self._warn('bad_pose', f'pose ignored: {parsed}')
            return
        stamp, xyt, cov3 = parsed
        # A re-published estimate for the same viewpoint replaces the earlier one.
        for i in range(len(self.poses) - 1, -1, -1):
            if self.poses[i][0] == stamp:
                del self.poses[i]
        self.poses.append((stamp, xyt, cov3))
        self._drain()

    def _on_joints(self, msg: JointState) -> None:
        names = list(msg.name)
        if self.params.pan_joint not in names:
            self.counters['no_pan_joint'] += 1  # another joint group, perhaps: not an error
            return
        i = names.index(self.params.pan_joint)
        problem = ''
        if len(msg.position) != len(names):
            problem = f'{len(names)} names but {len(msg.position)} positions'
        elif names.count(self.params.pan_joint) > 1:
            problem = f'joint {self.params.pan_joint} repeated'
        elif not math.isfinite(msg.position[i]):
            problem = f'non-finite {self.params.pan_joint} {msg.position[i]}'
        if problem:
            self.counters['bad_joint_states'] += 1
            self._warn('bad_joints', f'joint_states ignored: {problem}')
            return
        t = ros_convert.from_time(msg.header.stamp)
        k = bisect.bisect_left(self.pan_t, t)
        if k < len(self.pan_t) and self.pan_t[k] == t:
            self.pan_v[k] = float(msg.position[i])
        else:
            self.pan_t.insert(k, t)
            self.pan_v.insert(k, float(msg.position[i]))
        if len(self.pan_t) > 2000:
            del self.pan_t[:1000]
            del self.pan_v[:1000]
        self._drain()

    # --- lookups ------------------------------------------------------------------------------

    def pose_for(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The prediction for a capture at ``t``: nearest stamp within the tolerance."""
        best = None
        for stamp, xyt, cov3 in self.poses:
            gap = abs(stamp - t)
            if gap <= self.params.pose_stamp_tolerance and (best is None or gap <= best[0]):
                best = (gap, xyt, cov3)
        return None if best is None else (best[1], best[2])

    def pan_at(self, t: float, bracketed: bool = True) -> float | None:
        """The pan joint at ``t`` (linear between readings), or None if none is close; with
        ``bracketed``, None too unless a reading at or after ``t`` has come."""
        if not self.params.pan_joint:
            return 0.0
        ts, vs = self.pan_t, self.pan_v
        if not ts:
            return None
        k = bisect.bisect_left(ts, t - _SAME_STAMP)
        tol = self.params.pan_stamp_tolerance
        if k < len(ts) and abs(ts[k] - t) <= _SAME_STAMP:
            return vs[k]  # a reading at the capture itself (base_sim publishes one)
        if 0 < k < len(ts):
            t0, t1 = ts[k - 1], ts[k]
            if t1 - t0 <= 2.0 * tol + 1e-9:
                w = (t - t0) / (t1 - t0)
                return (1.0 - w) * vs[k - 1] + w * vs[k]
        if bracketed and k == len(ts):
            return None  # the pan may have moved on since the newest reading: wait for one
        near = min((abs(ts[j] - t), j) for j in (k - 1, k) if 0 <= j < len(ts))
        return vs[near[1]] if near[0] <= tol else None

    def geometry(self) -> ImageGeometry:
        """Principal points from camera_info, else the image centre."""
        cam = self.scenario.camera
        g = ImageGeometry.centred(cam.image_width, cam.image_height, cam.height)
        left, right = self.info.get('left'), self.info.get('right')
        return ImageGeometry(
            cx_left=float(left.k[2]) if left else g.cx_left,
            cx_right=float(right.k[2]) if right else g.cx_right,
            cy=float(left.k[5]) if left else g.cy,
            width=g.width,
            height=g.height,
            camera_height=g.camera_height,
        )

    # --- processing ---------------------------------------------------------------------------

    def _drain(self) -> None:
        """Process every pending pair whose prediction and pan are known."""
        still: list[tuple[int, Any, NDArray[np.uint8], NDArray[np.uint8], float]] = []
        for item in sorted(self.pending, key=lambda it: it[0]):
            t = item[0] * 1e-9
            pose = self.pose_for(t)
            pan = self.pan_at(t)
            if pose is None or pan is None:
                still.append(item)
                continue
            self._process(item, pose, pan)
        self.pending = still

    def _process(
        self,
        item: tuple[int, Any, NDArray[np.uint8], NDArray[np.uint8], float],
        pose: tuple[NDArray[np.float64], NDArray[np.float64]],
        pan: float,
    ) -> None:
        _, stamp, left, right, _ = item
        xyt, cov3 = pose
        x = np.array([xyt[0], xyt[1], xyt[2], pan])
        cov = np.zeros((4, 4))
        cov[:3, :3] = cov3
        cov[3, 3] = math.radians(self.params.sigma_pan_deg) ** 2
        t0 = time.perf_counter()
        try:
            result = self.detector.detect(left, right, x, cov, self.geometry())
            msg = ros_detections.to_pointcloud2(stamp, result.detections)
        except Exception as exc:  # noqa: BLE001 -- a bad frame must never stop the node
            self.counters['errors'] += 1
            when = f'{stamp.sec}.{stamp.nanosec:09d}'
            self._warn('errors', f'detector failed on the pair at {when}: {exc!r}')
            return
        c = self.counters
        c['last_detect_ms'] = round((time.perf_counter() - t0) * 1e3, 3)
        c['pairs_processed'] += 1
        c['segments_found'] += result.segments_left + result.segments_right
        c['detections'] += len(result.detections)
        c['associations'] += len(result.associated)
        c['rejections'] += result.rejected_gate + result.rejected_extent + result.rejected_pairs
        c['last_mode'] = result.mode
        c['last_stamp'] = f'{stamp.sec}.{stamp.nanosec:09d}'
        self.det_pub.publish(msg)
        # after every pair too, so the last diagnostics count every pair (bringup's summary)
        self._publish_diagnostics()

    def _housekeeping(self) -> None:
        """Expire images without partner and pairs without prediction (wall clock)."""
        now = time.monotonic()
        for key in list(self.images):
            slot = self.images[key]
            arrived = min(v[1] for v in slot.values())
            if now - arrived > self.params.pair_timeout:
                del self.images[key]
                self.counters['unpaired'] += 1
                side = next(iter(slot))
                self._warn('unpaired', f'{side} image stamped {key * 1e-9:.3f} s has no partner')
        keep = []
        for item in self.pending:
            if now - item[4] > self.params.pose_wait:
                t = item[0] * 1e-9
                pose, pan = self.pose_for(t), self.pan_at(t, bracketed=False)
                if pose is not None and pan is not None:
                    self.counters['pan_unbracketed'] += 1
                    self._warn('unbracketed', f'pair stamped {t:.3f} s: no pan reading after it')
                    self._process(item, pose, pan)
                elif pan is None:
                    self.counters['no_pan'] += 1
                    self._warn('no_pan', f'pair stamped {t:.3f} s dropped: no pan reading')
                else:
                    self.counters['no_prediction'] += 1
                    self._warn('no_pose', f'pair stamped {t:.3f} s dropped: no predicted pose')
            else:
                keep.append(item)
        self.pending = keep

    def _publish_diagnostics(self) -> None:
        c = self.counters
        level = 0 if c['errors'] == 0 else 1
        self.diag_pub.publish(diagnostic_array(self, c, level=level))


def main(args: list[str] | None = None) -> int:
    """Entry point: ``ros2 run viewplan_ros segment_detector --ros-args -p scenario:=FILE``."""
    return run_node(SegmentDetectorNode, args)


if __name__ == '__main__':
    from viewplan_ros.ros.node_common import exit_process  # skips the interpreter's teardown

    exit_process(main())
