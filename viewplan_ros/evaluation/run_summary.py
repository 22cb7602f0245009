"""What a run over DDS produced, as numbers and a picture: the summary JSON, progress, the plot.

No rclpy here: :mod:`viewplan_ros.cli.bringup` fills a :class:`RunLog` from the topics it watches
(``ground_truth``, ``pose``, ``command``, ``camera_trigger``, ``target_trajectory``,
``detections``, ``joint_states``, and the diagnostics of ``base_sim``, the planner and the
localizer), and this module turns it into

* the summary JSON of docs/interfaces.md (:func:`run_entry`, :func:`summarize`: the same fields
  and the same means as ``viewplan-evaluate``'s, so the two can be compared line by line);
* the one-line progress status (:func:`status_line`);
* the plot (:func:`plot_run`): the run like the paper's Fig. 11 and a time chart like Fig. 12.

Definitions (per run):

``viewpoints``
    image captures (``camera_trigger`` messages; ``base_sim``'s own counter if it saw more).
``time_to_goal_s``
    simulated seconds from the first viewpoint to ``base_sim``'s goal event; ``None`` when the
    goal was not reached.
``path_length_m``
    length of the *true* path, the polyline through the ``ground_truth`` samples.
``min_clearance_m``
    smallest true distance from that polyline to the obstacle regions (the obstacles grown by
    the robot's half width, :meth:`Scenario.obstacle_regions`); 0 after a collision, ``None`` in a
    map without obstacles.

Perception against the truth (:data:`PERCEPTION_FIELDS`, :func:`perception`; ``None`` where the
run did not deliver what a field needs):

``fusions``, ``empty_batches``
    the localizer's final ``diagnostics`` counters: ``fused + fused_late`` (batches fused with at
    least one landmark, on time or folded in late) and ``empty`` (batches with no landmark
    associated). A restarted localizer (``--respawn``) counts from its restart.
``wrong_associations``
    detections (points of ``detections`` with a landmark id of the map) that are not where their
    landmark is, seen from the true camera pose at their capture stamp. The true camera pose is
    the ``camera_trigger`` pose of that stamp (base_sim's true pan axis and head yaw theta + phi,
    at the capture instant); without one, ``ground_truth`` interpolated at the stamp plus the pan
    of ``joint_states``. The detection ``o`` (ROS ``stereo_camera`` frame, covariance ``C``, Eq. 8)
    goes into the map, ``m = X + R(theta + phi) o``, and is wrong when
    ``(m - L)^T (R C R^T + f^2 I)^-1 (m - L) >`` :data:`WRONG_ASSOCIATION_CHI2` (chi-square,
    2 dof, 99.9 %) with the floor ``f =`` :data:`WRONG_ASSOCIATION_FLOOR` (what Eq. 8 does not
    model: edge quantisation, a pole's radius). One count per point; every batch received.
``max_nees``
    the largest NEES ``e^T P^-1 e`` over (x, y, theta), heading error wrapped to [-pi, pi), of a
    *fused* published ``pose`` against ``ground_truth`` linearly interpolated at its viewpoint's
    capture instant (the ``camera_trigger`` stamp within a quarter cycle of the pose's stamp: an
    unanchored pose carries a predicted stamp until it is re-published with the capture's; the
    base stands still at a viewpoint or passes it at that instant). Per viewpoint the last
    publication counts; it is fused when the batch of the viewpoint it carries was non-empty:
    the previous capture's batch (the pose of viewpoint k+1 is e4, with the observation of k),
    or for the first viewpoint its own. Truth across a gap of more than :data:`TRUTH_MAX_GAP`
    cycles between samples is not interpolated (that viewpoint is skipped).
``false_goals``
    1 when the planner declared the goal (its ``diagnostics`` ``goal_reached``) while the true
    position where the robot then stood (the last ``ground_truth`` sample: no command follows a
    goal, so the base stays at the viewpoint it was declared from) was farther from the goal than
    base_sim's ``goal_tolerance``; 0 when it was within it or no goal was declared.

Ellipses in the plot: when :attr:`RunLog.ellipses` is set (bringup sets it from the localizer
library replayed on the run's ``detections`` and ``command``,
:func:`viewplan_ros.cli.replay.replay`), Fig. 11's pair at each viewpoint: *predicted* = the prior
(e2, before that viewpoint's own observation), *estimated* = the posterior (e3, after it).
Otherwise, from the published poses alone, at each viewpoint k+1 (the ``pose`` the localizer
publishes for k+1 is its e4 of Fig. 9, with the observation of k fused):

* *predicted* (outer, red): the ``pose`` of viewpoint k carried through the command U_k with
  Eq. (3), i.e. without the observation made at k; where the localizer published a prediction
  for k+1 first and a fused estimate later (a late detection), the first one is used;
* *estimated* (inner, blue): the last ``pose`` published for viewpoint k+1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, TypedDict

import numpy as np
from shapely.geometry import LineString, Point
from shapely.ops import unary_union

from viewplan_ros.core import motion
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.types import FloatArray
from viewplan_ros.evaluation.truth import (
    WRONG_ASSOCIATION_CHI2,
    WRONG_ASSOCIATION_FLOOR,
    Vector,
    pose_nees,
    wrap,
)
from viewplan_ros.evaluation.truth import association_distance2 as _distance2

__all__ = ['WRONG_ASSOCIATION_CHI2', 'WRONG_ASSOCIATION_FLOOR', 'pose_nees', 'wrap']


# What perception and fusion did in a run (None where the source cannot know it):
# ``fusions``: observation batches fused with at least one landmark; ``empty_batches``: batches
# that associated or fused nothing; ``wrong_associations``: associations of a segment with a
# landmark it did not come from (the simulation knows); ``max_nees``: the largest NEES of the
# pose (x, y, theta) against the truth after a fusion; ``false_goals``: 1 when the goal was
# declared while the true pose was outside the goal tolerance. Summed over runs, ``max_nees``
# the largest.
PerceptionField = Literal[
    'fusions', 'empty_batches', 'wrong_associations', 'max_nees', 'false_goals'
]
PERCEPTION_FIELDS: tuple[PerceptionField, ...] = (
    'fusions',
    'empty_batches',
    'wrong_associations',
    'max_nees',
    'false_goals',
)


class PerceptionEntry(TypedDict):
    """The :data:`PERCEPTION_FIELDS` of a run (:func:`perception`)."""

    fusions: int | None
    empty_batches: int | None
    wrong_associations: int | None
    max_nees: float | None
    false_goals: int | None


class RunEntry(PerceptionEntry):
    """A ``per_run`` entry of the summary JSON (:data:`RUN_FIELDS`, docs/interfaces.md)."""

    reached_goal: bool
    collisions: int
    viewpoints: int
    time_to_goal_s: float | None
    path_length_m: float
    min_clearance_m: float | None


# max_nees: truth is interpolated only across gaps of at most this many cycles (T)
TRUTH_MAX_GAP = 0.25
# a detection batch or trigger belongs to a capture when their stamps differ by at most this [s]
STAMP_MATCH_S = 1e-3
RUN_FIELDS = (
    'reached_goal',
    'collisions',
    'viewpoints',
    'time_to_goal_s',
    'path_length_m',
    'min_clearance_m',
    *PERCEPTION_FIELDS,
)
SUMMARY_FIELDS = ('scenario', 'planner', 'runs', *RUN_FIELDS, 'per_run')


@dataclass(frozen=True)
class PoseSample:
    """A ``pose``: stamp [s], ``[x, y, theta]`` and the 3x3 covariance of (x, y, theta)."""

    stamp: float
    xyt: FloatArray
    cov: FloatArray


@dataclass(frozen=True)
class CommandSample:
    """A ``command``: stamp [s] (the viewpoint it leaves), ``[s, lambda, psi]``, speed s/T."""

    stamp: float
    u: FloatArray
    speed: float


@dataclass(frozen=True)
class DetectionSample:
    """A point of ``detections``: its landmark id (-1: none), position ``[x forward, y left]`` in
    the ROS ``stereo_camera`` frame [m] and the 2x2 covariance of it [m^2]."""

    landmark_id: int
    xy: FloatArray
    cov: FloatArray


@dataclass
class RunLog:
    """Everything a run published that the summary and the plot need (times are simulated)."""

    scenario: Scenario
    truth: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, x, y, yaw
    poses: list[PoseSample] = field(default_factory=list)  # in arrival order
    commands: list[CommandSample] = field(default_factory=list)
    triggers: list[tuple[float, float, float]] = field(default_factory=list)  # t, x, y
    trajectory: FloatArray | None = None  # (N, 2) target trajectory
    reached_goal: bool = False
    goal_time: float | None = None
    collisions: int = 0
    viewpoint_counter: int = 0  # base_sim's own count, if it reported one
    # base_sim's own true figures over the whole run, if it reported them: a subscriber's
    # ground_truth samples can start late (DDS discovery) and miss the first metres
    sim_path_length: float | None = None
    sim_min_clearance: float | None = None
    outcome: str = 'running'
    # per viewpoint, from the localizer library replayed on the run's detections (Fig. 11's
    # predicted e2 and estimated e3); None: derived from the published poses instead
    ellipses: list[ViewpointEllipses] | None = None
    # perception against the truth (PERCEPTION_FIELDS, see the module text):
    # camera_trigger's true head pose per capture: t, x, y, yaw = theta + phi
    captures: list[tuple[float, float, float, float]] = field(default_factory=list)
    pans: list[tuple[float, float]] = field(default_factory=list)  # joint_states: t, pan [rad]
    detections: dict[float, list[DetectionSample]] = field(default_factory=dict)  # by stamp [s]
    goal_declared: bool = False  # the planner's diagnostics said goal_reached
    goal_tolerance: float | None = None  # base_sim's goal_tolerance [m]
    localizer_counters: dict[str, object] | None = None  # the localizer's last diagnostics

    @property
    def viewpoints(self) -> int:
        """Image captures so far."""
        return max(len(self.triggers), self.viewpoint_counter)

    @property
    def start_time(self) -> float | None:
        """Simulated time of the first viewpoint (else of the first truth sample)."""
        if self.triggers:
            return self.triggers[0][0]
        return self.truth[0][0] if self.truth else None


# --- summary -----------------------------------------------------------------------------------


def path_length(xy: FloatArray) -> float:
    """Length of the polyline through the points ``xy`` (N, 2) [m]."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))


