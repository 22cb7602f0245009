"""The documentation stays true: generated pages current, links resolving."""

from __future__ import annotations

from pathlib import Path

from viewplan_ros import params_doc

REPO = Path(__file__).resolve().parents[1]


def test_parameters_doc_is_current() -> None:
    """docs/parameters.md is what the nodes' PARAMS and config/viewplan.yaml give now."""
    assert params_doc.DOC == REPO / 'docs' / 'parameters.md'
    names = [d.node for d in params_doc.node_declarations()]
    assert names[:5] == list(params_doc.ORDER), names
    assert 'fault_relay' in names
    text = params_doc.DOC.read_text(encoding='utf-8')
    assert text == params_doc.current(), (
        f'docs/parameters.md is stale: run `{params_doc.COMMAND}` and commit the result'
    )
