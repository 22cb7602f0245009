"""Console entry point of ``viewplan-bringup``: signal handlers before the heavy imports.

A Ctrl-C or SIGTERM that arrives while :mod:`viewplan_ros.cli.bringup` is still importing numpy,
yaml and the library would otherwise end in a ``KeyboardInterrupt`` traceback (or an abrupt kill
with no message). Here the handlers are installed first; a signal that arrives before
:func:`viewplan_ros.cli.bringup.main` runs is handed to it, and it ends ``interrupted`` before
starting anything.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Sequence
from types import FrameType

_T0 = time.monotonic()  # the start, for bringup's "viewpoint 0 at ... s wall"

_early: list[int] = []


def _on_early_signal(signum: int, _frame: FrameType | None) -> None:
    _early.append(signum)


def main(argv: Sequence[str] | None = None) -> int:
    """Install the signal handlers, import bringup, and run it."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _on_early_signal)
    from viewplan_ros.cli import bringup

    bringup.T_START = _T0
    # from here on bringup's own handler collects the signals (main keeps it while it runs)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, bringup._on_signal)
    bringup._signals.extend(_early)
    return bringup.main(argv)


if __name__ == '__main__':
    sys.exit(main())
