"""Benchmark: on-line viewpoint + landmark planning (3.2, 3.3) and the Monte Carlo evaluation.

* one planning cycle (:meth:`~viewplan_ros.planning.viewpoint.ViewpointPlanner.plan`, landmarks
  included) on ``corridor_8m``, from the estimates (e4) that closed-loop runs actually meet: median
  and 99th percentile (targets 2 ms and 10 ms);
* ``viewplan-evaluate`` throughput on ``corridor_8m``, online planner, ideal perception (target
  20 runs/s): one worker process per available CPU (``--jobs``), and in one process (per wall
  and per CPU second); and with rendered perception, as the command runs by default (target
  10 runs/s on the available CPUs);
* viewpoints on an open stretch (a straight 20 m trajectory with nothing near it) against the lower
  bound ``ceil(length / s_max)`` (target 1.25x), and on ``open_hall``;
* scale: the planning cycle on generated maps with 10, 100 and 1000 obstacles and as many
  landmarks (the cost must grow far slower than the map).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from viewplan_ros.cli.benchmarks import Row, time_calls
from viewplan_ros.core import motion
from viewplan_ros.core.scenario import Scenario, load_scenario, paper_settings, parse_scenario
from viewplan_ros.evaluation.monte_carlo import (
    EvalConfig,
    Simulator,
    default_jobs,
    evaluate,
    run_seed,
)
from viewplan_ros.planning.trajectory import TargetTrajectory
from viewplan_ros.planning.viewpoint import ViewpointPlanner

SCENARIOS = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'
SECTION = 'planner'


def _base(name: str, obstacles: list, landmarks: list, goal: tuple[float, float]) -> Scenario:
    return parse_scenario(
        {
            'name': name,
            **paper_settings(),
            'start': {'x': 0, 'y': 0, 'theta_deg': 0},
            'goal': {'x': goal[0], 'y': goal[1]},
            'obstacles': obstacles,
            'landmarks': [
                {'id': i + 1, 'x': float(x), 'y': float(y), 'z_min': 0.2, 'z_max': 1.8}
                for i, (x, y) in enumerate(landmarks)
            ],
        },
        f'<generated {name}>',
    )


def open_stretch(length: float = 20.0) -> Scenario:
    """A straight run with no obstacle within 3 m and landmarks every 2 m on both sides."""
    lms = [(x, side * 3.0) for x in np.arange(1.0, length + 2.0, 2.0) for side in (1, -1)]
    return _base('open_stretch', [], lms, (length, 0.0))


def generated_map(n: int, seed: int = 0) -> Scenario:
    """``n`` square obstacles of 0.4 m scattered over a square area that grows with ``n`` at a
    constant density (one per 4 m^2, none within 1.2 m of the straight trajectory from (0, 0) to
    (8, 0)), one landmark on each: the robot's surroundings are alike, the map grows."""
    rng = np.random.default_rng(seed)
    side = math.sqrt(4.0 * n) + 4.0
    obstacles: list[list[list[float]]] = []
    landmarks: list[tuple[float, float]] = []
    while len(obstacles) < n:
        cx, cy = rng.uniform(-2.0, side), rng.uniform(-0.5 * side, 0.5 * side)
        if abs(cy) < 1.2 + 0.2:
            continue
        h = 0.2
        obstacles.append([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]])
        landmarks.append((cx - h, cy - h if cy > 0 else cy + h))
    return _base(f'generated_{n}', obstacles, landmarks, (8.0, 0.0))


