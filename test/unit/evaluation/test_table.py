"""The evaluation table's per-row figures (no runs: RunResults built by hand)."""

from __future__ import annotations

from viewplan_ros.evaluation.monte_carlo import RunResult
from viewplan_ros.evaluation.table import _brief


def _run(outcome: str, viewpoints: int) -> RunResult:
    return RunResult(
        reached_goal=outcome == 'goal',
        collisions=int(outcome == 'collision'),
        viewpoints=viewpoints,
        time_to_goal_s=None,
        path_length_m=1.0,
        min_clearance_m=0.1,
        outcome=outcome,
        goal_error_m=0.1 if outcome == 'goal' else float('nan'),
        fusions=viewpoints,
    )


def test_brief_names_the_runs_that_failed() -> None:
    results = [_run('goal', 10), _run('stuck', 30), _run('goal', 12), _run('false_goal', 9)]
    out = _brief({'reached_goal': 2, 'per_run': []}, results)
    assert 'per_run' not in out and out['reached_goal'] == 2
    assert out['failed_runs'] == [[1, 'stuck'], [3, 'false_goal']]
    assert out['stuck'] == 1 and out['goal_error_max_m'] == 0.1
