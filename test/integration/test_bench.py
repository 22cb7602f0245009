"""viewplan-bench: every section runs (quick mode) and reports finite figures with units."""

from __future__ import annotations

import json
import math
import subprocess
import sys

from viewplan_ros.cli import bench


def test_every_section_runs_and_writes_json(tmp_path, repo, ros_env) -> None:
    """`viewplan-bench --quick --json` prints the table and writes one row per figure; every
    section of viewplan_ros/cli/benchmarks is present. Speed targets are not asserted here."""
    out = tmp_path / 'bench.json'
    result = subprocess.run(
        [sys.executable, '-m', 'viewplan_ros.cli.bench', '--quick', '--json', str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=repo,
        env=ros_env,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    rows = json.loads(out.read_text())
    assert {r['section'] for r in rows} == set(bench.sections())
    assert {'motion', 'planner', 'trajectory', 'sim', 'detector', 'system'} <= set(
        bench.sections()
    )
    for r in rows:
        assert isinstance(r['value'], float | int) and math.isfinite(r['value']), r
    assert result.stdout.splitlines()[0].split()[:3] == ['section', 'metric', 'value']
