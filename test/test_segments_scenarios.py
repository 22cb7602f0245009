"""The detector on images rendered by sim_nodes.render, for every shipped scenario.

Issue 6's bar: at least 99 % of associated observations inside their predicted 3-sigma region,
false associations (wrong landmark or a distractor edge) under 0.5 %, recall reported. The true
pose is drawn from the predicted covariance (untruncated), see
:mod:`viewplan_ros.segment_evaluation` for the exact definitions.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from viewplan_ros.scenario import load_scenario
from viewplan_ros.segment_evaluation import evaluate

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / 'config' / 'scenarios').glob('*.yaml'))
PAIRS = 150  # per scenario; about 5-8 associations per pair


@pytest.mark.parametrize('path', SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_detector_on_rendered_scenario(path: Path, record_property: object) -> None:
    """In-region rate >= 99 %, false associations < 0.5 %, and the figures are reported."""
    report = evaluate(load_scenario(path), PAIRS, seed=11)
    print(report.summary())  # shown with pytest -s; also recorded as junit properties
    record_property('summary', report.summary())  # type: ignore[operator]
    assert report.associated >= 2 * PAIRS, report.summary()
    assert report.in_region_rate >= 0.99, report.summary()
    # the predicted region (Eq. 13, 14) holds the truth as often as a 3-sigma box should
    assert report.truth_in_region_rate >= 0.99, report.summary()
    assert report.false_rate < 0.005, report.summary() + '\n' + '\n'.join(report.false_examples)
    assert report.recall >= 0.5, report.summary()
