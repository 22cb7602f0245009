"""Benchmark: the rendered-perception Monte Carlo (``viewplan-evaluate --perception rendered``).

Throughput of :func:`viewplan_ros.evaluation.monte_carlo.evaluate` with the online planner on
``corridor_8m``, seed 0, spread over 2 worker processes (``--jobs 2``): runs per second of wall
time, from the call to its summary (the forks and the pool included; building the
:class:`Simulator` -- the target trajectory, the planner tables, the renderer and the detector,
done once per command -- is not). Every viewpoint of a run renders the stereo pair, runs the
segment detector and fuses in the localizer core, as over DDS
(:mod:`viewplan_ros.evaluation.sim_perception`). Target >= 10 runs/s.

The machine's 1-minute load average when the measurement starts is reported beside it: on a
2-core machine shared with other work the figure says little unless that is below about 0.5.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from viewplan_ros.cli.benchmarks import Row
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.evaluation.monte_carlo import EvalConfig, Simulator, evaluate

_SCENARIO = Path(__file__).resolve().parents[3] / 'config' / 'scenarios' / 'corridor_8m.yaml'
JOBS = 2
TARGET_RUNS_PER_S = 10.0


def run(quick: bool = False) -> list[Row]:
    """Runs per second of the rendered-perception Monte Carlo on corridor_8m, 2 processes."""
    sim = Simulator(load_scenario(_SCENARIO), config=EvalConfig(perception='rendered'))
    runs = 8 if quick else 80
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    evaluate(sim, 'online', runs, seed=0, jobs=JOBS)
    rate = runs / (time.perf_counter() - t0)
    return [
        Row(
            'evaluate',
            f'rendered-perception Monte Carlo, corridor_8m, {JOBS} processes',
            rate,
            'runs/s',
            f'>= {TARGET_RUNS_PER_S:g} runs/s',
            rate >= TARGET_RUNS_PER_S,
        ),
        Row('evaluate', 'load average (1 min) when that started', load, ''),
    ]
