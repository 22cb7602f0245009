"""The system bench's reading of the nodes' own work figures from their diagnostics."""

from __future__ import annotations

from viewplan_ros.cli.benchmarks import system


def test_one_work_sample_per_counted_event() -> None:
    work: dict[str, dict[str, float]] = {k: {} for k in system.WORK}
    # the localizer after its first batch, then its timer repeating it, then the second batch
    system._work_sample(work, {'batches': '1', 'last_fuse_ms': '3.5', 'fused': '1'})
    system._work_sample(work, {'batches': '1', 'last_fuse_ms': '3.5', 'fused': '1'})
    system._work_sample(work, {'batches': '2', 'last_fuse_ms': '2.0'})
    # before any event, and a figure that is not a number: no sample
    system._work_sample(work, {'plans': '0', 'last_plan_ms': '0.0'})
    system._work_sample(work, {'pairs_processed': '1', 'last_detect_ms': 'n/a'})
    system._work_sample(work, {'pairs': '4', 'render_ms': '1.250'})
    assert work == {'render': {'4': 1.25}, 'detect': {}, 'fuse': {'1': 3.5, '2': 2.0}, 'plan': {}}


def test_every_stage_of_work_is_a_stage_of_the_chain() -> None:
    assert set(system.WORK) <= set(system.STAGES)
