"""``viewplan-evaluate``: Monte Carlo evaluation of the planners in one process, no DDS.

Each run simulates the cycle of docs/interfaces.md ("The cycle", Fig. 9) with the library code
the nodes use:

* truth: every command is executed with an input drawn by
  :func:`viewplan_ros.core.motion.sample_input` from Eq. (4), truncated at the scenario's
  ``truncate_sigma``; the true pose follows Eq. (1);
* perception ``rendered`` (the default, ``--perception``): the product's own, in one process
  (:mod:`viewplan_ros.evaluation.sim_perception`): the stereo pair rendered from the *true* pose,
  the segment detector given the localizer's published prediction, and the detections fused by
  :class:`viewplan_ros.estimation.localizer.LocalizerCore` at their viewpoint while the robot moves
  on;
* perception ``ideal`` (the planner alone): at every viewpoint the landmarks chosen by the
  previous plan are observed from the *true* pose with their right ids
  (:func:`viewplan_ros.core.ekf.simulate_observation`: Eq. 11 columns, pixel noise, quantisation,
  Eq. 5 and 8), unless an obstacle hides them from the true pose or they fall out of the image,
  and fused at k by the same localizer core (:class:`viewplan_ros.evaluation.sim_perception.
  IdealPerception`: the gates, stops and carried batches of the rendered runs, e3 of Fig. 9);
* either way the estimate at k is predicted through the command already being executed
  (:func:`viewplan_ros.core.motion.predict` with the second-order input noise, e4), and the next
  command is planned from that (the non-stop scheme of 3.2.4);
* collision: the *true* executed arc (sampled every few cm) touching an obstacle region ends the
  run as a collision; ``min_clearance_m`` is the true distance to the obstacle regions.

Planners (``--planner``):

``online``
    The paper (:class:`viewplan_ros.planning.viewpoint.ViewpointPlanner`): the farthest safe step
    from the current estimate, every cycle.
``offline``
    Fig. 7: the same planner run once, in advance, on the *predicted* states (the robot assumed to
    be always where it is predicted, observing exactly what it expects); the resulting viewpoints
    along the trajectory are then driven to from the estimate, without re-planning.
``fixed``
    A viewpoint every ``--spacing`` metres along the trajectory (capped at ``s_max``).
``threshold``
    Komoriya et al. [7]: the step is the longest (up to ``s_max``) whose predicted positional
    uncertainty, the 3-sigma ellipse's semi-major axis, stays within ``--threshold`` metres.

Every planner steers with the same single-arc solution to the trajectory
(:meth:`~viewplan_ros.planning.viewpoint.ViewpointPlanner.reach`), picks landmarks with the same
section 3.3 planner from its predicted viewpoint, stops at the goal with the same tolerance, and is
checked for collision the same way; only how far each step goes differs.

The run ends at the goal once an estimate that includes an observation made there is within the
planner's goal tolerance (the robot stops, observes, and checks), at the first collision, after
``max_stops`` consecutive stops without progress (stuck;
:class:`viewplan_ros.planning.viewpoint.StopCounter`), or after ``max_cycles``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import numpy as np
import shapely
from shapely.geometry import LineString, Point

from sim_nodes.render import StereoRenderer
from viewplan_ros.core import ekf, motion, stereo
from viewplan_ros.core.errors import ViewplanError
from viewplan_ros.core.scenario import Scenario, load_scenario
from viewplan_ros.core.types import FloatArray
from viewplan_ros.estimation.localizer import LocalizerConfig
from viewplan_ros.evaluation import run_summary, sim_perception, truth
from viewplan_ros.perception.detector import SegmentDetector
from viewplan_ros.planning.trajectory import TargetTrajectory, plan_target_trajectory
from viewplan_ros.planning.viewpoint import (
    Plan,
    PlannerConfig,
    StopCounter,
    ViewpointPlanner,
    arc_points,
    predict_many,
)

PLANNERS = ('online', 'offline', 'fixed', 'threshold')
# the summary JSON (docs/interfaces.md), shared with viewplan-bringup (one definition)
RUN_FIELDS = run_summary.RUN_FIELDS
SUMMARY_FIELDS = run_summary.SUMMARY_FIELDS


@dataclass(frozen=True)
class EvalConfig:
    """Monte Carlo settings. ``initial_sigma_xy`` [m] and ``initial_sigma_theta`` [rad] are the
    start pose's uncertainty (the robot is placed by hand); the truth is drawn from it.
    ``gate_lock_inflation``: the covariance inflation after a gate lock, as the localizer does
    (:func:`viewplan_ros.core.ekf.update`); ``()`` switches it off (ideal perception only: rendered
    perception fuses in the localizer's own code). ``perception``: ``'rendered'`` (images, the
    detector and the localizer core, :mod:`viewplan_ros.evaluation.sim_perception`) or ``'ideal'``
    (the planned landmarks observed with their right ids). ``true_goal_tolerance`` [m]: the true
    distance from the goal that base_sim counts as reached (``goal_tolerance`` in
    config/viewplan.yaml); a goal declared farther away is a false goal."""

    spacing: float = 0.5
    threshold: float = 0.3
    max_cycles: int = 400
    max_stops: int = 8
    initial_sigma_xy: float = 0.01
    initial_sigma_theta: float = math.radians(0.5)
    arc_samples: int = 10
    gate_lock_inflation: tuple[float, ...] = ekf.GATE_LOCK_INFLATION
    perception: str = 'rendered'
    true_goal_tolerance: float = 0.5


@dataclass
class Cycle:
    """One viewpoint of a recorded run (for plots): true state at capture, the prediction used
    there (e2, the *outer* ellipse) and the estimate after its observation (e3, *inner*)."""

    truth: FloatArray
    predicted: FloatArray
    predicted_cov: FloatArray
    estimate: FloatArray
    estimate_cov: FloatArray
    landmarks: tuple[int, ...]
    observed: int
    command: FloatArray


@dataclass
class RunResult:
    """Outcome of one run; :meth:`as_dict` is the summary's ``per_run`` entry."""

    reached_goal: bool
    collisions: int
    viewpoints: int
    time_to_goal_s: float | None
    path_length_m: float
    min_clearance_m: float
    outcome: str = ''
    goal_error_m: float = math.nan
    narrow_viewpoints: int = 0
    open_viewpoints: int = 0
    fusions: int = 0
    empty_batches: int = 0
    wrong_associations: int = 0
    max_nees: float | None = None
    false_goals: int = 0
    nees_above: int = 0  # fusions whose NEES exceeds truth.NEES_CHI2_999_3DOF
    cycles: list[Cycle] = field(default_factory=list)
    true_path: list[FloatArray] = field(default_factory=list)

    def as_dict(self) -> run_summary.RunEntry:
        return {
            'reached_goal': bool(self.reached_goal),
            'collisions': int(self.collisions),
            'viewpoints': int(self.viewpoints),
            'time_to_goal_s': self.time_to_goal_s,
            'path_length_m': float(self.path_length_m),
            'min_clearance_m': float(self.min_clearance_m),
            'fusions': int(self.fusions),
            'empty_batches': int(self.empty_batches),
            'wrong_associations': int(self.wrong_associations),
            'max_nees': self.max_nees,
            'false_goals': int(self.false_goals),
        }