def _states(sim: Simulator, runs: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The estimates (e4) at which closed-loop runs planned."""
    out = []
    for i in range(runs):
        r = sim.run('online', run_seed(123, i), record=True)
        for c in r.cycles:
            x, cov = motion.predict(c.estimate, c.estimate_cov, c.command, sim.d, sim.noise, True)
            out.append((x, cov))
    return out


def _cycle_times(planner: ViewpointPlanner, states: list, repeats: int) -> np.ndarray:
    times = []
    for _ in range(repeats):
        for x, cov in states:
            t0 = time.perf_counter()
            planner.plan(x, cov)
            times.append(time.perf_counter() - t0)
    return np.array(times)


def _planner_call(vp: ViewpointPlanner, x: np.ndarray, cov: np.ndarray):  # noqa: ANN202
    return lambda: vp.plan(x, cov)


def run(quick: bool = False) -> list[Row]:
    """The planner rows of the benchmark table."""
    rows: list[Row] = []
    sc = load_scenario(SCENARIOS / 'corridor_8m.yaml')
    straight = TargetTrajectory.straight((sc.start.x, sc.start.y), sc.goal)
    sim = Simulator(sc, straight, config=EvalConfig(perception='ideal'))
    states = _states(sim, 2 if quick else 10)
    c0 = time.process_time()
    t = _cycle_times(sim.planner, states, 1 if quick else 3) * 1e3
    cpu = (time.process_time() - c0) * 1e3 / len(t)
    med, p99 = float(np.median(t)), float(np.percentile(t, 99))
    rows.append(Row(SECTION, 'planning cycle, corridor_8m, median', med, 'ms', '<= 2', med <= 2))
    rows.append(Row(SECTION, 'planning cycle, corridor_8m, p99', p99, 'ms', '<= 10', p99 <= 10))
    # wall time suffers from other processes on a shared machine; CPU time much less so
    rows.append(Row(SECTION, 'planning cycle, corridor_8m, mean CPU time', cpu, 'ms'))

    n = 10 if quick else 100
    jobs = default_jobs()
    t0 = time.perf_counter()
    evaluate(sim, 'online', 2 * n, seed=7, jobs=jobs)  # as viewplan-evaluate runs by default
    rate = 2 * n / (time.perf_counter() - t0)
    rows.append(Row(SECTION, f'evaluate throughput, corridor_8m online, {jobs} processes', rate,
                    'runs/s', '>= 20', rate >= 20))  # fmt: skip
    # the product's perception: rendered pairs, the detector and the localizer core
    seen = Simulator(sc, straight, config=EvalConfig(perception='rendered'))
    m = 5 if quick else 40
    t0 = time.perf_counter()
    evaluate(seen, 'online', 2 * m, seed=7, jobs=jobs)
    rate_r = 2 * m / (time.perf_counter() - t0)
    rows.append(Row(SECTION, f'evaluate throughput, rendered perception, {jobs} processes',
                    rate_r, 'runs/s', '>= 10', rate_r >= 10))  # fmt: skip
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(n):
        sim.run('online', run_seed(7, i))
    one = n / (time.perf_counter() - t0)
    cpu_rate = n / (time.process_time() - c0)
    rows.append(Row(SECTION, 'evaluate throughput, one process (--jobs 1)', one, 'runs/s'))
    rows.append(Row(SECTION, 'evaluate throughput per CPU second', cpu_rate, 'runs/s'))

    for scen in (open_stretch(), load_scenario(SCENARIOS / 'open_hall.yaml')):
        osim = Simulator(scen, config=EvalConfig(perception='ideal'))
        runs = [osim.run('online', run_seed(5, i)) for i in range(3 if quick else 20)]
        reached = [r for r in runs if r.reached_goal]
        bound = math.ceil(osim.planner.table.length / osim.s_max)
        ratio = float(np.mean([r.viewpoints for r in reached])) / bound if reached else math.inf
        target = '<= 1.25' if scen.name == 'open_stretch' else ''
        met = ratio <= 1.25 if target else None
        rows.append(
            Row(SECTION, f'viewpoints / ceil(L/s_max), {scen.name}', ratio, 'x', target, met)
        )

    base = None
    for n_obs in (10, 100, 1000):
        gsc = generated_map(n_obs)
        traj = TargetTrajectory.straight((0.0, 0.0), gsc.goal)
        vp = ViewpointPlanner(gsc, traj)
        xs = [
            (np.array([u, 0.05, 0.02, 0.0]), np.diag([v, v, 0.5 * v, 0.0]))
            for u in np.linspace(0.0, traj.length - 2.0, 8)
            for v in (1e-5, 3e-3)
        ]
        reps = 3 if quick else 15
        tt = np.concatenate([time_calls(_planner_call(vp, x, c), reps, 1) for x, c in xs]) * 1e3
        med = float(np.median(tt))
        base = base or med
        rows.append(
            Row(SECTION, f'planning cycle, {n_obs} obstacles + landmarks, median', med, 'ms',
                '' if n_obs == 10 else '<= 3x the 10-obstacle map',
                None if n_obs == 10 else med <= 3 * base)
        )  # fmt: skip
    return rows
