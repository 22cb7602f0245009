"""Benchmark: the whole system over DDS, from one recorded ``viewplan-bringup`` run.

* capture -> next command: for every viewpoint, the wall time from the recorder receiving the
  image pair captured there to it receiving the next ``command`` published after it (render,
  detection, fusion and planning in between). Receive times are the bag's log times, all
  taken by one process, so no clocks are compared across processes.
* the chain, stage by stage (median over the viewpoints, the same bag's log times):
  trigger -> the first image of its pair (render and image transport), first -> second image
  (the detector starts on the second), second image -> ``detections`` stamped with it (detection),
  detections -> the next ``pose`` (fusion), that pose -> the next ``command`` (planning); with
  the transport between processes in each. The stages of one viewpoint add up to its trigger ->
  command time.
* the work inside the chain, stage by stage (median over the viewpoints, from the nodes' own
  diagnostics in the same bag, one sample per counted event): the camera's ``render_ms``, the
  detector's ``last_detect_ms``, the localizer's ``last_fuse_ms`` (a batch from receipt to its
  pose published) and the planner's ``last_plan_ms`` (a pose from receipt to its command
  published), each wall time inside one node's callback; a stage of the chain less its work is
  what the transport, the executors and the other processes on the same cores cost it.
* speed-up: simulated seconds driven (first capture to the end of the run) per wall second
  over the same span.
* ``--rate max`` (:func:`measure_max`): one corridor_8m ``viewplan-bringup --rate max`` run
  without a recording, timed from outside: from starting the process to its line
  ``bringup: viewpoint 0 at`` (start-up to the first viewpoint; target <= 2 s) and to its exit
  (end to end, start-up and shut-down included; target <= 5 s).

The runs go on ``$ROS_DOMAIN_ID`` when set, else on a domain derived from this process's id,
with localhost discovery.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from viewplan_ros.cli.benchmarks import Row

REPO = Path(__file__).resolve().parents[3]
# the chain's stages: (key, label), each from the previous stage's message to the next one's
STAGES = {
    'render': 'trigger -> first image (render)',
    'pair': 'first -> second image (pair)',
    'detect': 'second image -> detections (detect)',
    'fuse': 'detections -> pose (fuse)',
    'plan': 'pose -> command (plan)',
}
# the work inside the chain: stage -> (the node's counter of events, its figure of the last one)
WORK = {
    'render': ('pairs', 'render_ms'),
    'detect': ('pairs_processed', 'last_detect_ms'),
    'fuse': ('batches', 'last_fuse_ms'),
    'plan': ('plans', 'last_plan_ms'),
}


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

    env = _env()
    stages: dict[str, list[int]] = {k: [] for k in STAGES}
    work: dict[str, dict[str, float]] = {k: {} for k in WORK}  # stage -> {count: figure}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bag'
        cmd = [
            sys.executable,
            '-m',
            'viewplan_ros.cli.bringup',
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
        poses: list[int] = []
        clock: list[tuple[int, float]] = []  # (log time [ns], simulated time [s])
        by_stamp: dict[str, dict[int, int]] = {
            'trigger': {},
            'image': {},
            'right': {},
            'detections': {},
        }
        topics = {
            '/camera_trigger': 'trigger',
            '/stereo/left/image_raw': 'image',
            '/stereo/right/image_raw': 'right',
            '/detections': 'detections',
        }
        with Reader(bag) as reader:
            for conn, log_ns, raw in reader.messages():
                if conn.topic == '/stereo/left/image_raw':
                    captures.append(log_ns)
                elif conn.topic == '/command':
                    commands.append(log_ns)
                elif conn.topic == '/pose':
                    poses.append(log_ns)
                elif conn.topic == '/diagnostics':
                    msg = typestore.deserialize_cdr(raw, conn.msgtype)
                    for status in msg.status:  # type: ignore[attr-defined]  # rosbags: a message is object
                        _work_sample(work, {kv.key: kv.value for kv in status.values})
                elif conn.topic == '/clock':
                    c = typestore.deserialize_cdr(raw, conn.msgtype).clock  # type: ignore[attr-defined]  # rosbags: a message is object
                    clock.append((log_ns, c.sec + 1e-9 * c.nanosec))
                if conn.topic in topics:
                    h = typestore.deserialize_cdr(raw, conn.msgtype).header.stamp  # type: ignore[attr-defined]  # rosbags: a message is object
                    key = int(h.sec) * 1_000_000_000 + int(h.nanosec)
                    by_stamp[topics[conn.topic]].setdefault(key, log_ns)
    pose_ns, cmd_all = np.array(sorted(poses)), np.array(sorted(commands))
    for key, trig in by_stamp['trigger'].items():
        left, right = by_stamp['image'].get(key), by_stamp['right'].get(key)
        det = by_stamp['detections'].get(key)
        if left is None or right is None or det is None:
            continue
        first, second = min(left, right), max(left, right)
        after = pose_ns[pose_ns > det]
        if not len(after):
            continue
        cmd = cmd_all[cmd_all > after[0]]
        if not len(cmd):
            continue
        for name, (a, b) in zip(
            STAGES,
            (
                (trig, first),
                (first, second),
                (second, det),
                (det, after[0]),
                (after[0], cmd[0]),
            ),
            strict=True,
        ):
            stages[name].append(b - a)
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
    for name, values in stages.items():
        out[f'stage_{name}_ms'] = 1e-6 * float(np.median(values)) if values else float('nan')
    for name, samples in work.items():
        figures = list(samples.values())
        out[f'work_{name}_ms'] = float(np.median(figures)) if figures else float('nan')
    span = [(t, s) for t, s in clock if captures and t >= min(captures)]
    if len(span) >= 2 and span[-1][0] > span[0][0]:
        out['speedup'] = (span[-1][1] - span[0][1]) / ((span[-1][0] - span[0][0]) * 1e-9)
    else:
        out['speedup'] = float('nan')
    return out


def _work_sample(work: dict[str, dict[str, float]], values: dict[str, str]) -> None:
    """Add one node's diagnostics ``values`` to ``work``: its figure of the last event, once
    per value of its event counter (the nodes publish diagnostics on a timer too)."""
    for stage, (count_key, figure_key) in WORK.items():
        if count_key in values and figure_key in values:
            try:
                count, figure = int(values[count_key]), float(values[figure_key])
            except ValueError:
                continue
            if count > 0:
                work[stage].setdefault(str(count), figure)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 80))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def measure_max(scenario: str = 'corridor_8m', seed: int = 0) -> dict[str, float]:
    """One ``viewplan-bringup --rate max`` run, no recording, timed from outside [s]."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, '-m', 'viewplan_ros.cli.bringup_cli', '--scenario']
        cmd += [str(_scenario(scenario)), '--seed', str(seed), '--rate', 'max']
        cmd += ['--log-dir', str(Path(tmp) / 'logs'), '--timeout', '120']
        first: list[float] = []
        t0 = time.monotonic()
        proc = subprocess.Popen(
            cmd,
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )

        def watch() -> None:
            assert proc.stderr is not None
            for line in proc.stderr:
                if not first and line.startswith('bringup: viewpoint 0 at'):
                    first.append(time.monotonic() - t0)

        reader = threading.Thread(target=watch, daemon=True)
        reader.start()
        try:
            code = proc.wait(timeout=300)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        total = time.monotonic() - t0
        reader.join(timeout=5)
    return {
        'goal': float(code == 0),
        'first_viewpoint_s': first[0] if first else float('nan'),
        'total_s': total,
    }


