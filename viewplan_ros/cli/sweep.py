"""``viewplan-sweep``: ``viewplan-bringup`` over maps and seeds, one run after another, as a table.

::

    viewplan-sweep [SCENARIO ...] [--seeds SPEC] [--json FILE] [--out-dir DIR] [--timeout S]
                   [--rate FACTOR|max] [--params FILE] [--domains LO-HI] [-- BRINGUP_ARG ...]

For every scenario file (default: every ``*.yaml`` of ``config/scenarios/``) and every seed of
``--seeds`` (``0-19``, ``0,3,7``, ``0-4,10``; default ``0-19``) it runs
``viewplan-bringup --scenario F --seed N --summary OUT/NAME_seedN.json --log-dir
OUT/NAME_seedN --rate max`` (plus ``--timeout``, ``--params`` and whatever follows ``--``) as a
child process, waits for it, and reads that run's summary JSON. ``--rate`` defaults to ``max``
(simulated time as fast as the pipeline allows, see base_sim's ``skip_ahead``); a number runs the
timed mode at that factor. Runs go one after another, each
on its own ``ROS_DOMAIN_ID``: run i takes ``LO + i mod (HI - LO + 1)`` of ``--domains`` (default
``LO`` = ``$ROS_DOMAIN_ID`` if set, else 1 + this process id mod 100, and ``HI = LO + 19``; a
``$ROS_DOMAIN_ID`` no node could use is an error), so a late participant of one run never
meets the next. Each run's progress goes to ``OUT/NAME_seedN.log``; one line per run goes to
stderr.

Then it prints a Markdown table, one row per map (:func:`format_table`): runs, runs that reached
the goal, collisions, false goals, wrong associations, mean viewpoints, the largest NEES, and
the seeds that failed with their outcome (bringup's end reason, ``collision``, ``false goal``,
or ``exit N`` when a run wrote no summary). ``--json FILE`` writes the same as JSON: per map the
totals (:func:`viewplan_ros.evaluation.run_summary.summarize` over the runs' ``per_run`` entries)
and every run with its seed, domain, exit code, outcome and wall time.

Exit status: 0 only when every run reached the goal without collision and without a false goal;
1 otherwise (also after Ctrl-C, which ends the running bringup cleanly and stops the sweep); 2
for invalid input (a seed list, a scenario file that does not load), before any run starts.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from viewplan_ros.cli.bringup import MAX_RATE, parse_rate
from viewplan_ros.cli.common import run_cli
from viewplan_ros.core.errors import ScenarioError
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.evaluation.run_summary import RunEntry, summarize
from viewplan_ros.ros.contract import MAX_DOMAIN_ID, domain_id_problem

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_INVALID = 2
HARD_MARGIN_S = 120.0  # a child running this long past its own --timeout is terminated
TABLE_COLUMNS = (
    'map',
    'runs',
    'reached goal',
    'collisions',
    'false goals',
    'wrong assoc.',
    'mean viewpoints',
    'max NEES',
    'failed seeds (outcome)',
)


def parse_seeds(text: str) -> list[int]:
    """``0-19``, ``0,3,7``, ``0-4,10``: the seeds in the order given, each once.

    Raises ValueError with the reason (a negative seed, a reversed range, not an integer)."""
    seeds: list[int] = []
    parts = [p.strip() for p in text.split(',')]
    if not any(parts):
        raise ValueError('no seed given')
    for part in parts:
        if not part:
            raise ValueError(f'empty item in {text!r}')
        try:
            lo, hi = _span(part)
        except ValueError:
            raise ValueError(f'{part!r} is not a seed or a range LO-HI of seeds') from None
        if lo < 0 or hi >= 2**31:
            raise ValueError(f'{part!r}: seeds lie in 0..2^31-1')
        if hi < lo:
            raise ValueError(f'{part!r}: the range ends before it starts')
        seeds.extend(s for s in range(lo, hi + 1) if s not in seeds)
    return seeds


def _span(text: str) -> tuple[int, int]:
    """``LO-HI`` or one integer ``N`` (``N-N``); ValueError when either is not an integer."""
    lo_text, sep, hi_text = text.partition('-')
    lo = int(lo_text)
    return lo, int(hi_text) if sep else lo


def parse_domains(text: str) -> tuple[int, int]:
    """``LO-HI`` (or one id) of ROS domain ids, within 0..232."""
    try:
        lo, hi = _span(text)
    except ValueError:
        raise ValueError(f'{text!r} is not LO-HI') from None
    if not 0 <= lo <= hi <= MAX_DOMAIN_ID:
        raise ValueError(f'{text!r}: need 0 <= LO <= HI <= {MAX_DOMAIN_ID}')
    return lo, hi


def default_domains(env: dict[str, str], pid: int | None = None) -> tuple[int, int]:
    """``$ROS_DOMAIN_ID`` (else 1 + pid mod 100) to 19 above it, capped at 232. Raises
    ValueError, in :func:`~viewplan_ros.ros.contract.domain_id_problem`'s words, for a value no
    node could use (it was clamped or replaced without a word before)."""
    text = env.get('ROS_DOMAIN_ID')
    problem = domain_id_problem(text)
    if problem is not None:
        raise ValueError(problem)
    if text is not None and text.strip():
        lo = int(text.strip())
    else:
        lo = 1 + (os.getpid() if pid is None else pid) % 100
    return lo, min(lo + 19, MAX_DOMAIN_ID)


def default_scenarios() -> list[Path]:
    """Every scenario of ``config/scenarios/`` (source tree, else the installed share)."""
    here = Path(__file__).resolve().parents[2] / 'config' / 'scenarios'
    if not here.is_dir():
        try:
            from ament_index_python.packages import get_package_share_directory

            here = Path(get_package_share_directory('viewplan_ros')) / 'config' / 'scenarios'
        except Exception:  # noqa: BLE001 - no ament index either: nothing to default to
            return []
    return sorted(here.glob('*.yaml'))


@dataclass
class Run:
    """One bringup run of the sweep."""

    seed: int
    domain: int
    exit_code: int | None = None
    wall_s: float = 0.0
    summary: dict[str, Any] | None = None  # bringup's summary JSON
    outcome: str = 'not run'

    @property
    def entry(self) -> RunEntry | None:
        """The run's ``per_run`` entry, if bringup wrote a summary."""
        if self.summary is None or not self.summary.get('per_run'):
            return None
        entry: RunEntry = self.summary['per_run'][0]  # JSON: bringup's run_entry()
        return entry.copy()

    @property
    def ok(self) -> bool:
        """Reached the goal without collision and without a false goal."""
        e = self.entry
        return (
            e is not None
            and bool(e.get('reached_goal'))
            and not e.get('collisions')
            and not e.get('false_goals')
        )