def min_clearance(scenario: Scenario, xy: FloatArray) -> float | None:
    """Smallest distance from the polyline ``xy`` to the obstacle regions [m].

    0 when the path touches or enters a region; ``None`` when the map has no obstacles.
    """
    regions = scenario.obstacle_regions()
    if not regions:
        return None
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        return None
    geom = Point(xy[0]) if len(xy) == 1 else LineString(xy)
    return float(unary_union(regions).distance(geom))


def run_entry(log: RunLog) -> RunEntry:
    """The ``per_run`` entry of one run (:data:`RUN_FIELDS`, docs/interfaces.md)."""
    xy = np.array([(x, y) for _t, x, y, _yaw in log.truth], dtype=float).reshape(-1, 2)
    start = log.start_time
    reached = bool(log.reached_goal) and log.collisions == 0
    time_to_goal = (
        float(log.goal_time - start)
        if reached and log.goal_time is not None and start is not None
        else None
    )
    clearance = min_clearance(log.scenario, xy)
    if log.sim_min_clearance is not None:
        clearance = (
            log.sim_min_clearance if clearance is None else min(clearance, log.sim_min_clearance)
        )
    if log.collisions and clearance is not None:
        clearance = 0.0
    return {
        'reached_goal': reached,
        'collisions': int(log.collisions),
        'viewpoints': int(log.viewpoints),
        'time_to_goal_s': time_to_goal,
        'path_length_m': (
            log.sim_path_length if log.sim_path_length is not None else path_length(xy)
        ),
        'min_clearance_m': clearance,
        **perception(log),  # against the truth (see the module text); None: not measured
    }


