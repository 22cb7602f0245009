"""Benchmark: the whole system over DDS, from one recorded ``viewplan-bringup`` run.

* capture -> next command: for every viewpoint, the wall time from the recorder receiving the
  image pair captured there to it receiving the next ``command`` published after it (render,
  detection, fusion and planning in between). Receive times are the bag's log times, all
  taken by one process, so no clocks are compared across processes.
* speed-up: simulated seconds driven (first capture to the end of the run) per wall second
  over the same span.

The run goes on its own DDS domain (derived from this process's id) with localhost discovery.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from viewplan_ros.benchmarks import Row

REPO = Path(__file__).resolve().parents[2]


def _scenario(name: str) -> Path:
    here = REPO / 'config' / 'scenarios' / f'{name}.yaml'
    if here.is_file():
        return here
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory('viewplan_ros')) / 'config' / 'scenarios' / here.name


def measure(scenario: str = 'lab_13m', seed: int = 0, rate: float = 20.0) -> dict[str, float]:
    """Run bringup once with ``--record`` and return the figures (NaN when the run failed)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)

    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(150 + os.getpid() % 80)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bag'
        cmd = [
            sys.executable,
            '-m',
            'viewplan_ros.bringup',
            '--scenario',
            str(_scenario(scenario)),
            '--seed',
            str(seed),
            '--rate',
            str(rate),
            '--record',
            str(bag),
            '--log-dir',
            str(Path(tmp) / 'logs'),
            '--timeout',
            '300',
        ]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
        captures: list[int] = []
        commands: list[int] = []
        clock: list[tuple[int, float]] = []  # (log time [ns], simulated time [s])
        with Reader(bag) as reader:
            for conn, log_ns, raw in reader.messages():
                if conn.topic == '/stereo/left/image_raw':
                    captures.append(log_ns)
                elif conn.topic == '/command':
                    commands.append(log_ns)
                elif conn.topic == '/clock':
                    c = typestore.deserialize_cdr(raw, conn.msgtype).clock
                    clock.append((log_ns, c.sec + 1e-9 * c.nanosec))
    latencies = []
    cmd_ns = np.array(sorted(commands))
    for t in sorted(captures):
        later = cmd_ns[cmd_ns > t]
        if len(later):
            latencies.append((later[0] - t) * 1e-9)
    out = {'goal': float(proc.returncode == 0), 'viewpoints': float(len(captures))}
    out['latency_median_ms'] = 1e3 * float(np.median(latencies)) if latencies else float('nan')
    out['latency_p95_ms'] = (
        1e3 * float(np.percentile(latencies, 95)) if latencies else float('nan')
    )
    span = [(t, s) for t, s in clock if captures and t >= min(captures)]
    if len(span) >= 2 and span[-1][0] > span[0][0]:
        out['speedup'] = (span[-1][1] - span[0][1]) / ((span[-1][0] - span[0][0]) * 1e-9)
    else:
        out['speedup'] = float('nan')
    return out


def run(quick: bool = False) -> list[Row]:
    """One recorded lab_13m run (corridor_8m with ``quick``)."""
    name = 'corridor_8m' if quick else 'lab_13m'
    m = measure(name)
    lat = m['latency_median_ms']
    return [
        Row('system', f'{name} over DDS: goal reached (1 = yes)', m['goal'], ''),
        Row(
            'system',
            f'{name}: capture -> next command, median',
            lat,
            'ms',
            '<= 50 ms',
            bool(lat <= 50.0),
        ),
        Row('system', f'{name}: capture -> next command, p95', m['latency_p95_ms'], 'ms'),
        Row(
            'system',
            f'{name}: simulated / real time',
            m['speedup'],
            'x',
            '>= 10x',
            bool(m['speedup'] >= 10.0),
        ),
    ]