@dataclass
class MapResult:
    """The runs of one scenario file."""

    path: Path
    name: str
    runs: list[Run] = field(default_factory=list)

    def totals(self) -> dict[str, Any]:
        """:func:`summarize` over the runs that wrote a summary (``runs``: all of them)."""
        entries = [e for e in (r.entry for r in self.runs) if e is not None]
        out = summarize(self.name, entries)
        out.pop('per_run')
        out['runs'] = len(self.runs)
        out['summaries'] = len(entries)
        return out

    def failed(self) -> list[tuple[int, str]]:
        """``(seed, outcome)`` of every run that is not :attr:`Run.ok`."""
        return [(r.seed, r.outcome) for r in self.runs if not r.ok]


def run_outcome(exit_code: int | None, summary: dict[str, Any] | None) -> str:
    """What a run came to, in a few words: bringup's ``outcome``, refined by the entry."""
    if summary is None or not summary.get('per_run'):
        return 'no summary' if exit_code is None else f'exit {exit_code}, no summary'
    e = summary['per_run'][0]
    if e.get('collisions'):
        return 'collision'
    if e.get('false_goals'):
        return 'false goal'
    outcome = str(summary.get('outcome', ''))
    if e.get('reached_goal'):
        return outcome or 'goal'
    return outcome or f'exit {exit_code}'


def _cell(v: Any, digits: int = 2) -> str:
    if v is None:
        return '–'
    if isinstance(v, float):
        return f'{v:.{digits}f}' if math.isfinite(v) else '–'
    return str(v)


def table_rows(maps: Sequence[MapResult]) -> list[list[str]]:
    """One row of :data:`TABLE_COLUMNS` per map, and a row ``all`` over every run when there
    are several maps (its last cell: how many runs failed)."""
    rows = []
    every = MapResult(Path(), 'all', [r for m in maps for r in m.runs])
    for m in [*maps, *([every] if len(maps) > 1 else [])]:
        t = m.totals()
        if m is every:
            failed = f'{len(m.failed())} run(s)' if m.failed() else '–'
        else:
            failed = ', '.join(f'{seed} ({outcome})' for seed, outcome in m.failed()) or '–'
        rows.append(
            [
                m.name,
                str(t['runs']),
                str(t['reached_goal']),
                str(t['collisions']),
                _cell(t['false_goals']),
                _cell(t['wrong_associations']),
                _cell(t['viewpoints'] if t['summaries'] else None, 1),
                _cell(t['max_nees']),
                failed,
            ]
        )
    return rows