def summarize(
    scenario: str, runs: Sequence[RunEntry], planner: str = 'online'
) -> dict[str, object]:
    """The summary JSON (docs/interfaces.md) over ``per_run`` entries, means as in
    ``viewplan-evaluate``."""
    n = len(runs)
    times = [float(r['time_to_goal_s']) for r in runs if r['time_to_goal_s'] is not None]
    clearances = [float(r['min_clearance_m']) for r in runs if r['min_clearance_m'] is not None]
    return {
        'scenario': scenario,
        'planner': planner,
        'runs': n,
        'reached_goal': int(sum(bool(r['reached_goal']) for r in runs)),
        'collisions': int(sum(int(r['collisions']) for r in runs)),
        'viewpoints': float(np.mean([int(r['viewpoints']) for r in runs])) if n else 0.0,
        'time_to_goal_s': float(np.mean(times)) if times else None,
        'path_length_m': float(np.mean([float(r['path_length_m']) for r in runs])) if n else 0.0,
        'min_clearance_m': float(min(clearances)) if clearances else None,
        **{k: _total(k, runs) for k in PERCEPTION_FIELDS},
        'per_run': [dict(r) for r in runs],
    }


def _total(key: PerceptionField, runs: Sequence[RunEntry]) -> float | int | None:
    """A :data:`PERCEPTION_FIELDS` entry over runs: the sum (``max_nees``: the largest), None
    when no run knows it."""
    known = [v for r in runs if (v := r.get(key)) is not None]
    if not known:
        return None
    if key == 'max_nees':
        return float(max(float(v) for v in known))
    return int(sum(int(v) for v in known))


