"""Precise exception types for errors a user can cause.

Every error a user can trigger (a bad scenario file, a bad parameter, an unreachable goal) raises
one of these, with a message that says what is wrong and where. Nodes and command-line tools log
the message once and exit non-zero; they never show a traceback for these.
"""

from __future__ import annotations


class ViewplanError(Exception):
    """Base class of every error a user of viewplan_ros can cause."""


class ScenarioError(ViewplanError):
    """A scenario file is missing, malformed, or describes an impossible mission.

    The message names the file, the key (a dotted path such as ``obstacles[2]``) and the problem.
    """

    def __init__(self, path: str, key: str, problem: str) -> None:
        self.path = path
        self.key = key
        self.problem = problem
        super().__init__(f'{path}: {key}: {problem}')


class PlanningError(ViewplanError):
    """No target trajectory or no safe step exists; the message says where and why."""


class ParameterError(ViewplanError):
    """A parameter value is out of range or of the wrong type."""