def format_table(rows: Sequence[Sequence[str]], columns: Sequence[str] = TABLE_COLUMNS) -> str:
    """A Markdown table, columns padded to a common width (numbers right-aligned)."""
    cells = [list(columns), *[list(r) for r in rows]]
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    numeric = [
        i > 0 and all(_numeric(r[i]) for r in rows) and any(r[i] != '–' for r in rows)
        for i in range(len(columns))
    ]

    def line(row: Sequence[str]) -> str:
        out = [
            (c.rjust(w) if num else c.ljust(w))
            for c, w, num in zip(row, widths, numeric, strict=True)
        ]
        return '| ' + ' | '.join(out) + ' |'

    rule = [
        ('-' * (w - 1) + ':') if num else '-' * w for w, num in zip(widths, numeric, strict=True)
    ]
    return '\n'.join([line(cells[0]), '| ' + ' | '.join(rule) + ' |', *map(line, cells[1:])])


def _numeric(text: str) -> bool:
    if text == '–':
        return True
    try:
        float(text)
    except ValueError:
        return False
    return True


def sweep_json(maps: Sequence[MapResult], seeds: Sequence[int], ok: bool) -> dict[str, Any]:
    """What ``--json`` writes."""
    return {
        'seeds': list(seeds),
        'ok': ok,
        'maps': [
            {
                'scenario': m.name,
                'file': str(m.path),
                **m.totals(),
                'failed': [{'seed': s, 'outcome': o} for s, o in m.failed()],
                'per_run': [
                    {
                        'seed': r.seed,
                        'domain': r.domain,
                        'exit_code': r.exit_code,
                        'outcome': r.outcome,
                        'wall_s': round(r.wall_s, 3),
                        **(r.entry or {}),
                    }
                    for r in m.runs
                ],
            }
            for m in maps
        ],
    }


def bringup_command(
    scenario: Path, seed: int, out: Path, stem: str, opts: argparse.Namespace, extra: Sequence[str]
) -> list[str]:
    """The ``viewplan-bringup`` command line of one run."""
    cmd = [sys.executable, '-m', 'viewplan_ros.cli.bringup_cli', '--scenario', str(scenario)]
    cmd += ['--seed', str(seed), '--summary', str(out / f'{stem}.json')]
    cmd += ['--log-dir', str(out / stem), '--timeout', repr(float(opts.timeout))]
    cmd += ['--rate', MAX_RATE if opts.rate == MAX_RATE else repr(float(opts.rate))]
    if opts.params is not None:
        cmd += ['--params', str(opts.params)]
    return [*cmd, *extra]


