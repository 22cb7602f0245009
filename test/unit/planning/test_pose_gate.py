"""One plan per viewpoint (viewplan_ros.planning.pose_gate) against the real localizer publishing
rule.

The failure it prevents (CI, two robots at once on 2 cores): the localizer re-published the
pose of a viewpoint with its capture instant, the planner planned from it again, the base
replaced its pending command and the localizer applied both; the estimate ran a step ahead of
the robot and the planner reported the goal 5.25 m short of it.
"""

from __future__ import annotations

import heapq
import itertools
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from viewplan_ros.core import motion
from viewplan_ros.estimation.localizer import Estimate, LocalizerConfig, LocalizerCore
from viewplan_ros.planning.pose_gate import PoseGate, restamp_window

from localizer_fixtures import SCENARIO, T, detections_from, nearest_ids

STEP = np.array([0.4, 0.0, 0.0])
STOP = np.zeros(3)


def test_window_is_the_cycle_less_two_tolerances() -> None:
    assert restamp_window(3.0, 0.75) == pytest.approx(1.5)
    assert restamp_window(3.0, 2.0) == 0.0


def test_restamped_pose_is_not_planned_from_again() -> None:
    """The localizer's own sequence: the prediction for viewpoint 1 is published, planned from;
    the trigger then re-anchors viewpoint 1 0.4 s later before the command reached the
    localizer, which publishes it again with the new stamp: restamped, not new. The fused
    re-publish after it is stale, and viewpoint 2 is new."""
    loc = LocalizerCore(SCENARIO, LocalizerConfig(detection_timeout=1.5))
    gate = PoseGate(T, 0.75)
    assert loc.on_capture(0.0)
    x0 = loc.x0.copy()
    assert loc.on_detections(0.0, detections_from(x0, nearest_ids(x0))) == 'fused'
    first = loc.due(0.1)
    assert first is not None
    assert gate.classify(first.stamp, first.x[:3], first.cov[:3, :3]) == 'new'
    gate.planned(first.stamp, first.x[:3], first.cov[:3, :3], float(STEP[0]))
    assert loc.on_command(first.stamp, STEP, received=0.2)
    predicted = loc.due(1.6)  # viewpoint 0's detections are in: viewpoint 1 is due
    assert predicted is not None and predicted.index == 1
    kind = gate.classify(predicted.stamp, predicted.x[:3], predicted.cov[:3, :3])
    assert kind == 'new'
    gate.planned(predicted.stamp, predicted.x[:3], predicted.cov[:3, :3], float(STEP[0]))
    # the base reached viewpoint 1 0.4 s late; the localizer has not received U_1 yet
    assert loc.on_capture(predicted.stamp + 0.4)
    again = loc.due(predicted.stamp + 0.5)
    assert again is not None and again.index == 1 and again.stamp > predicted.stamp
    assert gate.classify(again.stamp, again.x[:3], again.cov[:3, :3]) == 'restamped'
    gate.restamped(again.stamp)
    assert loc.on_command(predicted.stamp, STEP, received=again.stamp + 0.1)
    assert loc.on_detections(again.stamp, detections_from(again.x, nearest_ids(again.x)))
    nxt = loc.due(again.stamp + 2.0)
    assert nxt is not None and nxt.index == 2
    assert gate.classify(nxt.stamp, nxt.x[:3], nxt.cov[:3, :3]) == 'new'


def test_identical_state_after_a_step_is_the_same_viewpoint_even_late() -> None:
    """Re-anchoring changes only the stamp: after a command that moved the robot the same state
    cannot be the next viewpoint's, however late the base arrived; after a stop it can."""
    x, cov = np.array([1.0, 2.0, 0.3]), np.diag([0.01, 0.02, 0.001])
    gate = PoseGate(T, 0.75)
    gate.planned(10.0, x, cov, 0.5)
    assert gate.classify(10.0 + 2 * T, x, cov) == 'restamped'
    assert gate.classify(10.0 + T, x + 1e-9, cov) == 'new'
    assert gate.classify(10.0, x + 1.0, cov) == 'stale'
    gate.planned(20.0, x, cov, 0.0)  # a stop: nothing observed, the next estimate is identical
    assert gate.classify(20.0 + T, x, cov) == 'new'
    assert gate.classify(20.0 + 0.2, x, cov) == 'restamped'


