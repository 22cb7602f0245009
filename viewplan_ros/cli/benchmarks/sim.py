"""Benchmark: the simulator (sim_nodes) — stereo rendering and the base core's simulated speed.

* render: median wall time of one noisy 640x480 rectified pair (``StereoRenderer.render``) of
  the ``corridor_8m`` scenario, from poses along the corridor; target <= 5 ms.
* base core: simulated seconds per wall second of :class:`sim_nodes.base_core.BaseCore` alone,
  stepped the way ``base_sim`` steps it (0.2 s of simulated time per tick, i.e. 20x real time at
  100 Hz, reading the true pose and the odometry with its Eq. (3) covariance at every tick),
  executing 1 m commands with collision checks; target >= 50x real time.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from sim_nodes.base_core import BaseCore
from sim_nodes.render import StereoRenderer
from viewplan_ros.cli.benchmarks import Row, time_calls
from viewplan_ros.core.scenario import Scenario, load_scenario

_SCENARIO = Path(__file__).resolve().parents[3] / 'config' / 'scenarios' / 'corridor_8m.yaml'


def _scenario() -> Scenario:
    return load_scenario(_SCENARIO)


def _render_rows(sc: Scenario, quick: bool) -> list[Row]:
    renderer = StereoRenderer(sc)
    rng = np.random.default_rng(0)
    poses = [
        np.array([x, 0.05, 0.02, phi]) for x in np.linspace(0.0, 7.0, 8) for phi in (-0.6, 0.6)
    ]
    k = iter(range(10**9))
    t = time_calls(lambda: renderer.render(poses[next(k) % len(poses)], rng), 30 if quick else 400)
    med = float(np.median(t)) * 1e3
    return [
        Row('sim', 'render 640x480 stereo pair, median', med, 'ms', '<= 5 ms', med <= 5.0),
        Row(
            'sim',
            'render 640x480 stereo pair, 95th percentile',
            float(np.percentile(t, 95)) * 1e3,
            'ms',
        ),
    ]


def _core_rows(sc: Scenario, quick: bool) -> list[Row]:
    # the corridor's robot, camera and noise, with one obstacle kept far away so that every
    # collision check still runs but a long drive never ends in a collision
    far = ((100.0, 100.0), (101.0, 100.0), (101.0, 101.0), (100.0, 101.0))
    open_sc = dataclasses.replace(sc, obstacles=(far,), landmarks=())
    dt = 0.2  # simulated seconds per tick (base_sim: rate_factor / publish_rate = 20 / 100)
    cycles = 40 if quick else 400
    core = BaseCore(open_sc, np.random.default_rng(0))
    core.start()
    t0 = time.perf_counter()
    sim0 = core.time
    stamp = 0.0
    for k in range(cycles):
        stamp += 1.0
        steer = 0.2 if (k // 10) % 2 == 0 else -0.2
        core.submit_command(np.array([1.0, steer, 0.0]), stamp)
        for _ in range(int(round(open_sc.robot.cycle_time / dt))):
            core.advance(dt)
            core.true_state  # noqa: B018 - what the node publishes every tick
            core.odometry()
    wall = time.perf_counter() - t0
    speedup = (core.time - sim0) / wall
    return [
        Row(
            'sim',
            'base core simulated / real time (0.2 s ticks)',
            speedup,
            'x',
            '>= 50x',
            speedup >= 50.0,
        )
    ]


def run(quick: bool = False) -> list[Row]:
    """Render time of a pair, and the base core's simulated-time speed-up."""
    sc = _scenario()
    return _render_rows(sc, quick) + _core_rows(sc, quick)
