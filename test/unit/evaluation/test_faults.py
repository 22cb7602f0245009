"""Seeded message faults: the library (no DDS), and corridor_8m through them over DDS."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from viewplan_ros.evaluation.faults import FATES, FaultInjector, FaultSpec, parse_spec, with_nan

T = 3.0  # cycle time [s]


def _run(spec: FaultSpec, n: int, seed: int = 0) -> tuple[FaultInjector[int], list[int]]:
    """Feed batches 0..n-1 one cycle apart, then let every held one come out."""
    inj: FaultInjector[int] = FaultInjector(spec, T, seed)
    out: list[int] = []
    for i in range(n):
        out += inj.on_message(i, i * T + 0.5, lambda item, _rng: -item - 1)
        out += inj.tick(i * T + 1.0)
    out += inj.tick(n * T + 1000.0)
    return inj, out


def test_parse_spec_reads_every_key_and_names_the_bad_one() -> None:
    s = parse_spec('drop=0.3, delay=2,dup=0.1,reorder=0.1,nan=0.05')
    assert s == FaultSpec(drop=0.3, delay=2, dup=0.1, reorder=0.1, nan=0.05)
    assert parse_spec(s.as_text()) == s
    assert parse_spec('') == FaultSpec() and not FaultSpec().active
    for bad, words in [
        ('drop=1.5', 'drop: a probability must lie in [0, 1]'),
        ('drop=nan', 'drop: a probability'),
        ('delay=1.5', "delay='1.5': expected an integer"),
        ('delay=-1', 'delay: cycles must be an integer in 0..100'),
        ('jitter=1', "'jitter': unknown fault"),
        ('drop', "'drop': expected KEY=VALUE"),
        ('drop=0.1,drop=0.2', "'drop': given twice"),
        ('drop=0.6,dup=0.6', 'must not exceed 1'),
    ]:
        with pytest.raises(ValueError, match=None) as exc:
            parse_spec(bad)
        assert words in str(exc.value), (bad, str(exc.value))


def test_no_faults_passes_everything_in_order() -> None:
    inj, out = _run(FaultSpec(), 50)
    assert out == list(range(50))
    assert inj.counters()['passed'] == inj.counters()['forwarded'] == 50


def test_every_batch_gets_one_fate_and_the_counts_add_up() -> None:
    spec = FaultSpec(drop=0.3, delay=2, delay_prob=0.3, dup=0.1, reorder=0.1, nan=0.05)
    inj, out = _run(spec, 2000, seed=3)
    c = inj.counters()
    assert sum(c[f] for f in FATES) == c['received'] == 2000
    assert c['held'] == 0
    assert c['forwarded'] == len(out) == 2000 - c['dropped'] + c['duplicated']
    # the fates' frequencies are the spec's (binomial, 2000 draws: 4 sigma bounds)
    for fate, p in [('dropped', 0.3), ('duplicated', 0.1), ('reordered', 0.1), ('nan', 0.05)]:
        assert abs(c[fate] / 2000 - p) < 4 * np.sqrt(p * (1 - p) / 2000), (fate, c[fate])
    rest = 1 - 0.55
    assert abs(c['delayed'] / 2000 - 0.3 * rest) < 4 * np.sqrt(0.135 * 0.865 / 2000)
    # a NaN batch is the corrupted copy, never the original too
    bad = [-x - 1 for x in out if x < 0]
    assert len(bad) == c['nan'] and not set(bad) & {x for x in out if x >= 0}
    good = [x for x in out if x >= 0]
    dups = {x for x in good if good.count(x) == 2}
    assert len(dups) == c['duplicated']
    # some batch came after a later one (reordered or delayed), and none is older than the
    # longest delay allows: at most delay cycles (arrival order = batch number here)
    assert any(b < a for a, b in zip(good, good[1:], strict=False))


def test_same_seed_same_faults() -> None:
    spec = FaultSpec(drop=0.3, delay=2, dup=0.1, reorder=0.1, nan=0.05)
    assert _run(spec, 200, seed=7)[1] == _run(spec, 200, seed=7)[1]
    assert _run(spec, 200, seed=7)[1] != _run(spec, 200, seed=8)[1]


def test_reordered_batch_comes_right_after_the_next() -> None:
    inj: FaultInjector[str] = FaultInjector(FaultSpec(reorder=1.0), T)
    assert inj.on_message('a', 0.0) == []
    inj.spec = FaultSpec()  # the next one passes
    assert inj.on_message('b', T) == ['b', 'a']
    assert inj.counters()['reordered'] == 1 and inj.counters()['held'] == 0


def test_reordered_batch_without_successor_comes_after_a_cycle() -> None:
    inj: FaultInjector[str] = FaultInjector(FaultSpec(reorder=1.0), T)
    assert inj.on_message('a', 0.0) == []
    assert inj.tick(T - 0.01) == [] and inj.counters()['held'] == 1
    assert inj.tick(T) == ['a'] and inj.counters()['forwarded'] == 1


def test_delay_is_whole_cycles_up_to_the_limit() -> None:
    inj: FaultInjector[int] = FaultInjector(FaultSpec(delay=2, delay_prob=1.0), T, seed=1)
    waits = []
    for i in range(200):
        assert inj.on_message(i, 100.0 * i) == []
        for k in (1, 2):
            if inj.tick(100.0 * i + k * T) == [i]:
                waits.append(k)
                break
    assert len(waits) == 200 and set(waits) == {1, 2}


def test_nan_without_points_passes_unchanged() -> None:
    inj: FaultInjector[str] = FaultInjector(FaultSpec(nan=1.0), T)
    assert inj.on_message('empty', 0.0, lambda _item, _rng: None) == ['empty']
    assert inj.counters()['passed'] == 1 and inj.counters()['nan'] == 0


def test_with_nan_sets_one_field_of_one_point() -> None:
    data = np.arange(12, dtype='<f8').tobytes()  # 3 points of (x, y, cxx, cyy)
    offsets = {'x': (0, '<f8'), 'y': (8, '<f8'), 'cxx': (16, '<f8'), 'cyy': (24, '<f8')}
    out, index, name = with_nan(data, 3, 32, offsets, np.random.default_rng(0))  # type: ignore[misc]
    values = np.frombuffer(out, dtype='<f8').reshape(3, 4)
    assert np.isnan(values).sum() == 1
    col = ['x', 'y', 'cxx', 'cyy'].index(name)
    assert np.isnan(values[index, col])
    assert with_nan(b'', 0, 32, offsets, np.random.default_rng(0)) is None


def test_relay_nan_copy_is_refused_as_non_finite_by_the_reader() -> None:
    """The relay's NaN copy of a real detections message fails ros_detections' check."""
    from viewplan_ros.nodes.fault_relay_node import nan_copy
    from viewplan_ros.perception.detector import Detection
    from viewplan_ros.ros import detections as ros_detections

    dets = [
        Detection(i, np.array([0.2, 3.0 + i]), np.eye(2) * 1e-4, 10.0, -5.0, 100.0, 300.0, 1, 0.9)
        for i in (2, 3)
    ]
    msg = ros_detections.to_pointcloud2(12.5, dets)
    bad = nan_copy(msg, np.random.default_rng(0))
    assert bad is not None and bytes(msg.data) != bytes(bad.data)
    ros_detections.from_pointcloud2(msg)  # the original is untouched
    with pytest.raises(ValueError, match='non-finite'):
        ros_detections.from_pointcloud2(bad)
    assert nan_copy(ros_detections.to_pointcloud2(1.0, []), np.random.default_rng(0)) is None


# --- over DDS ----------------------------------------------------------------------------------

WALL_TIMEOUT = 85  # bringup's own --timeout; the test's bound is above it
SPEC = 'drop=0.3,delay=2,delay_prob=0.3,dup=0.15,reorder=0.15,nan=0.1'
BATCH_OUTCOMES = (
    'fused',
    'fused_late',
    'empty',
    'too_late',
    'duplicate',
    'out_of_order',
    'non_finite',
    'unmatched',
    'malformed_detections',
)


def test_corridor_reaches_goal_through_message_faults(
    tmp_path: Path, repo: Path, ros_env: dict[str, str]
) -> None:
    """corridor_8m with 30 % of detection batches dropped, delays of 1-2 cycles, duplicates,
    reorders and NaN fields: the goal without collision, and every batch the relay sent is
    counted once by the localizer, each NaN batch as non_finite."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    summary = tmp_path / 's.json'
    cmd = [sys.executable, '-m', 'viewplan_ros.cli.bringup', '--scenario', str(scenario)]
    cmd += ['--faults', SPEC, '--fault-seed', '1', '--seed', '0', '--summary', str(summary)]
    cmd += ['--timeout', str(WALL_TIMEOUT), '--log-dir', str(tmp_path / 'logs')]
    proc = subprocess.run(
        cmd, env=ros_env, cwd=tmp_path, capture_output=True, text=True, timeout=WALL_TIMEOUT + 60
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(summary.read_text())
    assert s['reached_goal'] == 1 and s['collisions'] == 0
    relay = s['node_diagnostics']['fault_relay']
    loc = s['node_diagnostics']['localizer']
    print('relay', relay, '\nlocalizer', loc)  # the figures, with pytest -s
    assert relay['received'] >= s['viewpoints'] - 1  # the goal image's batch may come late
    assert relay['dropped'] >= 1 and relay['duplicated'] >= 1 and relay['nan'] >= 1
    assert relay['reordered'] + relay['delayed'] >= 1
    counted = sum(loc[k] for k in BATCH_OUTCOMES)
    assert counted == relay['forwarded'], (counted, relay)
    assert loc['non_finite'] == relay['nan']
    assert loc['malformed_detections'] == 0
    assert 1 <= loc['duplicate'] <= relay['duplicated']
    assert (
        loc['fused'] + loc['fused_late'] + loc['empty']
        <= relay['passed'] + relay['duplicated'] + relay['reordered'] + relay['delayed']
    )
