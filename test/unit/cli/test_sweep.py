"""viewplan-sweep: seed lists, the table, the JSON and the exit status.

The first tests are fast (no DDS: a stand-in for viewplan-bringup writes canned summaries).
``test_sweep_over_dds_corridor_two_seeds`` is a **DDS integration test**: it runs the real
``viewplan-sweep`` on corridor_8m with two seeds, i.e. two full ``viewplan-bringup`` runs of
every node as separate processes over DDS (about a minute on a loaded 2-core machine).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from viewplan_ros.cli import sweep
from viewplan_ros.cli.bringup import NODES, missing_modules
from viewplan_ros.cli.sweep import (
    TABLE_COLUMNS,
    MapResult,
    Run,
    format_table,
    parse_domains,
    parse_seeds,
    run_outcome,
    table_rows,
)


@pytest.mark.parametrize(
    ('text', 'seeds'),
    [
        ('0-19', list(range(20))),
        ('7', [7]),
        ('0,3,7', [0, 3, 7]),
        ('0-2,10,12-13', [0, 1, 2, 10, 12, 13]),
        ('5,0-6', [5, 0, 1, 2, 3, 4, 6]),  # order kept, each seed once
        (' 1 , 2 ', [1, 2]),
    ],
)
def test_parse_seeds(text: str, seeds: list[int]) -> None:
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize('text', ['', '3-1', '-2', 'a', '1,,2', '0-x', '1-2-3', '2147483648'])
def test_parse_seeds_refuses(text: str) -> None:
    with pytest.raises(ValueError):
        parse_seeds(text)


def test_parse_domains() -> None:
    assert parse_domains('170-189') == (170, 189)
    assert parse_domains('42') == (42, 42)
    for bad in ('5-4', '0-233', 'x', '-1'):
        with pytest.raises(ValueError):
            parse_domains(bad)
    assert sweep.default_domains({'ROS_DOMAIN_ID': '171'}) == (171, 190)
    assert sweep.default_domains({'ROS_DOMAIN_ID': '230'}) == (230, 232)
    assert sweep.default_domains({}, pid=250) == (51, 70)
    assert sweep.default_domains({'ROS_DOMAIN_ID': ' '}, pid=250) == (51, 70)
    # a value no node could use is an error, not clamped to 232 nor replaced by the pid's
    for bad in ('300', 'abc', '-3'):
        with pytest.raises(ValueError, match='ROS_DOMAIN_ID'):
            sweep.default_domains({'ROS_DOMAIN_ID': bad})


def _summary(reached: bool, viewpoints: int, **more: Any) -> dict[str, Any]:
    entry = {
        'reached_goal': reached,
        'collisions': 0,
        'viewpoints': viewpoints,
        'time_to_goal_s': 50.0 if reached else None,
        'path_length_m': 8.0,
        'min_clearance_m': 0.3,
        'fusions': viewpoints - 1,
        'empty_batches': 0,
        'wrong_associations': 0,
        'max_nees': 5.0,
        'false_goals': 0,
    }
    outcome = more.pop('outcome', 'goal' if reached else 'timeout')
    entry.update(more)
    return {'per_run': [entry], 'outcome': outcome}


def test_rate_max_by_default(tmp_path: Path) -> None:
    """Each run is --rate max unless --rate gives a factor (then the timed mode at it)."""
    parser = sweep.build_parser()
    for argv, rate in (([], 'max'), (['--rate', '10'], '10.0'), (['--rate', 'MAX'], 'max')):
        opts = parser.parse_args(['x.yaml', *argv])
        cmd = sweep.bringup_command(Path('x.yaml'), 3, tmp_path, 'x_seed3', opts, [])
        assert cmd[cmd.index('--rate') + 1] == rate and cmd.count('--rate') == 1
    with pytest.raises(SystemExit):
        parser.parse_args(['x.yaml', '--rate', '0'])


def test_table_of_two_maps() -> None:
    """One row per map and one over all: counts, mean viewpoints, max NEES, failed seeds."""
    a = MapResult(Path('a.yaml'), 'corridor_8m')
    a.runs = [
        Run(0, 170, 0, summary=_summary(True, 18, max_nees=7.25)),
        Run(1, 171, 1, summary=_summary(False, 20, collisions=1)),
        Run(2, 172, 1, summary=_summary(True, 22, false_goals=1, wrong_associations=3)),
        Run(3, 173, 1, summary=None),
    ]
    for r in a.runs:
        r.outcome = run_outcome(r.exit_code, r.summary)
    b = MapResult(Path('b.yaml'), 'lab_13m')
    b.runs = [Run(0, 174, 0, summary=_summary(True, 30, max_nees=None), outcome='goal')]
    rows = table_rows([a, b])
    assert rows[0] == [
        'corridor_8m',
        '4',
        '2',  # base_sim's goal counted as reached: the false goal is its own column
        '1',
        '1',
        '3',
        '20.0',  # mean over the three runs with a summary
        '7.25',
        '1 (collision), 2 (false goal), 3 (exit 1, no summary)',
    ]
    assert rows[1][:8] == ['lab_13m', '1', '1', '0', '0', '0', '30.0', '–']
    assert rows[1][8] == '–'
    assert rows[2][0] == 'all' and rows[2][1:4] == ['5', '3', '1'] and rows[2][-1] == '3 run(s)'
    assert rows[2][7] == '7.25'  # the largest NEES over all runs
    text = format_table(rows)
    lines = text.splitlines()
    assert len(lines) == 2 + 3
    assert all(line.startswith('| ') and line.endswith(' |') for line in lines)
    assert [c.strip() for c in lines[0].strip('|').split('|')] == list(TABLE_COLUMNS)
    assert all(len(line) == len(lines[0]) for line in lines)  # padded to common widths
    rule = [c.strip() for c in lines[1].strip('|').split('|')]
    assert rule[0].startswith('-') and not rule[0].endswith(':')  # map: left
    assert rule[1].endswith(':') and rule[7].endswith(':')  # numbers: right
    assert not rule[8].endswith(':')  # failed seeds: text
    assert '| corridor_8m ' in lines[2] and '2 (false goal)' in lines[2]


def test_outcome_words() -> None:
    assert run_outcome(0, _summary(True, 5)) == 'goal'
    assert run_outcome(1, _summary(False, 5, outcome='no_safe_step')) == 'no_safe_step'
    assert run_outcome(1, _summary(True, 5, collisions=1)) == 'collision'
    assert run_outcome(1, _summary(True, 5, false_goals=1)) == 'false goal'
    assert run_outcome(None, None) == 'no summary'
    assert run_outcome(-9, {'per_run': []}) == 'exit -9, no summary'


FAKE_BRINGUP = r"""
import json, os, sys
args = sys.argv[1:]
seed = int(args[args.index('--seed') + 1])
summary = args[args.index('--summary') + 1]
entry = {'reached_goal': True, 'collisions': int(seed == 1), 'viewpoints': 10 + seed,
         'time_to_goal_s': 30.0, 'path_length_m': 8.0, 'min_clearance_m': 0.3, 'fusions': 9,
         'empty_batches': 0, 'wrong_associations': 0, 'max_nees': 2.0 + seed,
         'false_goals': 0}