# --- perception against the truth --------------------------------------------------------------


def association_distance2(camera: Vector, detection: DetectionSample, landmark: Vector) -> float:
    """:func:`viewplan_ros.evaluation.truth.association_distance2` of one ``detections`` row."""
    return _distance2(camera, detection.xy, detection.cov, landmark)


class _Series:
    """Samples ``(t, values...)`` sorted by t, interpolated linearly (``angle``: the last column
    across the shorter way round)."""

    def __init__(self, rows: Sequence[Sequence[float]], angle: bool) -> None:
        a = np.array(sorted(rows, key=lambda r: r[0]), dtype=float)
        self.t: FloatArray = a[:, 0] if len(a) else np.zeros(0)
        self.v: FloatArray = a[:, 1:] if len(a) else np.zeros((0, 0))
        self.angle = angle

    def at(self, t: float, max_gap: float) -> FloatArray | None:
        """The values at ``t``; None outside the samples or across a gap above ``max_gap``."""
        n = len(self.t)
        if n == 0 or not self.t[0] - 1e-9 <= t <= self.t[-1] + 1e-9:
            return None
        i = int(np.searchsorted(self.t, t, side='right'))
        # (np.array / np.asarray: numpy types a row of a 2-d array as Any)
        if i == 0:
            return np.array(self.v[0], dtype=np.float64)  # a copy
        if i >= n or abs(self.t[i - 1] - t) <= 1e-9:
            return np.array(self.v[i - 1], dtype=np.float64)  # a copy
        t0, t1 = self.t[i - 1], self.t[i]
        if t1 - t0 > max_gap:
            return None
        f = float((t - t0) / (t1 - t0))
        a = np.asarray(self.v[i - 1], dtype=np.float64)
        b = np.asarray(self.v[i], dtype=np.float64)
        d = b - a
        if self.angle:
            d[-1] = wrap(float(d[-1]))
        return a + f * d


