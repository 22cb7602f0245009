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


if __name__ == '__main__':
    sys.exit(main())