with open(summary, 'w') as f:
    json.dump({'per_run': [entry], 'outcome': 'collision' if seed == 1 else 'goal',
               'domain': os.environ['ROS_DOMAIN_ID']}, f)
print('bringup: ended: goal', file=sys.stderr)
sys.exit(1 if seed == 1 else 0)
"""


@pytest.mark.integration  # starts a process
def test_main_runs_every_seed_on_its_own_domain(
    tmp_path: Path, repo: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """The loop without DDS: a stand-in bringup per run, each run its own domain, the table on
    stdout, the JSON, and exit 1 because one run collided; exit 0 when all are fine."""
    fake = tmp_path / 'fake_bringup.py'
    fake.write_text(FAKE_BRINGUP)
    real = sweep.bringup_command

    def command(*args: Any) -> list[str]:
        return [sys.executable, str(fake), *real(*args)[3:]]

    monkeypatch.setattr(sweep, 'bringup_command', command)
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    out = tmp_path / 'out'
    code = sweep.main(
        [str(scenario), '--seeds', '0-2', '--domains', '180-181', '--out-dir', str(out)]
        + ['--json', str(tmp_path / 's.json'), '--', '--rate', '10']
    )
    captured = capsys.readouterr()
    assert code == 1
    table = captured.out.strip().splitlines()
    assert len(table) == 3
    cells = [c.strip() for c in table[2].strip('|').split('|')]
    assert cells == ['corridor_8m', '3', '3', '1', '0', '0', '11.0', '4.00', '1 (collision)']
    data = json.loads((tmp_path / 's.json').read_text())
    assert data['ok'] is False and data['seeds'] == [0, 1, 2]
    (m,) = data['maps']
    assert m['scenario'] == 'corridor_8m' and m['runs'] == 3 and m['collisions'] == 1
    assert m['failed'] == [{'seed': 1, 'outcome': 'collision'}]
    assert [r['domain'] for r in m['per_run']] == [180, 181, 180]
    assert [r['exit_code'] for r in m['per_run']] == [0, 1, 0]
    assert [json.loads((out / f'corridor_8m_seed{s}.json').read_text())['domain'] for s in
            range(3)] == ['180', '181', '180']  # fmt: skip
    assert 'bringup: ended: goal' in (out / 'corridor_8m_seed0.log').read_text()
    assert '[3/3] corridor_8m seed 2 (domain 180): goal' in captured.err
    assert sweep.main([str(scenario), '--seeds', '0,2', '--out-dir', str(out)]) == 0
    assert sweep.main([str(scenario), '--seeds', '2-1']) == 2
    assert sweep.main([str(tmp_path / 'missing.yaml'), '--seeds', '0']) == 2
    assert 'error' in capsys.readouterr().err


def test_main_refuses_an_unusable_domain_in_the_environment(
    repo: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """Without --domains the sweep takes $ROS_DOMAIN_ID; one no node could use ends it with
    one error that names it, before any run starts."""
    monkeypatch.setenv('ROS_DOMAIN_ID', '300')
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    assert sweep.main([str(scenario), '--seeds', '0']) == 2
    err = capsys.readouterr().err
    assert 'viewplan-sweep: error: the environment: ROS_DOMAIN_ID=300 is above 232' in err
    assert '[1/1]' not in err  # no run started


_MISSING = missing_modules(NODES)


@pytest.mark.skipif(bool(_MISSING), reason='node modules missing')
def test_sweep_over_dds_corridor_two_seeds(
    tmp_path: Path, repo: Path, ros_env: dict[str, str]
) -> None:
    """DDS integration test: viewplan-sweep runs two real bringups of corridor_8m (seeds 0 and
    1) one after another on two domain ids; both reach the goal, and the table and the JSON
    agree with the two runs' own summaries."""
    domain = int(ros_env['ROS_DOMAIN_ID'])
    lo, hi = (int(v) for v in os.environ.get('VIEWPLAN_TEST_DOMAINS', '100-199').split('-'))
    domains = f'{domain}-{domain + 1}' if domain < hi else f'{domain - 1}-{domain}'
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    out, js = tmp_path / 'runs', tmp_path / 'sweep.json'
    cmd = [sys.executable, '-m', 'viewplan_ros.cli.sweep', str(scenario), '--seeds', '0-1']
    cmd += ['--domains', domains, '--out-dir', str(out), '--json', str(js), '--timeout', '150']
    proc = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=2 * 150 + 300)
    logs = '\n'.join(p.read_text()[-2000:] for p in sorted(out.glob('*.log')))
    assert proc.returncode == 0, proc.stdout + proc.stderr + logs
    data = json.loads(js.read_text())
    assert data['ok'] is True and data['seeds'] == [0, 1]
    (m,) = data['maps']
    assert m['scenario'] == 'corridor_8m' and m['runs'] == 2 and m['reached_goal'] == 2
    assert m['collisions'] == 0 and m['false_goals'] == 0 and m['failed'] == []
    runs = m['per_run']
    assert [r['seed'] for r in runs] == [0, 1]
    assert len({r['domain'] for r in runs}) == 2
    own = [json.loads((out / f'corridor_8m_seed{s}.json').read_text()) for s in (0, 1)]
    for r, s in zip(runs, own, strict=True):
        assert r['exit_code'] == 0 and r['outcome'] == 'goal' == s['outcome']
        e = s['per_run'][0]
        assert {k: r[k] for k in e} == e  # the JSON carries each run's own entry
        assert e['fusions'] >= 3 and e['wrong_associations'] is not None
        assert e['max_nees'] is not None and e['max_nees'] > 0.0
    mean_vp = (own[0]['viewpoints'] + own[1]['viewpoints']) / 2
    assert m['viewpoints'] == pytest.approx(mean_vp)
    assert m['max_nees'] == max(s['max_nees'] for s in own)
    table = proc.stdout.strip().splitlines()
    assert len(table) == 3, proc.stdout
    cells = [c.strip() for c in table[2].strip('|').split('|')]
    assert cells[:6] == ['corridor_8m', '2', '2', '0', '0', '0']
    assert cells[6] == f'{mean_vp:.1f}' and cells[7] == f'{m["max_nees"]:.2f}'
    assert cells[8] == '–'
