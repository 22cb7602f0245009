"""Shared behaviour of the command-line tools (viewplan-plan, -evaluate, -bench, -replay).

* ``--ros-args ...`` (and an optional closing ``--``) is accepted and ignored, so each tool also
  runs as ``ros2 run viewplan_ros <tool> ... --ros-args ...`` like the nodes.
* A closed pipe on stdout (``| head``) ends the tool quietly with status 0.
* A user error (:class:`~viewplan_ros.core.errors.ViewplanError`: bad scenario, unreachable goal,
  bad parameter) prints one line, ``error: <what and where>``, and exits with status 2; no
  traceback.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence

from viewplan_ros.core.errors import ViewplanError


def strip_ros_args(argv: Sequence[str]) -> list[str]:
    """``argv`` without the ROS arguments (``--ros-args`` up to ``--`` or the end)."""
    out: list[str] = []
    inside = False
    for arg in argv:
        if arg == '--ros-args':
            inside = True
        elif inside and arg == '--':
            inside = False
        elif not inside:
            out.append(arg)
    return out


def run_cli(main: Callable[[list[str]], int], argv: Sequence[str] | None = None) -> int:
    """Run a tool's ``main`` on ``argv`` (default ``sys.argv[1:]``) with the rules above."""
    args = strip_ros_args(sys.argv[1:] if argv is None else argv)
    try:
        return main(args)
    except ViewplanError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`viewplan-plan ... | head`): not an error of ours; keep Python
        # from failing again while it flushes stdout at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
