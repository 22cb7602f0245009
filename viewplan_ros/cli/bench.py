"""``viewplan-bench``: the benchmark table (speed and memory targets live here, not in tests)."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
from collections.abc import Sequence

from viewplan_ros.cli import benchmarks
from viewplan_ros.cli.benchmarks import Row
from viewplan_ros.cli.common import run_cli


def sections() -> list[str]:
    """Names of the benchmark modules in :mod:`viewplan_ros.cli.benchmarks`, sorted."""
    return sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__))


def run(only: Sequence[str] | None = None, quick: bool = False) -> list[Row]:
    """Run the selected sections (all by default) and return their rows."""
    rows: list[Row] = []
    for name in sections():
        if only and name not in only:
            continue
        module = importlib.import_module(f'{benchmarks.__name__}.{name}')
        rows.extend(module.run(quick=quick))
    return rows


def format_table(rows: Sequence[Row]) -> str:
    """A fixed-width table: section, metric, value, unit, target, met."""
    head = ('section', 'metric', 'value', 'unit', 'target', 'met')
    body = [
        (
            r.section,
            r.metric,
            f'{r.value:.4g}',
            r.unit,
            r.target,
            '' if r.met is None else ('yes' if r.met else 'NO'),
        )
        for r in rows
    ]
    widths = [max(len(str(c)) for c in col) for col in zip(head, *body, strict=True)]
    lines = [
        '  '.join(str(c).ljust(w) for c, w in zip(line, widths, strict=True)).rstrip()
        for line in (head, *body)
    ]
    lines.insert(1, '  '.join('-' * w for w in widths))
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the benchmark table; ``--json FILE`` also writes the rows as JSON."""
    return run_cli(_main, argv)


def _main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog='viewplan-bench', description=__doc__)
    parser.add_argument('--json', metavar='FILE', help='also write the rows to FILE as JSON')
    parser.add_argument('--only', nargs='*', choices=sections(), help='run only these sections')
    parser.add_argument('--quick', action='store_true', help='fewer repetitions (a smoke run)')
    args = parser.parse_args(argv)
    rows = run(args.only, quick=args.quick)
    print(format_table(rows))
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as fh:
            json.dump([r.as_dict() for r in rows], fh, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
