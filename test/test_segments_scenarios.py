"""The detector on images rendered by sim_nodes.render, for every shipped scenario.

Issue 6's bar: at least 99 % of associated observations inside their predicted 3-sigma region,
false associations (wrong landmark or a distractor edge) under 0.5 %, recall reported. The true
pose is drawn from the predicted covariance (untruncated), see
:mod:`viewplan_ros.segment_evaluation` for the exact definitions. Run with ``-s`` to see the
figures; they are also recorded as junit properties.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import pytest

from viewplan_ros.scenario import load_scenario
from viewplan_ros.segment_evaluation import EvaluationReport, evaluate

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / 'config' / 'scenarios').glob('*.yaml'))
PAIRS = 250  # per scenario; one to five associations per pair


@cache
def _report(path: Path) -> EvaluationReport:
    report = evaluate(load_scenario(path), PAIRS, seed=11)
    print(report.summary())
    return report


@pytest.mark.parametrize('path', SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_associations_inside_predicted_region(path: Path, record_property: object) -> None:
    """>= 99 % of associated observations lie in their 3-sigma region; the region holds the
    truth as often as a 3-sigma box should; enough associations and recall to mean something."""
    report = _report(path)
    record_property('summary', report.summary())  # type: ignore[operator]
    assert report.associated >= PAIRS // 2, report.summary()
    assert report.in_region_rate >= 0.99, report.summary()
    assert report.truth_in_region_rate >= 0.99, report.summary()
    assert report.recall >= 0.5, report.summary()


@pytest.mark.parametrize('path', SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_false_associations_below_half_a_percent(path: Path) -> None:
    """False associations (wrong landmark or distractor edge) < 0.5 % of the associations."""
    report = _report(path)
    detail = report.summary() + '\n' + '\n'.join(report.false_examples)
    assert report.false_rate < 0.005, detail