def test_a_viewpoint_re_anchored_earlier_counts_from_its_capture() -> None:
    """The CI case (planner respawned, the localizer a command late): planned from a prediction
    stamped 137.0 s, the viewpoint re-published re-anchored to 135.4 s (the same estimate), the
    next viewpoint captured at 138.4 s. The earlier pose is the re-stamp, and the next one, 3 s
    after the capture but 1.4 s after the stamp planned from, is new (before: a re-stamp, never
    planned from; the robot waited for ever)."""
    x, cov = np.array([2.09, 0.0, 0.01]), np.diag([1e-4, 2e-4, 1e-6])
    gate = PoseGate(T, 0.75)
    gate.planned(137.0, x, cov, 0.89)
    assert gate.classify(135.4, x + 1e-9, cov) == 'stale'  # an older, different estimate
    assert gate.classify(137.0 - T, x, cov) == 'stale'  # a cycle older: not this viewpoint
    assert gate.classify(135.4, x, cov) == 'restamped'
    gate.restamped(135.4, x, cov, now=136.0)  # not held: the very estimate planned from
    assert gate.overdue(1000.0, 2 * T) is None
    assert gate.classify(137.0, x, cov) == 'restamped'  # the prediction once more: same state
    assert gate.classify(138.4, x + [0.89, 0.0, 0.0], cov) == 'new'


def test_a_held_re_stamp_is_planned_from_when_no_new_viewpoint_follows() -> None:
    """Liveness: a pose taken for a re-stamp is handed back once the timeout has passed without
    a new viewpoint, not before, and only once; a plan in between drops it."""
    x, cov = np.array([1.0, 0.0, 0.0]), np.diag([1e-4, 1e-4, 1e-6])
    gate = PoseGate(T, 0.75)
    gate.planned(16.5, x, cov, 0.0)
    assert gate.classify(17.6, x, cov) == 'restamped'
    gate.restamped(17.6, x, cov, now=17.7)
    assert gate.overdue(17.7 + 2 * T - 0.1, 2 * T) is None
    held = gate.overdue(17.7 + 2 * T, 2 * T)
    assert held is not None and held[0] == 17.6 and np.array_equal(held[1], x)
    assert gate.overdue(100.0, 2 * T) is None
    gate.hold(18.2, x, cov, now=18.3)
    gate.planned(19.0, x, cov, 0.4)  # a new viewpoint came and was planned from
    assert gate.overdue(100.0, 2 * T) is None


# --- an event simulation: base, localizer and planner with random delays --------------------