@dataclass(frozen=True)
class _Executed:
    """One command executed by the true base (:meth:`Simulator._execute`): the state it ends
    in, the travel [m], the points of the true path after the start, the clearance of the arc
    to the obstacle regions (inf without a check) and whether the arc touches one."""

    x: FloatArray
    travel: float
    points: list[FloatArray]
    clearance: float
    hit: bool


@dataclass(frozen=True)
class _Decision:
    """A command for the next step and the landmarks to observe at the viewpoint it reaches."""

    status: str  # 'step' | 'stop' | 'goal'
    command: FloatArray
    landmarks: tuple[int, ...]


class Simulator:
    """Runs the closed loop of one scenario for any of :data:`PLANNERS`."""

    def __init__(
        self,
        scenario: Scenario,
        trajectory: TargetTrajectory | None = None,
        planner_config: PlannerConfig | None = None,
        config: EvalConfig | None = None,
    ) -> None:
        self.scenario = scenario
        self.trajectory = trajectory or plan_target_trajectory(scenario)
        self.config = config or EvalConfig()
        self.planner = ViewpointPlanner(scenario, self.trajectory, planner_config)
        self.map = self.planner.map
        self.noise = scenario.motion_noise
        self.d = scenario.robot.wheelbase
        self.rig = scenario.camera.rig
        self.s_max = scenario.robot.s_max
        self._offline: FloatArray | None = None
        tb = self.planner.table
        self.narrow_table = self.map.in_narrow(tb.pts)
        self.narrow_length = float(np.count_nonzero(self.narrow_table[:-1]) * tb.du)
        self.open_length = float(tb.length - self.narrow_length)
        if self.config.perception not in sim_perception.PERCEPTIONS:
            raise ValueError(
                f'unknown perception {self.config.perception!r} '
                f'(choose from {", ".join(sim_perception.PERCEPTIONS)})'
            )
        self._renderer: StereoRenderer | None = None
        self._detector: SegmentDetector | None = None
        if self.config.perception == 'rendered':
            self._renderer = StereoRenderer(scenario)
            self._detector = SegmentDetector.from_scenario(
                scenario, sim_perception.detector_config(scenario)
            )

    # --- commands of each planner -----------------------------------------------------------

    def _initial(self) -> tuple[FloatArray, FloatArray]:
        st = self.scenario.start
        cfg = self.config
        x = np.array([st.x, st.y, st.theta, 0.0])
        cov = np.diag(
            [cfg.initial_sigma_xy**2, cfg.initial_sigma_xy**2, cfg.initial_sigma_theta**2, 0]
        )
        return x, cov

    def _from_plan(self, plan: Plan) -> _Decision:
        return _Decision(plan.status, plan.command, plan.landmarks)

    def _towards(self, x: FloatArray, cov: FloatArray, s_des: float) -> _Decision:
        """Baselines: the arc to the trajectory point ``s_des`` ahead (no safety check), with the
        landmarks planned from its predicted viewpoint; the same goal rule as the planner's."""
        vp = self.planner
        cfg = vp.config
        dist = vp.goal_distance(x)
        if dist <= cfg.goal_settle:
            return self._from_plan(vp._stop(x, cov, 'goal', 'goal'))
        s_des = min(max(s_des, cfg.s_min), self.s_max)
        r = vp.reach(x, s_des) or vp.reach(x, self.s_max)
        if dist <= cfg.goal_tolerance and (r is None or abs(r[2] - vp.table.length) > 1e-6):
            return self._from_plan(vp._stop(x, cov, 'goal', 'goal'))
        if r is None:
            # nothing reachable within the steering limit: turn hard towards the trajectory
            u0 = vp.project(x)
            i = vp.table.nearest(x[:2])
            side = float(np.sign(vp.table.lateral(x[:2][None], i)[0])) or 1.0
            err = float(x[2] - vp.table.tangent_at(np.array([u0]))[0])
            turn = -side if abs(err) < 0.5 * math.pi else -math.copysign(1.0, err)
            r = (s_des, turn * vp.lam_max, u0)
        s, lam, _ = r
        mean, cov_v = motion.predict(x, cov, np.array([s, lam, 0.0]), self.d, self.noise)
        choice = vp.landmarks.select(mean, cov_v)
        psi = 0.0 if choice.pan is None else choice.pan - float(x[3])
        return _Decision('step', np.array([s, lam, psi]), choice.ids)

    def offline_viewpoints(self) -> FloatArray:
        """Fig. 7: viewpoints (arc lengths) planned in advance on the predicted states."""
        if self._offline is not None:
            return self._offline
        vp = self.planner
        x, cov = self._initial()
        choice = vp.landmarks.select(x, cov)
        if choice.pan is not None:
            x[3] = choice.pan
        selected = choice.ids
        us: list[float] = []
        for _ in range(self.config.max_cycles):
            plan = vp.plan(x, cov)
            if plan.status == 'goal':
                break
            obs = [self._expected_observation(x, lm) for lm in self._positions(selected)]
            res = ekf.update(x, cov, [o for o in obs if o is not None])
            x, cov = motion.predict(res.x, res.cov, plan.command, self.d, self.noise, True)
            if plan.status == 'step':
                us.append(plan.u)
            selected = plan.landmarks
        self._offline = np.array(us, dtype=float)
        return self._offline

    def _expected_observation(
        self, x: FloatArray, lm: FloatArray
    ) -> ekf.LandmarkObservation | None:
        o = stereo.landmark_in_camera(x, lm)
        if o[1] <= 0.0:
            return None
        image = stereo.project_camera(o, self.rig)
        sigma = ekf.pixel_sigma(self.scenario.noise.sigma_pixel, True)
        return ekf.LandmarkObservation(
            np.asarray(lm, dtype=float), o, stereo.triangulation_covariance(image, self.rig, sigma)
        )

    def _positions(self, ids: Sequence[int]) -> FloatArray:
        return self.planner.landmarks.positions_of(ids)

    def decide(self, kind: str, x: FloatArray, cov: FloatArray, steps: int = 0) -> _Decision:
        """The next command of planner ``kind`` from the estimate ``(x, cov)`` (e4), after
        ``steps`` executed steps."""
        vp = self.planner
        if kind == 'online':
            return self._from_plan(vp.plan(x, cov))
        u0 = vp.project(x)
        if kind == 'fixed':
            # the next grid point k * spacing at least half a spacing ahead
            sp = min(self.config.spacing, self.s_max)
            nxt = (math.floor((u0 + 0.5 * sp) / sp) + 1) * sp
            return self._towards(x, cov, min(nxt, vp.table.length) - u0)
        if kind == 'offline':
            # the k-th command goes to the k-th planned viewpoint (skipping any already passed)
            us = self.offline_viewpoints()
            ahead = us[steps:][us[steps:] > u0 + vp.config.s_min]
            nxt = float(ahead[0]) if len(ahead) else vp.table.length
            return self._towards(x, cov, nxt - u0)
        if kind == 'threshold':
            cand = vp.candidates
            rs = [vp.reach(x, float(s)) for s in cand[:: max(1, len(cand) // 24)]]
            ok = [(s, lam) for s, lam, _ in (r for r in rs if r is not None)]
            best = vp.config.s_min
            if ok:
                s_arr = np.array([a for a, _ in ok])
                _, cv = predict_many(
                    x, cov, s_arr, np.array([b for _, b in ok]), self.d, self.noise
                )
                a, b, c = cv[:, 0, 0], cv[:, 0, 1], cv[:, 1, 1]
                major = 3.0 * np.sqrt(0.5 * (a + c) + np.sqrt((0.5 * (a - c)) ** 2 + b * b))
                fits = np.flatnonzero(major <= self.config.threshold)
                if len(fits):
                    best = float(s_arr[fits].max())
            return self._towards(x, cov, best)
        raise ValueError(f'unknown planner {kind!r} (choose from {", ".join(PLANNERS)})')

    # --- one run ----------------------------------------------------------------------------

    def run(self, kind: str, rng: np.random.Generator, record: bool = False) -> RunResult:
        """One closed-loop run of planner ``kind``."""
        cfg = self.config
        sc = self.scenario
        vp = self.planner
        vp.reset()  # the planner remembers the stops of a run (ViewpointPlanner.plan)
        eye: sim_perception.RenderedPerception | sim_perception.IdealPerception
        if self._renderer is not None and self._detector is not None:
            eye = sim_perception.RenderedPerception(sc, self._renderer, self._detector)
            x_est, cov = eye.initial
            x_true = self._true_start(x_est, cov, rng)
            # as over DDS: the head starts at pan 0, and the first command is planned from the
            # start estimate (the detector waits for the localizer's pose of viewpoint 0, which
            # comes after detection_timeout; its detections are fused at 0 later)
            selected: tuple[int, ...] = ()
        else:
            x_est, cov = self._initial()
            x_true = self._true_start(x_est, cov, rng)
            choice = vp.landmarks.select(x_est, cov)
            if choice.pan is not None:
                x_est[3] = x_true[3] = choice.pan
            selected = tuple(choice.ids)
            localizer = LocalizerConfig(gate_lock_inflation=tuple(cfg.gate_lock_inflation))
            eye = sim_perception.IdealPerception(sc, x_est, cov, self._observe, localizer)
        period = float(sc.robot.cycle_time)
        stamp = 0.0  # capture instant of the current viewpoint (the base never waits here)
        fusions = empty = wrong = above = 0
        max_nees: float | None = None

        def account(fused: int, bad: int, x: FloatArray, c: FloatArray) -> None:
            nonlocal fusions, empty, wrong, above, max_nees
            wrong += bad
            if fused:
                fusions += 1
                nees = truth.pose_nees(x, c, x_true)
                max_nees = nees if max_nees is None else max(max_nees, nees)
                above += nees > truth.NEES_CHI2_999_3DOF
            else:
                empty += 1

        steps = 0
        decision = self.decide(kind, x_est, cov, steps)
        regions = self.map.obstacle_regions
        has_obstacles = len(self.map.components) > 0
        clearance = float(regions.distance(Point(x_true[:2]))) if has_obstacles else math.inf
        viewpoints = path = 0
        path_length = 0.0
        prev_s: float | None = None
        outcome = 'max_cycles'
        collision = False
        narrow = opened = 0
        result_cycles: list[Cycle] = []
        true_path: list[FloatArray] = [x_true[:2].copy()]
        stop_count = StopCounter()  # stops in a row without progress (stuck after max_stops)
        fr = np.linspace(0.0, 1.0, cfg.arc_samples)
        for _ in range(cfg.max_cycles):
            if decision.status == 'goal' and prev_s == 0.0:
                outcome = 'goal'
                break
            # capture at viewpoint k (true pose), landmarks chosen by the previous plan
            viewpoints += 1
            if self.narrow_table[vp.table.nearest(x_true[:2])[0]]:
                narrow += 1
            else:
                opened += 1
            u_cmd = decision.command
            eye.capture(stamp, x_true, x_est, cov, rng, selected)
            x_capture = x_true
            moved = self._execute(x_true, u_cmd, rng, fr)  # U_k on the truth
            x_next = moved.x
            collision |= moved.hit
            clearance = min(clearance, moved.clearance)
            path_length += moved.travel
            true_path.extend(moved.points)
            # the localizer core: the command leaving k, then the observations of k fused at
            # k while the robot moves, and the estimate it publishes for k+1
            eye.command(stamp, u_cmd)
            view = eye.fuse()
            account(view.fused, view.wrong, view.x, view.cov)
            stamp += period
            x_est, cov = eye.published(stamp)
            if record:
                result_cycles.append(
                    Cycle(
                        x_capture.copy(),
                        view.prior_x.copy(),
                        view.prior_cov.copy(),
                        view.x.copy(),
                        view.cov.copy(),
                        tuple(selected),
                        view.fused,
                        u_cmd.copy(),
                    )
                )
            x_true = x_next
            prev_s = float(u_cmd[0])
            path += 1
            if collision:
                outcome = 'collision'
                break
            if stop_count.update(decision.status, cov) >= cfg.max_stops:
                outcome = 'stuck'
                break
            selected = tuple(decision.landmarks)
            steps += decision.status == 'step'
            decision = self.decide(kind, x_est, cov, steps)
        goal_error = float(np.hypot(*(x_true[:2] - np.asarray(sc.goal))))
        false_goal = outcome == 'goal' and goal_error > cfg.true_goal_tolerance
        if false_goal:
            outcome = 'false_goal'  # declared from an estimate that was wrong
        reached = outcome == 'goal'
        return RunResult(
            reached_goal=reached,
            collisions=int(collision),
            viewpoints=viewpoints,
            time_to_goal_s=viewpoints * sc.robot.cycle_time if reached else None,
            path_length_m=path_length,
            min_clearance_m=0.0 if collision else clearance,
            outcome=outcome,
            goal_error_m=goal_error,
            narrow_viewpoints=narrow,
            open_viewpoints=opened,
            fusions=fusions,
            empty_batches=empty,
            wrong_associations=wrong,
            max_nees=max_nees,
            false_goals=int(false_goal),
            nees_above=above,
            cycles=result_cycles,
            true_path=true_path,
        )

    def _true_start(
        self, x_est: FloatArray, cov: FloatArray, rng: np.random.Generator
    ) -> FloatArray:
        """The true start: the start estimate off by its sigmas times a standard normal draw
        (clipped at the scenario's ``truncate_sigma``)."""
        trunc = self.scenario.noise.truncate_sigma
        x_true = x_est.copy()
        e = rng.standard_normal(3)
        if trunc is not None:
            e = np.clip(e, -trunc, trunc)
        x_true[:3] += e * np.sqrt(np.diag(cov)[:3])
        return x_true

    def _execute(
        self, x_true: FloatArray, u_cmd: FloatArray, rng: np.random.Generator, fr: FloatArray
    ) -> _Executed:
        """The true base executes ``u_cmd`` from ``x_true``: the input drawn from Eq. (4)
        (truncated at the scenario's ``truncate_sigma``; a stop does not slip), and the arc,
        sampled at the fractions ``fr``, checked against the obstacle regions."""
        if u_cmd[0] != 0.0:  # a step (reverse: the planner's back-up manoeuvre)
            u_exec = motion.sample_input(
                u_cmd, self.noise, rng, self.scenario.noise.truncate_sigma
            )
        else:
            u_exec = np.array([0.0, 0.0, u_cmd[2]])
        x_next = motion.motion_model(x_true, u_exec, self.d)
        if u_exec[0] == 0.0:
            return _Executed(x_next, 0.0, [], math.inf, False)
        travel = abs(float(u_exec[0]))
        if not len(self.map.components):
            return _Executed(x_next, travel, [x_next[:2].copy()], math.inf, False)
        pts = arc_points(x_true[:3][None], u_exec[1:2], u_exec[0:1], fr, self.d)[0]
        line = LineString(pts)
        hit = bool(len(self.map.tree.query(line, predicate='intersects')))
        clearance = float(shapely.distance(self.map.obstacle_regions, line))
        return _Executed(x_next, travel, list(pts[1:]), clearance, hit)

    def _observe(
        self, x_true: FloatArray, ids: Sequence[int], rng: np.random.Generator
    ) -> list[ekf.LandmarkObservation]:
        if not ids:
            return []
        pos = self._positions(ids)
        hidden = self.planner.landmarks.occluded(x_true, pos)
        out = []
        for lid, lm, h in zip(ids, pos, hidden, strict=True):
            if h:
                continue
            o = ekf.simulate_observation(
                x_true,
                lm,
                self.rig,
                self.scenario.noise.sigma_pixel,
                rng,
                quantize=True,
                image_width=self.scenario.camera.image_width,
                landmark_id=int(lid),
            )
            if o is not None:
                out.append(o)
        return out


# --- many runs -------------------------------------------------------------------------------


def run_seed(seed: int, index: int) -> np.random.Generator:
    """The generator of run ``index`` under ``seed`` (independent of how many runs there are)."""
    return np.random.default_rng([seed, index])


def evaluate(
    sim: Simulator,
    kind: str,
    runs: int,
    seed: int = 0,
    progress: bool = False,
    jobs: int = 1,
) -> tuple[dict[str, object], list[RunResult]]:
    """``runs`` seeded runs of planner ``kind``: the summary JSON (docs/interfaces.md) and the
    results.

    ``jobs`` > 1 spreads the runs over that many worker processes (forked, so each inherits
    ``sim`` as built). Run ``i`` depends on ``run_seed(seed, i)`` alone (the planner is reset
    at the start of every run), and results come back in run order, so the summary and the
    results are identical for every ``jobs`` (``test_evaluate``)."""
    from tqdm import tqdm

    tqdm.monitor_interval = 0  # no monitor thread: the worker processes are forked
    seeds = [run_seed(seed, i) for i in range(runs)]

    def bar() -> tqdm[NoReturn]:  # a bar without an iterable, updated by hand
        return tqdm(
            total=runs,
            desc=f'{sim.scenario.name}/{kind}',
            unit='run',
            file=sys.stderr,
            disable=not progress,
            leave=False,
        )

    results: list[RunResult] = []
    if jobs <= 1 or runs < 2:
        with bar() as b:
            for s in seeds:
                results.append(sim.run(kind, s))
                b.update()
    else:
        import multiprocessing

        global _WORKER
        _WORKER = (sim, kind)
        chunk = max(1, min(8, runs // (4 * jobs)))
        try:
            # the workers are forked before this call's progress bar exists
            with multiprocessing.get_context('fork').Pool(min(jobs, runs)) as pool, bar() as b:
                for result in pool.imap(_worker_run, seeds, chunksize=chunk):
                    results.append(result)
                    b.update()
        finally:
            _WORKER = None
    return summarize(sim.scenario.name, kind, results), results


# the simulator and planner kind a forked worker of evaluate() runs (set before the fork)
_WORKER: tuple[Simulator, str] | None = None


def _worker_run(rng: np.random.Generator) -> RunResult:
    assert _WORKER is not None
    sim, kind = _WORKER
    return sim.run(kind, rng)


def default_jobs() -> int:
    """The CPUs this process may run on (``--jobs`` default)."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def jobs_arg(parser: argparse.ArgumentParser, jobs: int | None) -> int:
    """A command's ``--jobs``: refused below 1 (through ``parser``), default the CPUs
    available (:func:`default_jobs`)."""
    if jobs is not None and jobs < 1:
        parser.error('--jobs must be >= 1')
    return default_jobs() if jobs is None else jobs


def summarize(scenario: str, kind: str, results: Sequence[RunResult]) -> dict[str, object]:
    """The summary JSON (docs/interfaces.md): means over runs (time to goal: over the runs that got
    there), min_clearance_m the smallest over all runs (:func:`run_summary.summarize`)."""
    return run_summary.summarize(scenario, [r.as_dict() for r in results], kind)


# --- plot ------------------------------------------------------------------------------------


def plot_run(sim: Simulator, result: RunResult, path: str | Path, title: str = '') -> None:
    """Draw one recorded run like Fig. 8 / 11 (:mod:`viewplan_ros.evaluation.plot`): map,
    obstacle, enlarged and narrow regions, target trajectory, viewpoints with their predicted
    (outer) and estimated (inner) 3-sigma ellipses and lines of sight to the landmarks observed
    there, true path."""
    from viewplan_ros.evaluation import plot

    fig, (ax,) = plot.new_figure((11, 6))
    plot.draw_map(ax, sim.scenario, sim.map)
    tb = sim.planner.table
    plot.draw_target_trajectory(ax, tb.pts[: tb.n_goal])
    plot.draw_true_path(ax, np.asarray(result.true_path))
    plot.draw_estimates(ax, result.cycles)
    landmarks = sim.planner.landmarks
    plot.draw_sight_lines(
        ax,
        (
            (c.truth, landmarks.positions_of([lid])[0])
            for c in result.cycles
            for lid in c.landmarks
        ),
    )
    plot.finish_map(
        ax, title or f'{sim.scenario.name}: {result.viewpoints} viewpoints, {result.outcome}'
    )
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.12), ncol=7, fontsize=8)
    plot.save_figure(fig, path, dpi=120)


# --- command line ----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='viewplan-evaluate',
        description='Monte Carlo evaluation of the viewpoint planners (no DDS).',
    )
    parser.add_argument('--scenario', required=True, metavar='FILE', help='scenario YAML file')
    parser.add_argument('--planner', required=True, choices=PLANNERS)
    parser.add_argument(
        '--perception',
        choices=sim_perception.PERCEPTIONS,
        default=EvalConfig.perception,
        help='rendered (default): images rendered from the truth, the segment detector and the '
        "localizer's own fusion, as over DDS; ideal: the planned landmarks observed with their "
        'right ids (isolates the planner)',
    )
    parser.add_argument('--runs', type=int, default=100, metavar='N', help='runs (default 100)')
    parser.add_argument('--seed', type=int, default=0, metavar='N', help='base seed (default 0)')
    parser.add_argument('--summary', metavar='FILE.json', help='write the summary JSON here')
    parser.add_argument('--plot', metavar='FILE.png', help='draw the first run like Fig. 8/11')
    parser.add_argument(
        '--spacing',
        type=float,
        default=EvalConfig.spacing,
        metavar='M',
        help=f'fixed planner: metres between viewpoints (default {EvalConfig.spacing})',
    )
    parser.add_argument(
        '--threshold',
        type=float,
        default=EvalConfig.threshold,
        metavar='M',
        help='threshold planner: bound on the 3-sigma semi-major axis [m] '
        f'(default {EvalConfig.threshold})',
    )
    parser.add_argument(
        '--k-sigma', type=float, default=PlannerConfig.k_sigma, metavar='K',
        help=f'online planner: k of the estimate\'s k-sigma ellipse in the worst positions '
        f'({PlannerConfig.k_sigma:g}; the input adds its truncated box)',
    )  # fmt: skip
    parser.add_argument(
        '--jobs',
        type=int,
        default=None,
        metavar='N',
        help='worker processes (default: the CPUs available); results do not depend on it',
    )
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the evaluation; exit 0 on success, 2 on a bad scenario or argument."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error('--runs must be >= 1')
    if not args.spacing > 0.0:
        parser.error('--spacing must be > 0')
    if not args.threshold > 0.0:
        parser.error('--threshold must be > 0')
    if not args.k_sigma > 0.0:
        parser.error('--k-sigma must be > 0')
    jobs = jobs_arg(parser, args.jobs)
    try:
        scenario = load_scenario(args.scenario)
        sim = Simulator(
            scenario,
            planner_config=PlannerConfig(k_sigma=args.k_sigma),
            config=EvalConfig(
                spacing=args.spacing, threshold=args.threshold, perception=args.perception
            ),
        )
    except ViewplanError as exc:
        print(f'viewplan-evaluate: error: {exc}', file=sys.stderr)
        return 2
    summary, _ = evaluate(
        sim, args.planner, args.runs, args.seed, progress=not args.no_progress, jobs=jobs
    )
    text = json.dumps(summary, indent=1)
    if args.summary:
        Path(args.summary).write_text(text + '\n', encoding='utf-8')
    brief = {k: v for k, v in summary.items() if k != 'per_run'}
    print(json.dumps(brief))
    if args.plot:
        result = sim.run(args.planner, run_seed(args.seed, 0), record=True)
        plot_run(
            sim, result, args.plot, f'{scenario.name} / {args.planner}, run 0 (seed {args.seed})'
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
