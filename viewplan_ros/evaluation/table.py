"""Regenerate the evaluation table of docs/evaluation.md (the README's "Evaluation" section).

    python -m viewplan_ros.evaluation.table [--runs 1000] [--baseline-runs 200] [--seed 0]
        [--scenarios FILE ...] [--spacings 1.0,0.8,...] [--out FILE.md] [--json FILE.json]
    python -m viewplan_ros.evaluation.table --merge A.json B.json [--out FILE.md]

(``--merge`` renders the tables from the ``--json`` files of several runs, e.g. two processes
that each took some of the scenarios.)

For every scenario (default: every ``config/scenarios/*.yaml``) it runs, with
:func:`viewplan_ros.evaluation.monte_carlo.evaluate` and the same seeds:

* ``online`` with ``--runs`` runs, and on ``corridor_8m`` also ``offline`` with ``--runs`` runs
  (the comparison of Fig. 7 and 8);
* ``offline`` (other scenarios), ``threshold`` and ``fixed`` (default spacing) with
  ``--baseline-runs`` runs;
* the fixed-spacing sweep: for each spacing of ``--spacings`` (largest first) up to
  ``--baseline-runs`` runs, stopping at the first collision; the largest spacing with no collision
  is "as safe as online" (when online had none), and its extra viewpoints over online are
  reported;
* adaptivity: the online viewpoints per metre of trajectory in narrow and in open space (narrow
  space as :class:`viewplan_ros.core.regions.PlanningMap` defines it).

It prints the Markdown tables (or writes them to ``--out``) and, with ``--json``, every summary
without ``per_run`` but with ``failed_runs``: ``[index, outcome]`` of each run that did not
reach the goal (``stuck``, ``collision``, ``false_goal``, ...), to trace with
``run_seed(seed, index)``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.evaluation.monte_carlo import (
    EvalConfig,
    RunResult,
    Simulator,
    evaluate,
    jobs_arg,
    run_seed,
)

DEFAULT_SPACINGS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2)


def _brief(summary: dict[str, object], results: Sequence[RunResult]) -> dict[str, object]:
    out = {k: v for k, v in summary.items() if k != 'per_run'}
    out['stuck'] = sum(r.outcome == 'stuck' for r in results)
    out['max_cycles'] = sum(r.outcome == 'max_cycles' for r in results)
    out['viewpoints_sd'] = float(np.std([r.viewpoints for r in results])) if results else None
    reached = [r.goal_error_m for r in results if r.reached_goal]
    out['goal_error_max_m'] = float(max(reached)) if reached else None
    fusions = sum(r.fusions for r in results)
    out['nees_above_share'] = sum(r.nees_above for r in results) / fusions if fusions else None
    # the runs that did not reach the goal, to trace (run i is run_seed(seed, i))
    out['failed_runs'] = [[i, r.outcome] for i, r in enumerate(results) if not r.reached_goal]
    return out


def _sweep(
    sim: Simulator, runs: int, seed: int, spacings: Sequence[float]
) -> list[dict[str, Any]]:
    rows = []
    for sp in spacings:
        fixed = Simulator(
            sim.scenario,
            sim.trajectory,
            sim.planner.config,
            EvalConfig(spacing=sp, threshold=sim.config.threshold),
        )
        results = []
        for i in range(runs):
            r = fixed.run('fixed', run_seed(seed, i))
            results.append(r)
            if r.collisions:
                break
        rows.append(
            {
                'spacing': sp,
                'runs': len(results),
                'collisions': int(sum(r.collisions for r in results)),
                'reached_goal': int(sum(r.reached_goal for r in results)),
                'viewpoints': float(np.mean([r.viewpoints for r in results])),
            }
        )
    return rows


def run_scenario(
    path: str,
    runs: int,
    baseline_runs: int,
    seed: int,
    spacings: Sequence[float],
    jobs: int = 1,
    rendered_runs: int = 0,
) -> dict[str, object]:
    """All figures of one scenario (``jobs`` worker processes for the planners' runs; the
    spacing sweep stops at its first collision and stays in this process). The planners run
    with ideal perception (the planner alone); ``rendered_runs`` online runs with rendered
    perception (the product) go beside them; ``baseline_runs = 0`` skips the baselines."""
    sc = load_scenario(path)
    sim = Simulator(sc, config=EvalConfig(perception='ideal'))
    rows: dict[str, object] = {'scenario': sc.name, 'length_m': sim.planner.table.length}
    t0 = time.perf_counter()
    s_on, r_on = evaluate(sim, 'online', runs, seed, progress=True, jobs=jobs)
    rows['online'] = _brief(s_on, r_on)
    if rendered_runs:
        seen = Simulator(sc, sim.trajectory, config=EvalConfig(perception='rendered'))
        s_r, r_r = evaluate(seen, 'online', rendered_runs, seed, progress=True, jobs=jobs)
        rows['rendered'] = _brief(s_r, r_r)
    if not baseline_runs:
        rows['seconds'] = time.perf_counter() - t0
        return rows
    n_narrow = sum(r.narrow_viewpoints for r in r_on)
    n_open = sum(r.open_viewpoints for r in r_on)
    rows['narrow_length_m'] = sim.narrow_length
    rows['open_length_m'] = sim.open_length
    rows['narrow_density'] = (
        n_narrow / (len(r_on) * sim.narrow_length) if sim.narrow_length else None
    )
    rows['open_density'] = n_open / (len(r_on) * sim.open_length) if sim.open_length else None
    off_runs = runs if sc.name == 'corridor_8m' else baseline_runs
    for kind, n in (('offline', off_runs), ('threshold', baseline_runs), ('fixed', baseline_runs)):
        s, r = evaluate(sim, kind, n, seed, progress=True, jobs=jobs)
        rows[kind] = _brief(s, r)
    rows['sweep'] = _sweep(sim, baseline_runs, seed, spacings)
    rows['seconds'] = time.perf_counter() - t0
    return rows


def _fmt(v: object, nd: int = 1) -> str:
    if v is None:
        return '—'
    if isinstance(v, float):
        return f'{v:.{nd}f}'
    return str(v)


def markdown(all_rows: Sequence[dict[str, Any]], runs: int, baseline_runs: int, seed: int) -> str:
    """The tables of docs/evaluation.md."""
    out = [
        f'Measured with `python -m viewplan_ros.evaluation.table --runs {runs} '
        f'--baseline-runs {baseline_runs} --seed {seed}`.',
        '',
        '### Perception: ideal and rendered (online planner)',
        '',
        '*Ideal*: the planned landmarks observed from the truth with their right ids (the '
        'planner alone). *Rendered*: images rendered from the truth, the segment detector and '
        "the localizer's own fusion, as over DDS (the product). NEES: of the pose after a "
        'fusion, against the truth; the last column is the share of fusions above '
        'χ²₃(99.9 %) = 16.27.',
        '',
        '| scenario | perception | runs | reached goal | collisions | false goals | stuck '
        '| viewpoints (mean ± sd) | fusions / viewpoint | empty batches / run '
        '| wrong associations | max NEES | NEES > 16.27 |',
        '| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: '
        '| ---: |',
    ]
    for rows in all_rows:
        for label, key in (('ideal', 'online'), ('rendered', 'rendered')):
            s = rows.get(key)
            if s is None:
                continue
            n, vp = s['runs'], float(s['viewpoints'])
            share = s.get('nees_above_share')
            out.append(
                f'| {rows["scenario"]} | {label} | {n} | {s["reached_goal"]} | '
                f'{s["collisions"]} | {s.get("false_goals", "—")} | {s["stuck"]} | '
                f'{_fmt(vp)} ± {_fmt(s["viewpoints_sd"])} | '
                f'{_fmt(s["fusions"] / (n * vp) if n and vp else None, 2)} | '
                f'{_fmt(s["empty_batches"] / n if n else None, 2)} | '
                f'{s["wrong_associations"]} | {_fmt(s["max_nees"], 1)} | '
                f'{"—" if share is None else f"{100 * share:.2f} %"} |'
            )
    if not all('offline' in rows for rows in all_rows):
        return '\n'.join(out) + '\n'
    out += [
        '',
        '### Planners (ideal perception)',
        '',
        '| scenario | planner | runs | reached goal | collisions | stuck | viewpoints (mean ± sd) '
        '| time to goal [s] | path [m] | min clearance [m] |',
        '| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |',
    ]
    for rows in all_rows:
        for kind in ('online', 'offline', 'threshold', 'fixed'):
            s = rows[kind]
            out.append(
                f'| {rows["scenario"]} | {kind} | {s["runs"]} | {s["reached_goal"]} | '
                f'{s["collisions"]} | {s["stuck"]} | {_fmt(s["viewpoints"])} ± '
                f'{_fmt(s["viewpoints_sd"])} | {_fmt(s["time_to_goal_s"])} | '
                f'{_fmt(s["path_length_m"], 2)} | {_fmt(s["min_clearance_m"], 3)} |'
            )
    out += [
        '',
        '### Fixed spacing needed to be as safe as online',
        '',
        '| scenario | online collisions | online viewpoints | largest collision-free spacing [m] '
        '| its viewpoints | extra viewpoints | spacings tried (runs until the first collision) |',
        '| --- | ---: | ---: | ---: | ---: | ---: | --- |',
    ]
    for rows in all_rows:
        on = rows['online']
        safe = [r for r in rows['sweep'] if r['collisions'] == 0]
        best = max(safe, key=lambda r: r['spacing']) if safe else None
        tried = ', '.join(f'{r["spacing"]:g} ({r["runs"]})' for r in rows['sweep'])
        extra = None if best is None else best['viewpoints'] - float(on['viewpoints'])
        out.append(
            f'| {rows["scenario"]} | {on["collisions"]} | {_fmt(on["viewpoints"])} | '
            f'{_fmt(None if best is None else best["spacing"])} | '
            f'{_fmt(None if best is None else best["viewpoints"])} | '
            f'{_fmt(extra)} | {tried} |'
        )
    out += [
        '',
        '### Adaptivity: online viewpoints per metre of trajectory',
        '',
        '| scenario | trajectory [m] | narrow [m] | viewpoints/m in narrow space '
        '| viewpoints/m in open space |',
        '| --- | ---: | ---: | ---: | ---: |',
    ]
    for rows in all_rows:
        out.append(
            f'| {rows["scenario"]} | {_fmt(rows["length_m"], 2)} | '
            f'{_fmt(rows["narrow_length_m"], 2)} | {_fmt(rows["narrow_density"], 2)} | '
            f'{_fmt(rows["open_density"], 2)} |'
        )
    return '\n'.join(out) + '\n'


def _root() -> Path:
    return Path(__file__).resolve().parents[2] / 'config' / 'scenarios'


def main(argv: Sequence[str] | None = None) -> int:
    """Run every scenario and print (or write) the tables."""
    parser = argparse.ArgumentParser(prog='python -m viewplan_ros.evaluation.table')
    parser.add_argument('--runs', type=int, default=1000)
    parser.add_argument('--baseline-runs', type=int, default=200, help='0: no baselines')
    parser.add_argument(
        '--rendered-runs',
        type=int,
        default=None,
        help='online runs with rendered perception (default: --runs; 0: none)',
    )
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--scenarios', nargs='*', default=None)
    parser.add_argument('--spacings', default=','.join(f'{s:g}' for s in DEFAULT_SPACINGS))
    parser.add_argument(
        '--jobs', type=int, default=None, help='worker processes (default: the CPUs available)'
    )
    parser.add_argument('--out', help='write the Markdown here')
    parser.add_argument('--json', help='write the figures (no per_run) here')
    parser.add_argument(
        '--merge', nargs='*', metavar='JSON', help='render the tables from saved --json files'
    )
    args = parser.parse_args(argv)
    jobs = jobs_arg(parser, args.jobs)
    if args.merge:
        merged = [row for f in args.merge for row in json.loads(Path(f).read_text())]
        order = {p.stem: i for i, p in enumerate(sorted(_root().glob('*.yaml')))}
        merged.sort(key=lambda r: order.get(r['scenario'], len(order)))
        text = markdown(merged, args.runs, args.baseline_runs, args.seed)
        if args.out:
            Path(args.out).write_text(text, encoding='utf-8')
        else:
            print(text)
        return 0
    paths = args.scenarios or [str(p) for p in sorted(_root().glob('*.yaml'))]
    spacings = [float(s) for s in args.spacings.split(',') if s]
    all_rows = []
    for path in paths:
        rendered = args.runs if args.rendered_runs is None else args.rendered_runs
        rows = run_scenario(
            path, args.runs, args.baseline_runs, args.seed, spacings, jobs, rendered
        )
        all_rows.append(rows)
        print(f'{rows["scenario"]}: {rows["seconds"]:.0f} s', file=sys.stderr, flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps(all_rows, indent=1) + '\n', encoding='utf-8')
        text = markdown(all_rows, args.runs, args.baseline_runs, args.seed)
        if args.out:
            Path(args.out).write_text(text, encoding='utf-8')
    if not args.out:
        print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