def _simulate(
    seed: int,
    gated: bool,
    cycles: int = 14,
    late_localizer: float = 0.0,
    hold: bool = True,
) -> dict[str, object]:
    """Base (one pending command, 0.2 s ticks, waits at a viewpoint without a command), the real
    :class:`LocalizerCore`, and a planner that plans from every pose the rule lets through
    (``gated``) or from every newer pose (the old rule). Delays in simulated seconds: pose to
    planner, command to base and to localizer (independently), trigger, detections (late, or
    lost, now and then). With ``late_localizer`` > 0 that share of the commands reaches the
    localizer 1-4 s after the base (a loaded machine: the localizer then predicts the next
    viewpoint from its late receipt and re-anchors it to the earlier capture). ``hold``: the
    planner node's liveness rule (a re-stamped pose no new viewpoint follows within two cycles
    is planned from). Returns what each node saw."""
    rng = random.Random(seed)
    loc = LocalizerCore(SCENARIO, LocalizerConfig(detection_timeout=1.5))
    gate = PoseGate(T, 0.75)
    last_stamp: float | None = None
    queue: list[tuple[float, int, str, object]] = []
    order = itertools.count()

    def at(t: float, kind: str, payload: object = None) -> None:
        heapq.heappush(queue, (t, next(order), kind, payload))

    channel: dict[str, float] = {}

    def send(t: float, kind: str, payload: object) -> None:
        # DDS keeps one writer's messages in order: a channel delivers first in, first out
        t = max(t, channel.get(kind, -math.inf))
        channel[kind] = t
        at(t, kind, payload)

    def capture(t: float, x: np.ndarray) -> None:
        send(t + rng.uniform(0.0, 0.6), 'trigger', t)
        if rng.random() > 0.25:  # a quarter of the batches are lost
            at(t + rng.uniform(0.3, 4.5), 'detections', (t, x.copy()))

    truth = loc.x0.copy()
    base = {'mode': 'waiting', 'pending': None, 'last': None, 'started': 0, 'replaced': 0}
    arrivals = [0.0]
    planned_indices: list[int] = []
    commands = 0
    delivered = {'base_command': 0, 'loc_command': 0}
    capture(0.0, truth)
    t_tick = 0.0
    while t_tick < 400.0:
        at(t_tick, 'tick')
        t_tick += 0.1

    def plan(t: float, stamp: float, xyt: np.ndarray, cov3: np.ndarray, index: int) -> None:
        nonlocal last_stamp, commands
        u = STOP if rng.random() < 0.2 else STEP
        gate.planned(stamp, xyt, cov3, float(u[0]))
        last_stamp = stamp
        planned_indices.append(index)
        commands += 1
        send(t + rng.uniform(0.01, 1.0), 'base_command', (stamp, u))
        late = rng.random() < late_localizer
        delay = rng.uniform(1.0, 4.0) if late else rng.uniform(0.01, 1.0)
        send(t + delay, 'loc_command', (stamp, u))

    held_index = -1
    timeouts = 0
    while queue and len(arrivals) <= cycles:
        t, _, kind, payload = heapq.heappop(queue)
        if gated and hold:
            overdue = gate.overdue(t, 2.0 * T)
            if overdue is not None:
                timeouts += 1
                plan(t, *overdue, held_index)
        if kind == 'trigger':
            loc.on_capture(float(payload))  # type: ignore[arg-type]
        elif kind == 'detections':
            stamp, x = payload  # type: ignore[misc]
            loc.on_detections(stamp, detections_from(x, nearest_ids(x)))
        elif kind == 'loc_command':
            stamp, u = payload  # type: ignore[misc]
            delivered[kind] += 1
            loc.on_command(stamp, u, received=t)
        elif kind == 'base_command':
            stamp, u = payload  # type: ignore[misc]
            delivered[kind] += 1
            if base['last'] is not None and stamp <= base['last']:
                pass  # stale at the base
            elif base['mode'] == 'waiting':
                base['last'] = stamp
                start = math.ceil(t / 0.2 - 1e-9) * 0.2
                base['mode'] = 'moving'
                base['started'] += 1
                at(start + T, 'arrive', u)
            else:
                base['last'] = stamp
                base['replaced'] += base['pending'] is not None
                base['pending'] = u
        elif kind == 'arrive':
            truth = motion.motion_model(truth, payload, SCENARIO.robot.wheelbase)
            arrivals.append(t)
            capture(t, truth)
            if base['pending'] is not None:
                u, base['pending'] = base['pending'], None
                base['started'] += 1
                at(t + T, 'arrive', u)
            else:
                base['mode'] = 'waiting'
        elif kind == 'pose':
            est: Estimate = payload  # type: ignore[assignment]
            xyt, cov3 = est.x[:3], est.cov[:3, :3]
            if gated:
                new = gate.classify(est.stamp, xyt, cov3)
                if new == 'restamped':
                    gate.restamped(est.stamp, xyt, cov3, t)
                    held_index = est.index
                new_pose = new == 'new'
            else:
                new_pose = last_stamp is None or est.stamp > last_stamp + 1e-6
            if new_pose:
                plan(t, est.stamp, xyt, cov3, est.index)
        due = loc.due(t)
        if due is not None:
            send(t + rng.uniform(0.01, 1.2), 'pose', due)
    return {
        'planned': planned_indices,
        'commands': commands,
        'base_delivered': delivered['base_command'],
        'base_executed': base['started'] + (base['pending'] is not None),
        'base_replaced': base['replaced'],
        'localizer_delivered': delivered['loc_command'],
        'localizer_viewpoint': loc.viewpoint,
        'arrivals': len(arrivals) - 1,
        'timeouts': timeouts,
    }


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_one_plan_per_viewpoint_under_random_delays(seed: int) -> None:
    """Whatever the delays: every viewpoint the localizer publishes is planned from exactly
    once, in order; the base executes every command it receives (none replaced), and the
    localizer applies every command it receives as exactly one viewpoint: both follow the same
    path."""
    r = _simulate(seed, gated=True)
    planned = r['planned']
    assert planned == list(range(len(planned))), r
    assert r['base_replaced'] == 0, r
    assert r['base_executed'] == r['base_delivered'], r
    assert r['localizer_viewpoint'] == r['localizer_delivered'], r


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_no_stall_when_the_localizer_hears_of_commands_late(seed: int) -> None:
    """A fifth of the commands reach the localizer 1-4 s after the base: every run still
    completes its cycles (the held re-stamp is planned from when no new viewpoint follows).
    Without that rule 88 of the first 300 seeds stalled; with it none, and 10 plan a viewpoint
    twice, 8 of which do so without it as well (a stop followed by a re-stamp later than the
    window: the limit in docs/reliability.md)."""
    r = _simulate(seed, gated=True, late_localizer=0.2)
    assert r['arrivals'] == 14, r


def test_without_the_hold_rule_late_commands_stall_some_run() -> None:
    """The simulation can fail that way: without the rule some of the first 20 seeds stall."""
    stalled = [
        s for s in range(20) if _simulate(s, True, late_localizer=0.2, hold=False)['arrivals'] < 14
    ]
    assert stalled, stalled


def test_the_old_rule_plans_some_viewpoint_twice() -> None:
    """The simulation is able to fail: with the old rule (plan from every newer pose) some
    seed plans a viewpoint twice, and the base drops one of the two commands the localizer
    applies (measured: 1 of the first 30 seeds; seed 0 plans viewpoint 5 twice)."""
    twice = replaced = 0
    for seed in range(30):
        r = _simulate(seed, gated=False)
        planned = r['planned']
        twice += len(planned) != len(set(planned))  # type: ignore[arg-type]
        replaced += r['base_replaced'] > 0  # type: ignore[operator]
    assert twice > 0 and replaced > 0, (twice, replaced)