def _truth(log: RunLog) -> _Series:
    return _Series([(t, x, y, yaw) for t, x, y, yaw in log.truth], angle=True)


def _capture_stamps(log: RunLog) -> list[float]:
    """The distinct capture stamps (camera_trigger), sorted."""
    out: list[float] = []
    for t in sorted([t for t, *_ in log.triggers] + [t for t, *_ in log.captures]):
        if not out or t - out[-1] > STAMP_MATCH_S:
            out.append(t)
    return out


def _batch_at(log: RunLog, stamp: float) -> list[DetectionSample] | None:
    for t, rows in log.detections.items():
        if abs(t - stamp) <= STAMP_MATCH_S:
            return rows
    return None


def camera_pose_at(log: RunLog, t: float, truth: _Series | None = None) -> FloatArray | None:
    """The true camera pose ``(x, y, theta + phi)`` at ``t``: the ``camera_trigger`` pose of that
    capture, else ``ground_truth`` interpolated plus the ``joint_states`` pan; None if unknown."""
    for tc, x, y, yaw in log.captures:
        if abs(tc - t) <= STAMP_MATCH_S:
            return np.array([x, y, yaw])
    truth = truth or _truth(log)
    base = truth.at(t, TRUTH_MAX_GAP * log.scenario.robot.cycle_time)
    pan = _Series(log.pans, angle=True).at(t, TRUTH_MAX_GAP * log.scenario.robot.cycle_time)
    if base is None or pan is None:
        return None
    return np.array([base[0], base[1], base[2] + pan[0]])


def count_wrong_associations(log: RunLog) -> int | None:
    """``wrong_associations`` (see the module text): over the detections that could be checked
    against a true camera pose. None without detections, or when none of the associated ones
    could be checked; 0 when batches came but associated nothing."""
    if not log.detections:
        return None
    landmarks = {lm.id: (lm.x, lm.y) for lm in log.scenario.landmarks}
    truth = _truth(log)
    associated = checked = wrong = 0
    for stamp, rows in log.detections.items():
        assoc = [r for r in rows if int(r.landmark_id) in landmarks]
        associated += len(assoc)
        camera = camera_pose_at(log, stamp, truth) if assoc else None
        if camera is None:
            continue
        for r in assoc:
            checked += 1
            d2 = association_distance2(camera, r, landmarks[int(r.landmark_id)])
            wrong += d2 > WRONG_ASSOCIATION_CHI2
    return None if associated and not checked else wrong


def fused_poses(log: RunLog) -> list[tuple[float, PoseSample]]:
    """``(capture stamp, pose)``: per viewpoint (capture) the last ``pose`` published for it (its
    stamp within a quarter cycle of the capture: a predicted stamp is re-anchored later), when
    the observation it carries was non-empty (see ``max_nees`` in the module text)."""
    ids = {lm.id for lm in log.scenario.landmarks}
    captures = _capture_stamps(log)
    tol = 0.25 * log.scenario.robot.cycle_time
    last: dict[int, PoseSample] = {}
    for p in log.poses:  # arrival order: the last one wins
        i = min(range(len(captures)), key=lambda i: abs(captures[i] - p.stamp), default=None)
        if i is not None and abs(captures[i] - p.stamp) <= tol:
            last[i] = p
    out = []
    for i in sorted(last):
        batch = _batch_at(log, captures[max(i - 1, 0)])
        if batch and any(int(r.landmark_id) in ids for r in batch):
            out.append((captures[i], last[i]))
    return out


def max_pose_nees(log: RunLog) -> float | None:
    """``max_nees`` (see the module text); None when no fused pose has a true pose."""
    truth = _truth(log)
    gap = TRUTH_MAX_GAP * log.scenario.robot.cycle_time
    values = []
    for t, p in fused_poses(log):
        x = truth.at(t, gap)
        if x is not None:
            values.append(pose_nees(p.xyt, p.cov, x))
    return float(max(values)) if values else None