def _run_one(
    cmd: list[str], env: dict[str, str], log_path: Path, bound: float
) -> tuple[int, bool]:
    """Run one bringup, its stdout and stderr into ``log_path``; ``(exit code, interrupted)``.

    Ctrl-C reaches the child too (same process group): it ends ``interrupted`` and writes its
    summary; we wait for that and report the interruption."""
    with log_path.open('wb') as log:
        proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=log)
        try:
            return proc.wait(timeout=bound), False
        except subprocess.TimeoutExpired:
            proc.terminate()  # bringup stops its children on SIGTERM
            try:
                return proc.wait(timeout=60), False
            except subprocess.TimeoutExpired:
                proc.kill()
                return proc.wait(), False
        except KeyboardInterrupt:
            try:
                proc.send_signal(signal.SIGINT)  # a terminal's Ctrl-C reached it already
            except ProcessLookupError:
                pass
            try:
                return proc.wait(timeout=60), True
            except subprocess.TimeoutExpired:
                proc.kill()
                return proc.wait(), True


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``viewplan-sweep``."""
    p = argparse.ArgumentParser(
        prog='viewplan-sweep',
        description='Run viewplan-bringup on every scenario and seed, one after another, each on '
        'its own ROS_DOMAIN_ID, and print a Markdown table per map. Arguments after -- go to '
        'every viewplan-bringup.',
    )
    p.add_argument(
        'scenarios',
        nargs='*',
        type=Path,
        metavar='SCENARIO',
        help='scenario files (default: every config/scenarios/*.yaml)',
    )
    p.add_argument('--seeds', default='0-19', help="base_sim's seeds: 0-19, 0,3,7 (default 0-19)")
    p.add_argument('--json', type=Path, metavar='FILE', help='write the results as JSON here')
    p.add_argument(
        '--out-dir',
        type=Path,
        metavar='DIR',
        help="each run's summary, progress and logs (default: a new temporary directory)",
    )
    p.add_argument(
        '--timeout',
        type=float,
        default=600.0,
        metavar='S',
        help="each bringup's wall timeout (default 600)",
    )
    p.add_argument(
        '--rate',
        type=parse_rate,
        default=MAX_RATE,
        metavar='FACTOR',
        help="simulated s per real s, or 'max' (default): as fast as the pipeline allows",
    )
    p.add_argument('--params', type=Path, metavar='FILE', help='ROS 2 parameter file')
    p.add_argument(
        '--domains',
        metavar='LO-HI',
        help='ROS_DOMAIN_IDs to cycle through (default: $ROS_DOMAIN_ID, else derived from the '
        'process id, and the 19 above it)',
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sweep; see the module text. Returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if '--' in args:
        i = args.index('--')
        args, extra = args[:i], args[i + 1 :]
    parser = build_parser()
    opts = parser.parse_args(args)
    err = sys.stderr
    try:
        seeds = parse_seeds(opts.seeds)
    except ValueError as exc:
        print(f'viewplan-sweep: error: --seeds: {exc}', file=err)
        return EXIT_INVALID
    env = dict(os.environ)
    try:
        lo, hi = parse_domains(opts.domains) if opts.domains else default_domains(env)
    except ValueError as exc:
        where = '--domains' if opts.domains else 'the environment'
        print(f'viewplan-sweep: error: {where}: {exc}', file=err)
        return EXIT_INVALID
    if not (math.isfinite(opts.timeout) and opts.timeout > 0):
        print(f'viewplan-sweep: error: --timeout: must be positive, got {opts.timeout}', file=err)
        return EXIT_INVALID
    files = list(opts.scenarios) or default_scenarios()
    if not files:
        print('viewplan-sweep: error: no scenario files (none given, none found)', file=err)
        return EXIT_INVALID
    maps: list[MapResult] = []
    for f in files:
        try:
            maps.append(MapResult(f.resolve(), load_scenario(f).name))
        except ScenarioError as exc:
            print(f'viewplan-sweep: error: {exc}', file=err)
            return EXIT_INVALID
    out = opts.out_dir or Path(tempfile.mkdtemp(prefix='viewplan_sweep_'))
    out.mkdir(parents=True, exist_ok=True)
    total = len(maps) * len(seeds)
    print(
        f'viewplan-sweep: {len(maps)} map(s) x {len(seeds)} seed(s) = {total} run(s), domains '
        f'{lo}-{hi}, results in {out}',
        file=err,
        flush=True,
    )
    interrupted = False
    i = 0
    for m in maps:
        if interrupted:
            break
        stems = {p.path.stem for p in maps if p is not m}
        prefix = m.path.stem if m.path.stem not in stems else f'{m.path.parent.name}_{m.path.stem}'
        for seed in seeds:
            run = Run(seed, lo + i % (hi - lo + 1))
            i += 1
            stem = f'{prefix}_seed{seed}'
            summary_path = out / f'{stem}.json'
            summary_path.unlink(missing_ok=True)
            cmd = bringup_command(m.path, seed, out, stem, opts, extra)
            child_env = {**env, 'ROS_DOMAIN_ID': str(run.domain)}
            t0 = time.monotonic()
            run.exit_code, interrupted = _run_one(
                cmd, child_env, out / f'{stem}.log', opts.timeout + HARD_MARGIN_S
            )
            run.wall_s = time.monotonic() - t0
            try:
                run.summary = json.loads(summary_path.read_text(encoding='utf-8'))
            except (OSError, ValueError):
                run.summary = None
            run.outcome = run_outcome(run.exit_code, run.summary)
            m.runs.append(run)
            e: Mapping[str, object] = run.entry or {}
            print(
                f'[{i}/{total}] {m.name} seed {seed} (domain {run.domain}): {run.outcome}, '
                f'{e.get("viewpoints", "?")} viewpoints, {run.wall_s:.1f} s wall',
                file=err,
                flush=True,
            )
            if interrupted:
                print('viewplan-sweep: interrupted; the table holds the runs so far', file=err)
                break
    ok = not interrupted and all(r.ok for m in maps for r in m.runs)
    print(format_table(table_rows(maps)), flush=True)
    if opts.json:
        opts.json.write_text(
            json.dumps(sweep_json(maps, seeds, ok), indent=2) + '\n', encoding='utf-8'
        )
    return EXIT_OK if ok else EXIT_FAILED


def _on_sigterm(_signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt  # handled like Ctrl-C: the running bringup ends, the table prints


def cli_main() -> int:
    """Console entry point (``--ros-args`` ignored, closed pipe quiet; SIGTERM as Ctrl-C)."""
    signal.signal(signal.SIGTERM, _on_sigterm)
    return run_cli(main)


if __name__ == '__main__':
    raise SystemExit(cli_main())
