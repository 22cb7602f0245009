"""viewplan-evaluate: the closed loop of library code, baselines, summary JSON, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from maps import every_map

from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.evaluation.monte_carlo import (
    PLANNERS,
    RUN_FIELDS,
    SUMMARY_FIELDS,
    EvalConfig,
    Simulator,
    evaluate,
    main,
    plot_run,
    run_seed,
)
from viewplan_ros.planning.trajectory import TargetTrajectory

CORRIDOR = Path(__file__).resolve().parents[3] / 'config' / 'scenarios' / 'corridor_8m.yaml'
# the planner's own regressions isolate it from perception
IDEAL = EvalConfig(perception='ideal')


@pytest.fixture(scope='module')
def sim() -> Simulator:
    """The corridor with its straight target trajectory."""
    sc = load_scenario(CORRIDOR)
    return Simulator(sc, TargetTrajectory.straight((sc.start.x, sc.start.y), sc.goal))


@pytest.fixture(scope='module')
def ideal_sim(sim: Simulator) -> Simulator:
    """The same with ideal perception, for what does not depend on perception (the rendered
    loop's seeding: test_sim_perception)."""
    return Simulator(sim.scenario, sim.trajectory, config=IDEAL)


def test_online_closed_loop_reaches_the_goal_without_collision(
    sim: Simulator, ideal_sim: Simulator
) -> None:
    """Closed-loop online runs on corridor_8m reach the goal and never collide (the planner
    alone: ideal perception; test_sim_perception runs the rendered loop)."""
    summary, results = evaluate(ideal_sim, 'online', 12, seed=11)
    assert summary['collisions'] == 0
    assert summary['reached_goal'] == 12
    assert all(r.min_clearance_m > 0.0 for r in results)
    lower = sim.planner.table.length / sim.s_max
    assert all(r.viewpoints >= lower for r in results)
    tol = sim.planner.config.goal_tolerance
    assert all(r.goal_error_m <= tol + 0.05 for r in results)


def test_summary_has_exactly_the_design_fields(sim: Simulator) -> None:
    """Summary keys are the contract's (docs/interfaces.md), per_run entries carry the
    per-run fields only; the perception totals are the sums of the runs'."""
    summary, _ = evaluate(sim, 'fixed', 3, seed=1)
    assert tuple(summary) == SUMMARY_FIELDS
    assert set(summary) == {
        'scenario', 'planner', 'runs', 'reached_goal', 'collisions', 'viewpoints',
        'time_to_goal_s', 'path_length_m', 'min_clearance_m', 'fusions', 'empty_batches',
        'wrong_associations', 'max_nees', 'false_goals', 'per_run',
    }  # fmt: skip
    assert len(summary['per_run']) == 3
    for run in summary['per_run']:
        assert tuple(run) == RUN_FIELDS
    for key in ('fusions', 'empty_batches', 'wrong_associations', 'false_goals'):
        assert summary[key] == sum(r[key] for r in summary['per_run'])
    assert summary['max_nees'] == max(r['max_nees'] for r in summary['per_run'])
    assert summary['scenario'] == 'corridor_8m' and summary['planner'] == 'fixed'
    json.dumps(summary)  # serialisable


def test_time_is_viewpoints_times_cycle(ideal_sim: Simulator) -> None:
    """time_to_goal_s = viewpoints x cycle_time for every run that reached the goal."""
    _, results = evaluate(ideal_sim, 'online', 3, seed=5)
    for r in results:
        if r.reached_goal:
            assert r.time_to_goal_s == pytest.approx(
                r.viewpoints * ideal_sim.scenario.robot.cycle_time
            )


def test_reproducible_with_a_seed(ideal_sim: Simulator) -> None:
    """The same seed gives the same runs; another seed gives other runs."""
    a, _ = evaluate(ideal_sim, 'online', 2, seed=3)
    b, _ = evaluate(ideal_sim, 'online', 2, seed=3)
    c, _ = evaluate(ideal_sim, 'online', 2, seed=4)
    assert a == b
    assert a['per_run'] != c['per_run']


def test_run_is_independent_of_the_run_count(ideal_sim: Simulator) -> None:
    """Run i under a seed is the same whether 2 or 3 runs are made (per-run generators)."""
    _, two = evaluate(ideal_sim, 'online', 2, seed=9)
    _, three = evaluate(ideal_sim, 'online', 3, seed=9)
    assert two[1].as_dict() == three[1].as_dict()


@pytest.mark.integration  # starts a process
@pytest.mark.parametrize('kind', ['online', 'offline'])
def test_worker_processes_give_the_same_runs(sim: Simulator, kind: str) -> None:
    """--jobs: runs spread over 2 worker processes give the same summary and results, in the
    same order, as one process."""
    one, r1 = evaluate(sim, kind, 6, seed=11, jobs=1)
    two, r2 = evaluate(sim, kind, 6, seed=11, jobs=2)
    assert one == two
    assert [r.as_dict() for r in r1] == [r.as_dict() for r in r2]


def test_cli_refuses_zero_jobs(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main(['--scenario', str(CORRIDOR), '--planner', 'online', '--runs', '1', '--jobs', '0'])
    assert exc.value.code == 2 and '--jobs must be >= 1' in capsys.readouterr().err


@pytest.mark.parametrize('kind', [p for p in PLANNERS if p != 'online'])
def test_baselines_run(sim: Simulator, kind: str) -> None:
    """Each baseline completes runs with the same motion model and collision check."""
    summary, results = evaluate(sim, kind, 2, seed=2)
    assert summary['runs'] == 2
    assert all(r.viewpoints > 0 and r.path_length_m > 0 for r in results)
    assert all(
        r.outcome in ('goal', 'false_goal', 'collision', 'stuck', 'max_cycles') for r in results
    )


def test_fixed_spacing_sets_the_viewpoints() -> None:
    """Halving the fixed spacing about doubles the viewpoints."""
    sc = load_scenario(CORRIDOR)
    traj = TargetTrajectory.straight((0.0, 0.0), sc.goal)
    coarse = Simulator(sc, traj, config=EvalConfig(spacing=0.8, perception='ideal'))
    fine = Simulator(sc, traj, config=EvalConfig(spacing=0.4, perception='ideal'))
    vc = evaluate(coarse, 'fixed', 3, seed=0)[0]['viewpoints']
    vf = evaluate(fine, 'fixed', 3, seed=0)[0]['viewpoints']
    assert 1.6 < vf / vc < 3.0


def test_offline_plan_is_made_once_on_predicted_states(sim: Simulator) -> None:
    """Offline viewpoints are increasing arc lengths ending at the goal (within the goal
    tolerance: the plan has no observation there to make the last landing step safe)."""
    us = sim.offline_viewpoints()
    assert len(us) >= sim.planner.table.length / sim.s_max - 1
    assert all(b > a for a, b in zip(us[:-1], us[1:], strict=True))
    tol = sim.planner.config.goal_tolerance
    assert sim.planner.table.length - tol <= us[-1] <= sim.planner.table.length + 1e-6


@pytest.mark.integration  # starts a process
def test_cli_writes_the_summary_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """viewplan-evaluate writes the summary JSON and the plot, exit 0."""
    out = tmp_path / 's.json'
    png = tmp_path / 'p.png'
    rc = main(
        ['--scenario', str(CORRIDOR), '--planner', 'online', '--runs', '2', '--seed', '1',
         '--summary', str(out), '--plot', str(png), '--no-progress']
    )  # fmt: skip
    assert rc == 0
    data = json.loads(out.read_text())
    assert data['runs'] == 2 and tuple(data) == SUMMARY_FIELDS
    assert png.stat().st_size > 10_000
    assert json.loads(capsys.readouterr().out)['planner'] == 'online'


def test_cli_bad_scenario_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """A bad scenario: one line on stderr naming the problem, exit status 2."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text(CORRIDOR.read_text().replace('wheelbase: 0.5', 'wheelbase: -1'))
    rc = main(['--scenario', str(bad), '--planner', 'online', '--runs', '1', '--no-progress'])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and 'robot.wheelbase' in err
    rc = main(['--scenario', str(tmp_path / 'missing.yaml'), '--planner', 'fixed', '--runs', '1'])
    assert rc == 2


def test_plot_of_a_recorded_run(sim: Simulator, tmp_path: Path) -> None:
    """A recorded run keeps one cycle per viewpoint and plots."""
    r = sim.run('online', run_seed(0, 0), record=True)
    assert len(r.cycles) == r.viewpoints
    plot_run(sim, r, tmp_path / 'run.png')
    assert (tmp_path / 'run.png').stat().st_size > 10_000


@pytest.mark.parametrize(
    'name', every_map(['corridor_8m', 'doorway_turn', 'gap_field', 'lab_13m', 'open_hall'])
)
def test_online_reaches_the_goal_on_every_shipped_scenario(name: str) -> None:
    """A small seeded Monte Carlo on each shipped scenario (its own planned trajectory): every
    run reaches the goal, none collides, with ideal perception (the planner alone;
    docs/evaluation.md has the 1000-run figures of both)."""
    sc = load_scenario(CORRIDOR.parent / f'{name}.yaml')
    summary, results = evaluate(Simulator(sc, config=IDEAL), 'online', 3, seed=0)
    assert summary['collisions'] == 0
    assert [r.outcome for r in results] == ['goal'] * 3


@pytest.mark.parametrize(
    ('name', 'runs'),
    [('doorway_turn', (301, 392)), ('gap_field', (746,)), ('lab_13m', (392, 739))],
)
def test_runs_that_collided_with_one_eq3_ellipse_reach_the_goal(name: str, runs: tuple) -> None:
    """The five collisions of 5000 runs (seed 0) with the worst positions of one 4-sigma
    ellipse of Eq. (3): with the prior's ellipse plus the exact input box each reaches the
    goal without touching an obstacle region."""
    sim = Simulator(load_scenario(CORRIDOR.parent / f'{name}.yaml'), config=IDEAL)
    for i in runs:
        r = sim.run('online', run_seed(0, i))
        assert r.collisions == 0 and r.min_clearance_m > 0.0, (name, i)
        assert r.reached_goal, (name, i, r.outcome)


@pytest.mark.parametrize(
    ('name', 'runs'),
    [
        # gap_field 815 reaches the goal without backing up since the lone gate and the
        # stops' carried batches (ekf.joined) changed where it stands
        ('gap_field', (6,)),
        ('doorway_turn', (264,)),
        ('lab_13m', (312,)),
        ('open_hall', (853,)),
    ],
)
def test_runs_that_stood_trapped_back_up_and_reach_the_goal(name: str, runs: tuple) -> None:
    """Runs (seed 0) that stood for ever where no forward plan was safe, before the back-up
    manoeuvre (past the goal beside it, or facing a region nearer than the turning circle):
    each backs up, reaches the goal and touches no obstacle region."""
    sim = Simulator(load_scenario(CORRIDOR.parent / f'{name}.yaml'), config=IDEAL)
    for i in runs:
        r = sim.run('online', run_seed(0, i), record=True)
        assert r.reached_goal and r.collisions == 0 and r.min_clearance_m > 0.0, (name, i)
        assert any(c.command[0] < 0.0 for c in r.cycles), (name, i)
