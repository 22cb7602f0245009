"""Across hosts: the simulator in one network namespace, vision in another, over a veth pair.

As root, the test makes two network namespaces joined by a veth pair (names unique to this
process; 10.213.0.1/24 and 10.213.0.2/24, private to the pair), then runs two
``viewplan-bringup --nodes`` on one domain, ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``:
``base_sim,stereo_camera_sim`` in the first, ``segment_detector,localizer,planner`` in the
second. Both namespaces have only ``lo`` and their end of the veth, so everything the two halves
exchange (discovery by Fast DDS's default multicast, then images, detections, poses, commands
and ``/clock``) crosses that link; the test also checks from the veth's byte counters that the
images did. The namespaces (and with them the veth) are removed afterwards, even on failure.
See docs/offboard.md.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from viewplan_ros.cli.bringup import NODES, missing_modules
from viewplan_ros.core.scenario import load_scenario

IP = shutil.which('ip')
pytestmark = [
    pytest.mark.skipif(
        os.geteuid() != 0, reason='needs root: creates network namespaces and a veth pair'
    ),
    pytest.mark.skipif(IP is None, reason="needs iproute2's `ip` (ip netns) on PATH"),
    pytest.mark.skipif(bool(missing_modules(NODES)), reason='node modules not written yet'),
]

SIM_NODES = 'base_sim,stereo_camera_sim'
VISION_NODES = 'segment_detector,localizer,planner'
SIM_ADDR, VISION_ADDR = '10.213.0.1', '10.213.0.2'
WALL_TIMEOUT = 75  # each bringup's own --timeout; the test's bound is WALL_TIMEOUT + 30
_serial = itertools.count()


@dataclass(frozen=True)
class Link:
    """Two network namespaces and the veth pair that joins them."""

    sim_ns: str
    vision_ns: str
    sim_dev: str
    vision_dev: str


def _ip(*args: str) -> None:
    proc = subprocess.run([IP, *args], capture_output=True, text=True, timeout=20)  # type: ignore[list-item]
    if proc.returncode != 0:
        raise RuntimeError(f'ip {" ".join(args)}: {proc.stderr.strip()}')


def _tx_bytes(ns: str, dev: str) -> int:
    out = subprocess.run(
        [IP, '-n', ns, '-s', '-j', 'link', 'show', dev],  # type: ignore[list-item]
        capture_output=True,
        text=True,
        timeout=20,
        check=True,
    ).stdout
    return int(json.loads(out)[0]['stats64']['tx']['bytes'])


def _kill_namespace_processes(ns: str) -> None:
    """SIGKILL what is left in one of our namespaces (only this test's children run there)."""
    out = subprocess.run(
        [IP, 'netns', 'pids', ns],  # type: ignore[list-item]
        capture_output=True,
        text=True,
        timeout=20,
    ).stdout
    for pid in out.split():
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass


@pytest.fixture
def link() -> Iterator[Link]:
    """The two namespaces and the veth, made here and always removed."""
    tag = f'{os.getpid()}x{next(_serial)}'
    ln = Link(f'vp_sim_{tag}', f'vp_vision_{tag}', f'vps{tag}'[:15], f'vpv{tag}'[:15])
    made: list[str] = []
    try:
        for ns in (ln.sim_ns, ln.vision_ns):
            _ip('netns', 'add', ns)
            made.append(ns)
        _ip('link', 'add', ln.sim_dev, 'type', 'veth', 'peer', 'name', ln.vision_dev)
        made.append('veth')
        for ns, dev, addr in (
            (ln.sim_ns, ln.sim_dev, SIM_ADDR),
            (ln.vision_ns, ln.vision_dev, VISION_ADDR),
        ):
            _ip('link', 'set', dev, 'netns', ns)
            _ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
            _ip('-n', ns, 'link', 'set', 'lo', 'up')  # DDS talks to itself over lo as well
            _ip('-n', ns, 'link', 'set', dev, 'up')
        yield ln
    finally:
        for ns in made:
            if ns != 'veth':
                _kill_namespace_processes(ns)
                subprocess.run([IP, 'netns', 'del', ns], capture_output=True, timeout=20)  # type: ignore[list-item]
        if 'veth' in made:  # deleting a namespace deletes its veth end, and so the pair; if the
            # pair never left the root namespace, delete it here
            subprocess.run([IP, 'link', 'del', ln.sim_dev], capture_output=True, timeout=20)  # type: ignore[list-item]


def _bringup(
    ns: str, nodes: str, scenario: Path, out: Path, env: dict[str, str]
) -> subprocess.Popen[str]:
    out.mkdir()
    cmd = [IP, 'netns', 'exec', ns, sys.executable, '-m', 'viewplan_ros.cli.bringup']
    cmd += ['--scenario', str(scenario), '--nodes', nodes, '--discovery', 'subnet', '--seed', '0']
    cmd += ['--timeout', str(WALL_TIMEOUT), '--summary', str(out / 'summary.json')]
    cmd += ['--log-dir', str(out / 'logs')]
    return subprocess.Popen(
        cmd,  # type: ignore[arg-type]
        env=env,
        cwd=out,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def test_corridor_across_a_veth_link(
    tmp_path: Path, repo: Path, ros_env: dict[str, str], link: Link
) -> None:
    """corridor_8m with the simulator and vision in two network namespaces: the goal is reached
    without collision, and the camera's images crossed the veth."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    env = dict(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')
    tx0 = _tx_bytes(link.sim_ns, link.sim_dev)
    vision = _bringup(link.vision_ns, VISION_NODES, scenario, tmp_path / 'vision', env)
    sim = _bringup(link.sim_ns, SIM_NODES, scenario, tmp_path / 'sim', env)
    outputs: dict[str, tuple[int | None, str]] = {}
    try:
        for name, proc in (('sim', sim), ('vision', vision)):
            try:
                _out, err = proc.communicate(timeout=WALL_TIMEOUT + 30)
            except subprocess.TimeoutExpired:
                proc.kill()
                _out, err = proc.communicate()
            outputs[name] = (proc.returncode, err)
    finally:
        for proc in (sim, vision):
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    tx = _tx_bytes(link.sim_ns, link.sim_dev) - tx0

    report = '\n'.join(f'--- {n} (exit {c}):\n{e[-2000:]}' for n, (c, e) in outputs.items())
    assert outputs['sim'][0] == 0, report
    assert outputs['vision'][0] == 0, report
    for side in ('sim', 'vision'):  # both monitors saw the true pose reach the goal
        s = json.loads((tmp_path / side / 'summary.json').read_text())
        assert s['reached_goal'] == 1 and s['collisions'] == 0, (side, s)
    run = json.loads((tmp_path / 'sim' / 'summary.json').read_text())['per_run'][0]
    assert run['viewpoints'] >= 3
    camera = load_scenario(scenario).camera
    image_bytes = 2 * camera.image_width * camera.image_height  # one mono8 pair per viewpoint
    assert tx >= run['viewpoints'] * image_bytes, (tx, run['viewpoints'], image_bytes)
    print(f'netns: goal, {run["viewpoints"]} viewpoints, {tx} bytes sent over the veth (sim side)')
