"""The planner node's command policy (viewplan_ros.planning.command_policy) without DDS: one test
per rule of the node's module text, with a scripted planner in place of the viewpoint planner."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from viewplan_ros.planning.command_policy import (
    Command,
    PlannerCore,
    PolicyConfig,
)
from viewplan_ros.planning.viewpoint import Plan

T = 3.0  # cycle time [s]
COV3 = np.diag([1e-4, 1e-4, 1e-5])


def plan(status: str, s: float = 0.5, pan: float = 0.0, reason: str = '') -> Plan:
    """A plan of ``status`` with travel ``s`` and pan increment ``pan``."""
    return Plan(
        status=status,
        s=s if status == 'step' else 0.0,
        steering=0.0,
        pan_increment=pan,
        viewpoint=np.array([s, 0.0, 0.0, pan]),
        predicted_cov=np.eye(4) * 1e-3,
        worst_positions=np.zeros((2, 2)),
        landmarks=(),
        reason=reason,
        u=0.0,
    )


class Scripted:
    """Answers each ``plan`` call with the next plan of a script (the last one repeats) and
    records the states planned from."""

    def __init__(self, *plans: Plan) -> None:
        self.plans = list(plans)
        self.calls: list[np.ndarray] = []

    def plan(self, x: np.ndarray, cov: np.ndarray) -> Plan:
        self.calls.append(x.copy())
        return self.plans[min(len(self.calls), len(self.plans)) - 1]


def xyt(k: int) -> np.ndarray:
    """The estimate at viewpoint ``k``: a different state at every viewpoint."""
    return np.array([0.5 * k, 0.0, 0.0])


def core(*plans: Plan, state_file: Path | None = None, **config: float) -> PlannerCore:
    return PlannerCore(Scripted(*plans), PolicyConfig(cycle_time=T, **config), state_file)


def test_step_is_commanded_from_the_pose_stamp() -> None:
    c = core(plan('step', 0.5, pan=0.1))
    d = c.on_pose(10.0, xyt(0), COV3, now=10.1)
    assert d.kind == 'step'
    assert d.command == Command(10.0, (0.5, 0.0, 0.1))
    assert c.phi == pytest.approx(0.1)
    assert c.counts.plans == 1 and c.counts.steps == 1


def test_stale_pose_is_refused() -> None:
    """A pose not newer than the one planned from: no second command for one viewpoint."""
    c = core(plan('step'))
    c.on_pose(10.0, xyt(0), COV3, now=10.1)
    for stamp in (10.0, 9.0):
        d = c.on_pose(stamp, xyt(1), COV3, now=10.2)
        assert d.kind == 'stale' and d.command is None and not d.changed
    assert c.counts.stale_poses == 2
    assert c.counts.plans == 1


def test_restamped_pose_is_not_planned_from() -> None:
    """The viewpoint planned from, published again with a newer stamp inside the window
    (T - 2 x stamp_tolerance = 1.5 s): refused, and later poses are compared with its stamp."""
    c = core(plan('step'))
    c.on_pose(10.0, xyt(0), COV3, now=10.1)
    d = c.on_pose(10.4, xyt(0), COV3, now=10.5)
    assert d.kind == 'restamped' and d.command is None and d.changed
    assert c.counts.restamped_poses == 1
    assert c.gate.last_stamp == pytest.approx(10.4)
    assert c.on_pose(13.4, xyt(1), COV3, now=13.5).kind == 'step'  # the next viewpoint
    assert c.counts.plans == 2


def test_restamped_pose_is_planned_from_after_the_restamp_timeout() -> None:
    """Taken for a re-stamp but followed by no new viewpoint for two cycles: planned from."""
    c = core(plan('step'))
    c.on_pose(10.0, xyt(0), COV3, now=10.1)
    c.on_pose(11.0, xyt(1), COV3, now=11.1)  # inside the window: held
    assert c.check_held(11.1 + 2 * T - 0.01) is None
    d = c.check_held(11.1 + 2 * T)
    assert d is not None and d.kind == 'step'
    assert d.command is not None and d.command.stamp == 11.0
    assert d.logs[0].level == 'warning' and 'taken for a re-stamp' in d.logs[0].text
    assert c.counts.restamp_timeouts == 1
    assert c.check_held(100.0) is None  # no longer held


def test_restamp_timeout_parameter() -> None:
    c = core(plan('step'), restamp_timeout=1.0)
    c.on_pose(10.0, xyt(0), COV3, now=10.1)
    c.on_pose(11.0, xyt(1), COV3, now=11.1)
    assert c.check_held(12.05) is None
    assert c.check_held(12.1) is not None


def test_pose_older_than_stale_age_commands_a_stop() -> None:
    """After the first command, a pose older than stale_age: a stop stamped with it (the base
    captures afresh where it stands), then the next pose is planned from."""
    c = core(plan('step', pan=0.2), stale_age=10.0)
    c.on_pose(10.0, xyt(0), COV3, now=10.1)
    d = c.on_pose(13.0, xyt(1), COV3, now=24.0)
    assert d.kind == 'observe_stop' and d.plan is None
    assert d.command == Command(13.0, (0.0, 0.0, 0.0))
    assert 'stopping to observe afresh' in d.logs[0].text
    assert c.counts.stale_poses == 1 and c.counts.observe_stops == 1
    assert c.counts.plans == 1  # not planned from
    assert c.phi == pytest.approx(0.2)  # the stop keeps the pan
    assert c.on_pose(16.0, xyt(2), COV3, now=16.1).kind == 'step'


def test_stale_age_changes_at_run_time() -> None:
    c = core(plan('step'), stale_age=10.0)
    c.on_pose(10.0, xyt(0), COV3, now=10.1)
    c.stale_age = 100.0  # the node's parameter callback
    assert c.on_pose(13.0, xyt(1), COV3, now=24.0).kind == 'step'


def test_start_pose_is_exempt_from_stale_age() -> None:
    """Before the first command the robot has not moved: an old start pose is planned from."""
    c = core(plan('step'), stale_age=10.0)
    d = c.on_pose(10.0, xyt(0), COV3, now=60.0)
    assert d.kind == 'step' and d.command is not None
    assert c.counts.observe_stops == 0


def test_held_commands_wait_for_their_readers() -> None:
    """A command waits while its readers are not matched; a newer one replaces it."""
    c = core(plan('step'))
    first, second = Command(10.0, (0.5, 0.0, 0.0)), Command(13.0, (0.4, 0.0, 0.0))
    assert c.offer(first, readers_matched=False) is None
    assert c.offer(second, readers_matched=True) is None  # one is held still: it waits too
    assert c.counts.held_commands == 2
    assert c.release(readers_matched=False) is None
    assert c.release(readers_matched=True) == second  # the base never had the first
    assert c.release(readers_matched=True) is None
    assert c.offer(first, readers_matched=True) == first


def test_restart_resends_the_last_command_and_refuses_its_viewpoint(tmp_path: Path) -> None:
    """The hand-over file has the command before it leaves; a restarted core resumes the stamp
    and pan, sends that command again once, and never plans from that viewpoint again."""
    state = tmp_path / 'planner_state.json'
    before = core(plan('step', 0.5, pan=0.3), state_file=state)
    d = before.on_pose(10.0, xyt(0), COV3, now=10.1)
    assert json.loads(state.read_text())['command'] == [10.0, [0.5, 0.0, 0.3]]

    after = core(plan('step'), state_file=state, stale_age=10.0)
    logs = after.resume()
    assert logs[-1].level == 'warning' and 'resumed from' in logs[-1].text
    assert after.counts.resumed == 1
    assert after.phi == pytest.approx(0.3) and after.commanded
    assert after.take_resend() == d.command
    assert after.take_resend() is None  # once
    assert after.counts.resent_commands == 1
    assert after.on_pose(10.0, xyt(0), COV3, now=30.0).kind == 'stale'  # the latched pose
    # the next viewpoint, old after the restart: a stop, then a fresh plan
    assert after.on_pose(13.0, xyt(1), COV3, now=30.0).kind == 'observe_stop'


def test_no_resend_when_the_run_was_over(tmp_path: Path) -> None:
    state = tmp_path / 'planner_state.json'
    before = core(plan('step'), plan('goal', reason='at goal'), state_file=state)
    before.on_pose(10.0, xyt(0), COV3, now=10.1)
    assert before.on_pose(13.0, xyt(1), COV3, now=13.1).kind == 'goal'
    after = core(plan('step'), state_file=state)
    after.resume()
    assert after.state == 'goal_reached' and not after.running
    assert after.take_resend() is None
    assert after.on_pose(16.0, xyt(2), COV3, now=16.1).kind == 'ignored'


def test_unreadable_state_file_starts_afresh(tmp_path: Path) -> None:
    state = tmp_path / 'planner_state.json'
    state.write_text('{"phi": "x"}')
    c = core(plan('step'), state_file=state)
    logs = c.resume()
    assert logs[0].level == 'error' and 'starting afresh' in logs[0].text
    assert c.counts.resumed == 0 and c.phi == 0.0 and c.gate.last_stamp is None


def test_state_write_error_is_counted_and_reported_once(tmp_path: Path) -> None:
    c = core(plan('step'), state_file=tmp_path / 'missing' / 'state.json')
    assert c.on_pose(10.0, xyt(0), COV3, now=10.1).command is not None  # planning goes on
    c.on_pose(13.0, xyt(1), COV3, now=13.1)
    assert c.counts.state_write_errors == 2
    assert 'state_file' in c.take_save_error()
    assert c.take_save_error() == ''


def test_max_consecutive_stops_gives_up_with_no_safe_step() -> None:
    """Stops without progress (the same variance) are commanded up to max_consecutive_stops;
    the next one gives up: no command, ``no_safe_step`` with the plan's reason."""
    c = core(plan('stop', pan=0.05, reason='blocked'), max_consecutive_stops=2)
    kinds, commands = [], []
    for k in range(4):
        d = c.on_pose(10.0 + T * k, xyt(0), COV3, now=10.1 + T * k)
        kinds.append(d.kind)
        commands.append(d.command)
    assert kinds == ['stop', 'stop', 'no_safe_step', 'ignored']
    assert commands[0] == Command(10.0, (0.0, 0.0, 0.05))  # the landmark plan's pan
    assert commands[2] is None
    values, level = c.diagnostics()
    assert values['no_safe_step'] is True and values['reason'] == 'blocked'
    assert values['state'] == 'no_safe_step' and level == 2
    assert c.counts.stops == 3


def test_stops_with_progress_go_on() -> None:
    """A stop whose estimate is tighter than the last one's starts the row again."""
    c = core(plan('stop'), max_consecutive_stops=2)
    for k in range(5):
        cov = COV3 * 0.5**k
        assert c.on_pose(10.0 + T * k, xyt(0), cov, now=10.1 + T * k).kind == 'stop'


def test_goal_ends_the_run() -> None:
    c = core(plan('goal', reason='within tolerance'))
    d = c.on_pose(10.0, xyt(0), COV3, now=10.1)
    assert d.kind == 'goal' and d.command is None and d.logs[0].level == 'info'
    values, level = c.diagnostics()
    assert values['goal_reached'] is True and level == 0
    assert list(values)[:3] == ['plans', 'steps', 'stops']
