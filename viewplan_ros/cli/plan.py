"""``viewplan-plan``: plan the off-line target trajectory of a scenario (section 3.1) alone.

Prints the trajectory's length, its segments and how much of it lies in narrow space, and with
``--plot`` draws the map, the obstacle regions, the enlarged regions, the narrow spaces and the
trajectory. A bad scenario or an unreachable goal prints one line on stderr and exits with 2.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

from viewplan_ros.cli.common import run_cli
from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.planning.trajectory import Arc, Line, TargetTrajectory, plan_target_trajectory


def describe(traj: TargetTrajectory, pm: PlanningMap, elapsed: float) -> str:
    """The text report: summary lines, then one line per segment."""
    lines = [
        f'scenario: {pm.scenario.name} ({pm.scenario.path})',
        f'safety margin: {pm.safety_margin:.3f} m (3 sigma lateral after s_max, Eq. 3-4)',
        f'turning radius: {pm.turning_radius:.3f} m',
        f'length: {traj.length:.3f} m',
        f'segments: {len(traj.segments)} '
        f'({sum(isinstance(g, Line) for g in traj.segments)} lines, '
        f'{sum(isinstance(g, Arc) for g in traj.segments)} arcs)',
        f'narrow: {traj.narrow_length:.3f} m '
        f'({100.0 * traj.narrow_length / traj.length:.1f} %) in {len(traj.narrow_spans)} span(s)'
        + ''.join(f' [{a:.2f}, {b:.2f}]' for a, b in traj.narrow_spans),
        f'planning time: {1e3 * elapsed:.1f} ms',
    ]
    s = 0.0
    for i, seg in enumerate(traj.segments):
        x, y = seg.start
        if isinstance(seg, Arc):
            kind = f'arc  r={seg.radius:.3f} {"left " if seg.turn > 0 else "right"}'
        else:
            kind = 'line' + ' ' * 14
        lines.append(
            f'  {i:3d} {kind} s={s:7.3f} len={seg.length:6.3f} from ({x:7.3f}, {y:7.3f}) '
            f'heading {math.degrees(seg.heading):8.2f} deg'
        )
        s += seg.length
    return '\n'.join(lines)


def plot(traj: TargetTrajectory, pm: PlanningMap, path: str) -> None:
    """Draw map, obstacle regions, enlarged regions, narrow spaces and trajectory (its narrow
    spans highlighted, its joints marked) into ``path`` (:mod:`viewplan_ros.evaluation.plot`)."""
    from viewplan_ros.evaluation import plot as mapplot

    fig, (ax,) = mapplot.new_figure((10, 7))
    mapplot.draw_map(ax, pm.scenario, pm, landmark_ids=True)
    sv, xy = traj.sample(0.02)
    spans = [xy[(sv >= a) & (sv <= b)] for a, b in traj.narrow_spans]
    joints = np.array([traj.point(s) for s in (0.0, *traj.joints, traj.length)])
    mapplot.draw_target_trajectory(ax, xy, narrow=spans, joints=joints)
    mapplot.finish_map(
        ax,
        f'{pm.scenario.name}: {traj.length:.2f} m, {len(traj.segments)} segments, '
        f'{traj.narrow_length:.2f} m narrow (margin {pm.safety_margin:.3f} m)',
    )
    ax.legend(loc='best', fontsize=7)
    mapplot.save_figure(fig, path, dpi=120)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``viewplan-plan``; returns the exit status (2 for a user error)."""
    return run_cli(_main, argv)


def _main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog='viewplan-plan', description='Plan the off-line target trajectory (section 3.1).'
    )
    parser.add_argument('--scenario', required=True, help='scenario file (YAML)')
    parser.add_argument('--plot', metavar='FILE.png', help='draw the map and trajectory')
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)  # ViewplanError: one line, exit 2 (run_cli)
    t0 = time.perf_counter()
    pm = PlanningMap.from_scenario(scenario)
    traj = plan_target_trajectory(scenario, pm)
    elapsed = time.perf_counter() - t0
    try:
        print(describe(traj, pm, elapsed), flush=True)
    except BrokenPipeError:  # e.g. piped into head; not an error of ours
        sys.stdout = open(os.devnull, 'w')  # silence the interpreter's final flush
        return 0
    if args.plot:
        try:
            plot(traj, pm, args.plot)
        except OSError as exc:
            print(f'error: cannot write {args.plot}: {exc.strerror or exc}', file=sys.stderr)
            return 2
        print(f'plot: {args.plot}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
