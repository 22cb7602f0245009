"""Shared fixtures: an isolated DDS domain per test, and paths into the repository.

Tests mirror the package: test/unit/<layer>/ (core, estimation, planning, perception, ros,
evaluation, cli, sim) holds the fast tests of one layer, test/integration/ those that start
processes or talk DDS (a sweep over every shipped map runs its other maps as integration tests,
test/maps.py). The helpers numerics.py and ros_harness.py stay here in test/, on
sys.path through ``pythonpath = test`` (setup.cfg).
"""

from __future__ import annotations

import itertools
import multiprocessing.process
import os
import signal
import subprocess
from pathlib import Path

import pytest
from hypothesis import settings

# A shell without job control starts background commands with SIGINT ignored, and an ignored
# signal stays ignored across exec: every node and recorder the tests start would then ignore
# the SIGINT they are stopped with (CI ran `bash .ci/run` so, and every SIGINT case of
# test_bag_integrity failed while SIGTERM passed). Handled here, it is reset to the default
# action in each child, as under a terminal or ros2 launch (which handles SIGINT itself);
# viewplan-bringup does the same for its children.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# Property tests try the same cases in every run (a hash of each test seeds its search), so a
# run on a fresh clone repeats the last one; VIEWPLAN_HYPOTHESIS=explore searches anew each run.
settings.register_profile('repeatable', derandomize=True)
settings.register_profile('explore', derandomize=False)
settings.load_profile(os.environ.get('VIEWPLAN_HYPOTHESIS', 'repeatable'))

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / 'config' / 'scenarios'
INTEGRATION = Path(__file__).resolve().parent / 'integration'

# Domain ids 0..232 are valid; spread test processes over 100..199 by pid so that concurrent test
# runs on one machine (two CI jobs, a developer's run) rarely meet, and localhost-only discovery
# keeps all traffic on this machine. VIEWPLAN_TEST_DOMAINS=LO-HI pins a run to its own range, for
# developers who run several test sessions side by side.
_range = os.environ.get('VIEWPLAN_TEST_DOMAINS', '')
if _range:
    _lo, _hi = (int(v) for v in _range.split('-'))
else:
    _lo, _hi = 100, 199
_domains = itertools.count((os.getpid() % 50) * 2 if not _range else 0)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every test under test/integration/, and every test that takes ``ros_env`` (it starts ROS
    processes or talks DDS), gets the ``integration`` marker (``pytest -m "not integration"``
    runs the others). Tests elsewhere that start processes without ``ros_env`` carry the marker
    themselves; :func:`_unit_tests_start_no_process` fails those that forget."""
    for item in items:
        if 'ros_env' in getattr(item, 'fixturenames', ()) or item.path.is_relative_to(INTEGRATION):
            item.add_marker(pytest.mark.integration)


@pytest.fixture(autouse=True)
def _unit_tests_start_no_process(
    request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A test without the ``integration`` marker that starts a process (subprocess, a
    multiprocessing worker) fails and says so: the fast tier stays in one process."""
    if request.node.get_closest_marker('integration') is not None:
        return

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise AssertionError(
            f'{request.node.nodeid} starts a process: mark it @pytest.mark.integration'
        )

    monkeypatch.setattr(subprocess.Popen, '_execute_child', refuse)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, 'start', refuse)


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for a child ROS process on its own domain, discovering only localhost."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(_lo + next(_domains) % (_hi - _lo + 1))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env['PYTHONUNBUFFERED'] = '1'
    return env


@pytest.fixture
def repo() -> Path:
    """The repository root."""
    return REPO