def false_goal(log: RunLog) -> int | None:
    """``false_goals`` (see the module text); None when a goal was declared but the true
    position or the tolerance is unknown."""
    if not log.goal_declared:
        return 0
    if log.truth:
        _t, x, y, _yaw = max(log.truth, key=lambda r: r[0])
    elif log.triggers:
        _t, x, y = max(log.triggers, key=lambda r: r[0])
    else:
        return None
    if log.goal_tolerance is None:
        return None
    gx, gy = log.scenario.goal
    return int(math.hypot(x - gx, y - gy) > log.goal_tolerance)


def perception(log: RunLog) -> PerceptionEntry:
    """The :data:`PERCEPTION_FIELDS` of one run (see the module text)."""
    counters = log.localizer_counters
    fusions = empty = None
    if counters is not None and 'fused' in counters:
        fusions = int(counters.get('fused', 0)) + int(counters.get('fused_late', 0))  # type: ignore[call-overload]  # counters: JSON
        empty = int(counters.get('empty', 0))  # type: ignore[call-overload]  # counters: JSON
    return {
        'fusions': fusions,
        'empty_batches': empty,
        'wrong_associations': count_wrong_associations(log),
        'max_nees': max_pose_nees(log),
        'false_goals': false_goal(log),
    }


def perception_line(entry: Mapping[str, object]) -> str:
    """The :data:`PERCEPTION_FIELDS` of a ``per_run`` entry (or a summary) as one line."""

    def text(key: str) -> str:
        v = entry.get(key)
        if v is None:
            return '?'
        return f'{float(v):.2f}' if key == 'max_nees' else str(v)  # type: ignore[arg-type]  # max_nees: float

    return (
        f'{text("fusions")} fusions, {text("empty_batches")} empty batches, '
        f'{text("wrong_associations")} wrong associations, max NEES {text("max_nees")}, '
        f'{text("false_goals")} false goals'
    )


# --- progress ----------------------------------------------------------------------------------


