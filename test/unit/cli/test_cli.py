"""Command-line conventions shared by every tool."""

from __future__ import annotations

import pytest

from viewplan_ros.cli.common import run_cli, strip_ros_args
from viewplan_ros.core.errors import ScenarioError


@pytest.mark.parametrize(
    ('argv', 'expected'),
    [
        (['--scenario', 'a.yaml'], ['--scenario', 'a.yaml']),
        (['--scenario', 'a.yaml', '--ros-args', '-r', '__ns:=/r1'], ['--scenario', 'a.yaml']),
        (['--ros-args', '-p', 'x:=1', '--', '--quick'], ['--quick']),
        (['--ros-args'], []),
    ],
)
def test_strip_ros_args(argv, expected) -> None:
    """ROS arguments are removed; everything else is kept in order."""
    assert strip_ros_args(argv) == expected


def test_user_error_is_one_line_and_status_2(capsys) -> None:
    """A ViewplanError becomes `error: ...` on stderr and exit status 2."""

    def main(args: list[str]) -> int:
        raise ScenarioError('x.yaml', 'robot.s_max', 'must be > 0, got -1')

    assert run_cli(main, ['--ros-args', '-p', 'a:=b']) == 2
    err = capsys.readouterr().err
    assert err == 'error: x.yaml: robot.s_max: must be > 0, got -1\n'


def test_arguments_reach_main() -> None:
    """The tool sees its own arguments only."""
    seen: list[list[str]] = []
    assert run_cli(lambda a: seen.append(a) or 0, ['--quick', '--ros-args', '-r', 'x:=y']) == 0
    assert seen == [['--quick']]


@pytest.mark.integration  # starts a process
def test_closed_pipe_is_quiet(repo) -> None:
    """`viewplan-plan ... | head -1` ends without a traceback."""
    import subprocess
    import sys

    scenario = repo / 'config' / 'scenarios' / 'lab_13m.yaml'
    cmd = f'{sys.executable} -m viewplan_ros.cli.plan --scenario {scenario} | head -1'
    result = subprocess.run(
        ['bash', '-c', cmd], capture_output=True, text=True, timeout=120, cwd=repo
    )
    assert result.stdout.startswith('scenario: lab_13m')
    assert 'Traceback' not in result.stderr, result.stderr
