"""Console entry point of ``viewplan-bringup``: signal handlers before the heavy imports.

A Ctrl-C or SIGTERM that arrives while :mod:`viewplan_ros.cli.bringup` is still importing numpy,
yaml and the library would otherwise end in a ``KeyboardInterrupt`` traceback (or an abrupt kill
with no message). Here the handlers are installed first; the signals they catch are handed to
:func:`viewplan_ros.cli.bringup.main` (and so to its ``Supervisor``), which ends ``interrupted``
before starting anything when one came.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Sequence
from types import FrameType
from typing import NoReturn

_T0 = time.monotonic()  # the start, for bringup's "viewpoint 0 at ... s wall"


def main(argv: Sequence[str] | None = None) -> int:
    """Install the signal handlers, import bringup, and run it.

    The handler records the signals in a list of this call's own and stays installed until
    bringup's :class:`~viewplan_ros.cli.bringup.Supervisor` installs its handler, which records
    into the same list: a signal at any moment of start-up reaches the supervisor."""
    early: list[int] = []

    def on_early_signal(signum: int, _frame: FrameType | None) -> None:
        early.append(signum)

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_early_signal)
    from viewplan_ros.cli import bringup

    return bringup.main(argv, signals=early, t_start=_T0)


def console() -> NoReturn:
    """The console script: :func:`main`, then the process ends with its status. After a run
    (rclpy imported) Python's teardown of every module is skipped, as the nodes skip it
    (:func:`viewplan_ros.ros.node_common.exit_process`: the outputs are written and flushed,
    the children gone); without one (a usage or scenario error) it exits as usual."""
    status = main()
    if 'rclpy' in sys.modules:
        from viewplan_ros.ros.node_common import exit_process

        exit_process(status)
    sys.exit(status)


if __name__ == '__main__':
    console()