def along_trajectory(trajectory: FloatArray, p: Vector) -> tuple[float, float]:
    """``(arc length of p's projection, total length)`` on the polyline ``trajectory`` [m]."""
    pts = np.asarray(trajectory, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return 0.0, 0.0
    line = LineString(pts)
    return float(line.project(Point(float(p[0]), float(p[1])))), float(line.length)


def sigma3(cov_xy: FloatArray) -> float:
    """Semi-major axis of the 3-sigma ellipse of an (x, y) covariance [m]."""
    return motion.ellipse_axes(np.asarray(cov_xy, dtype=float)[:2, :2])[0]


def status_line(log: RunLog, elapsed_s: float) -> str:
    """One line of progress: viewpoints, distance along the trajectory (or to the goal), speed,
    3-sigma size, simulated and wall time."""
    parts = [f'viewpoints {log.viewpoints:3d}']
    here: Vector | None = None
    if log.poses:
        here = log.poses[-1].xyt[:2]
    elif log.truth:
        here = log.truth[-1][1:3]
    if here is not None:
        if log.trajectory is not None and len(log.trajectory) >= 2:
            s, total = along_trajectory(log.trajectory, here)
            parts.append(f'along {s:5.2f}/{total:.2f} m')
        gx, gy = log.scenario.goal
        parts.append(f'to goal {math.hypot(gx - here[0], gy - here[1]):5.2f} m')
    if log.commands:
        parts.append(f'speed {log.commands[-1].speed:4.2f} m/s')
    if log.poses:
        parts.append(f'3σ {sigma3(log.poses[-1].cov):5.3f} m')
    if log.truth:
        parts.append(f't {log.truth[-1][0]:6.1f} s sim')
    parts.append(f'{elapsed_s:5.1f} s wall')
    if log.collisions:
        parts.append('COLLISION')
    return ' | '.join(parts)


# --- ellipses and plot -------------------------------------------------------------------------


@dataclass(frozen=True)
class ViewpointEllipses:
    """At one viewpoint: estimate mean/cov (x, y, theta) and the prediction without the last
    observation (``None`` at the first viewpoint)."""

    stamp: float
    estimate: FloatArray
    estimate_cov: FloatArray
    predicted: FloatArray | None
    predicted_cov: FloatArray | None


def _pad4(xyt: FloatArray, cov3: FloatArray) -> tuple[FloatArray, FloatArray]:
    x = np.zeros(motion.STATE_DIM)
    x[:3] = xyt
    cov = np.zeros((motion.STATE_DIM, motion.STATE_DIM))
    cov[:3, :3] = cov3
    return x, cov


def viewpoint_ellipses(
    scenario: Scenario, poses: Sequence[PoseSample], commands: Sequence[CommandSample]
) -> list[ViewpointEllipses]:
    """Per viewpoint stamp, the estimated and predicted ellipses described in the module text."""
    first: dict[float, PoseSample] = {}
    last: dict[float, PoseSample] = {}
    for p in poses:
        key = round(p.stamp, 6)
        first.setdefault(key, p)
        last[key] = p
    tol = 0.25 * scenario.robot.cycle_time
    out: list[ViewpointEllipses] = []
    prev: PoseSample | None = None
    for key in sorted(last):
        est = last[key]
        pred_x: FloatArray | None = None
        pred_cov: FloatArray | None = None
        if first[key] is not est:
            pred_x, pred_cov = first[key].xyt, first[key].cov
        elif prev is not None:
            cmd = next((c for c in commands if abs(c.stamp - prev.stamp) <= tol), None)
            if cmd is not None:
                x4, c4 = _pad4(prev.xyt, prev.cov)
                x4, c4 = motion.predict(
                    x4, c4, cmd.u, scenario.robot.wheelbase, scenario.motion_noise
                )  # Eq. (1), (3): no observation
                pred_x, pred_cov = x4[:3], c4[:3, :3]
        out.append(ViewpointEllipses(est.stamp, est.xyt, est.cov, pred_x, pred_cov))
        prev = est
    return out


def plot_run(log: RunLog, path: str | Path, title: str = '') -> None:
    """Write a PNG (:mod:`viewplan_ros.evaluation.plot`): the run like Fig. 11 (map, obstacle
    regions, target trajectory, viewpoints, predicted and estimated 3-sigma ellipses, true path)
    above a time chart like Fig. 12 (speed s/T and step length s per cycle, over simulated
    time)."""
    from viewplan_ros.evaluation import plot

    sc = log.scenario
    fig, (ax, tx) = plot.new_figure((11, 9), height_ratios=(2.2, 1.0))
    plot.draw_map(ax, sc)
    if log.trajectory is not None:
        plot.draw_target_trajectory(ax, log.trajectory)
    plot.draw_true_path(ax, np.array([(x, y) for _t, x, y, _yaw in log.truth]))
    plot.draw_true_viewpoints(ax, np.array([(x, y) for _t, x, y in log.triggers]))
    ells = (
        log.ellipses
        if log.ellipses is not None
        else viewpoint_ellipses(sc, log.poses, log.commands)
    )
    plot.draw_estimates(ax, ells)
    plot.finish_map(ax, title or f'{sc.name}: {log.viewpoints} viewpoints, {log.outcome}')
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.16), ncol=6, fontsize=8)
    t0 = log.start_time or 0.0
    plot.draw_speed_chart(
        tx,
        np.array([c.stamp - t0 for c in log.commands]),
        np.array([c.speed for c in log.commands]),
        np.array([float(c.u[0]) for c in log.commands]),
    )
    plot.save_figure(fig, path, dpi=110)