def run(quick: bool = False) -> list[Row]:
    """One recorded lab_13m run (corridor_8m with ``quick``), then a corridor_8m --rate max."""
    name = 'corridor_8m' if quick else 'lab_13m'
    m = measure(name)
    lat = m['latency_median_ms']
    fast = measure_max()
    vp0, total = fast['first_viewpoint_s'], fast['total_s']
    stages = [
        Row('system', f'{name}: chain, {label}, median', m[f'stage_{key}_ms'], 'ms')
        for key, label in STAGES.items()
    ]
    stages += [
        Row('system', f'{name}: work inside, {key} ({figure}), median', m[f'work_{key}_ms'], 'ms')
        for key, (_, figure) in WORK.items()
    ]
    return [
        Row('system', f'{name} over DDS: goal reached (1 = yes)', m['goal'], ''),
        Row(
            'system',
            f'{name}: capture -> next command, median',
            lat,
            'ms',
            '<= 15 ms',
            bool(lat <= 15.0),
        ),
        Row('system', f'{name}: capture -> next command, p95', m['latency_p95_ms'], 'ms'),
        *stages,
        Row(
            'system',
            f'{name}: simulated / real time',
            m['speedup'],
            'x',
            '>= 10x',
            bool(m['speedup'] >= 10.0),
        ),
        Row('system', 'corridor_8m --rate max: goal reached (1 = yes)', fast['goal'], ''),
        Row(
            'system',
            'corridor_8m --rate max: start -> viewpoint 0',
            vp0,
            's',
            '<= 2 s',
            bool(vp0 <= 2.0),
        ),
        Row(
            'system',
            'corridor_8m --rate max: end to end, start-up included',
            total,
            's',
            '<= 5 s',
            bool(total <= 5.0),
        ),
    ]
