"""The one map plotter (viewplan_ros.evaluation.plot): holes stay open, the three tools that use
it write their PNGs, and plotting is library code (no rclpy, matplotlib only when drawing)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.image import imread
from matplotlib.path import Path as MplPath

from viewplan_ros.cli import plan as plan_cli
from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.scenario import Scenario, load_scenario
from viewplan_ros.evaluation import monte_carlo, plot, run_summary
from viewplan_ros.evaluation.run_summary import CommandSample, PoseSample, RunLog

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
# corridor_8m's right wall and, beside the corridor, a room whose walls are 0.2 m thick with a
# 0.3 m slot in the top wall, narrower than the robot (2 x 0.25 m): the obstacle region of this
# one simple polygon closes around the room's inside, a polygon with a hole
ROOM = [[2.8, 1.0], [5.2, 1.0], [5.2, 3.4], [4.15, 3.4], [4.15, 3.2], [5.0, 3.2], [5.0, 1.2],
        [3.0, 1.2], [3.0, 3.2], [3.85, 3.2], [3.85, 3.4], [2.8, 3.4]]  # fmt: skip
IN_HOLE = (4.0, 2.2)  # the room's centre: free space, even inside the enlarged regions' hole
IN_ROOM_REGION = (3.1, 2.2)  # obstacle region inside the room, off the wall


@pytest.fixture
def room_file(repo: Path, tmp_path: Path) -> Path:
    """corridor_8m with its left wall replaced by the closed room."""
    data = yaml.safe_load((repo / 'config' / 'scenarios' / 'corridor_8m.yaml').read_text())
    data['name'] = 'closed_room'
    data['obstacles'] = [data['obstacles'][1], ROOM]
    data['landmarks'] = [lm for lm in data['landmarks'] if lm['y'] < 0] + [
        {'id': 30, 'x': 3.0, 'y': 1.0, 'z_min': 0.2, 'z_max': 1.8},
        {'id': 31, 'x': 5.0, 'y': 1.0, 'z_min': 0.2, 'z_max': 1.8},
    ]
    path = tmp_path / 'closed_room.yaml'
    path.write_text(yaml.safe_dump(data, default_flow_style=None))
    return path


@pytest.fixture
def room(room_file: Path) -> Scenario:
    """The closed room scenario, loaded."""
    return load_scenario(room_file)


REGION_RGB = tuple(bytes.fromhex(plot.STYLE['obstacle_region'].removeprefix('#')))
WHITE = (255, 255, 255)


def rendered_rgb(fig: Figure, ax: Axes, xy: tuple[float, float]) -> tuple[int, ...]:
    """The rendered colour of ``fig`` at the data point ``xy`` of ``ax``, grid lines off (they
    could cross the point)."""
    ax.grid(False)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]
    px, py = ax.transData.transform(xy)
    return tuple(int(c) for c in img[img.shape[0] - 1 - round(py), round(px), :3])


def signed_area(ring: np.ndarray) -> float:
    """Shoelace area of a closed ring: > 0 counter-clockwise."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def holes_around(ax: Axes, xy: tuple[float, float]) -> int:
    """How many interior rings (holes: a filled patch's rings after its first) of ``ax``'s
    patches enclose ``xy``."""
    return sum(
        1
        for p in ax.patches
        if p.get_fill()
        for ring in p.get_path().to_polygons()[1:]
        if MplPath(ring).contains_point(xy)
    )


def assert_hole_open(fig: Figure, ax: Axes) -> None:
    """The map of ``ax`` has a patch with the room's hole as a ring, and renders the room's
    centre as background and its region inside the room in the obstacle region's colour."""
    assert holes_around(ax, IN_HOLE) >= 1
    assert rendered_rgb(fig, ax, IN_HOLE) == WHITE
    assert rendered_rgb(fig, ax, IN_ROOM_REGION) == REGION_RGB


def test_the_room_region_has_a_hole(room: Scenario) -> None:
    """The test's map is what it claims: the room's obstacle region, alone and in the planning
    map's union, is a polygon with one hole around the room's centre."""
    from shapely.geometry import Point, Polygon

    piece = room.obstacle_regions()[1]
    assert len(piece.interiors) == 1 and Polygon(piece.interiors[0]).contains(Point(IN_HOLE))
    union = PlanningMap.from_scenario(room).obstacle_regions
    assert sum(len(g.interiors) for g in getattr(union, 'geoms', [union])) == 1


def test_region_paths_carry_the_hole_ring(room: Scenario) -> None:
    """The path of the room's region has two closed rings: the exterior, counter-clockwise,
    around the room, and the hole, clockwise, around its centre only."""
    from shapely.geometry import Polygon

    piece = room.obstacle_regions()[1]
    (path,) = plot.region_paths(piece)
    assert np.count_nonzero(path.codes == MplPath.MOVETO) == 2
    outer, hole = path.to_polygons()
    assert signed_area(outer) > 0 > signed_area(hole)
    assert signed_area(hole) == pytest.approx(-Polygon(piece.interiors[0]).area)
    assert MplPath(outer).contains_point(IN_HOLE) and MplPath(outer).contains_point(IN_ROOM_REGION)
    assert MplPath(hole).contains_point(IN_HOLE)
    assert not MplPath(hole).contains_point(IN_ROOM_REGION)


def test_overlapping_obstacles_do_not_cancel() -> None:
    """Two overlapping polygons of opposite orientation are two patches, so their overlap is
    filled (one compound path would leave it open under the non-zero rule); the legend names
    them once."""
    from shapely.geometry import Polygon

    a = Polygon([(0, 0), (2, 0), (2, 2), (0, 2)])  # counter-clockwise
    b = Polygon([(1, 1), (1, 3), (3, 3), (3, 1)])  # clockwise
    fig, (ax,) = plot.new_figure((4, 4))
    plot.fill_region(ax, [a, b], 'obstacle', facecolor='k', edgecolor='none')
    ax.set_xlim(-1, 4)
    ax.set_ylim(-1, 4)
    assert rendered_rgb(fig, ax, (1.5, 1.5)) == (0, 0, 0)
    assert len(ax.patches) == 2
    assert ax.get_legend_handles_labels()[1] == ['obstacle']


@pytest.mark.parametrize('with_planning_map', [False, True])
def test_the_hole_renders_as_background(room: Scenario, with_planning_map: bool) -> None:
    """Drawn alone or with the planning map's enlarged regions, the room's centre is left as
    background: the hole is drawn."""
    fig, (ax,) = plot.new_figure((8, 5))
    plot.draw_map(ax, room, PlanningMap.from_scenario(room) if with_planning_map else None)
    plot.finish_map(ax, 'closed_room')
    assert_hole_open(fig, ax)


@pytest.fixture
def saved_figures(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    """Every figure a tool saves through :func:`plot.save_figure`, kept for inspection."""
    figures: list[Figure] = []
    save = plot.save_figure

    def keep(fig: Figure, path: str | Path, dpi: int) -> None:
        figures.append(fig)
        save(fig, path, dpi)

    monkeypatch.setattr(plot, 'save_figure', keep)
    return figures


def assert_png_with_open_hole(png: Path, figures: list[Figure], size: tuple[int, int]) -> None:
    """``png`` is a PNG of ``size`` (width, height) pixels, and the map of the figure saved
    there leaves the room's inside uncovered but covers its region."""
    assert png.read_bytes()[:8] == PNG_MAGIC
    img = imread(png)
    assert img.shape[1::-1] == size and img.shape[2] in (3, 4)
    (fig,) = figures
    assert_hole_open(fig, fig.axes[0])


def test_viewplan_plan_plot(
    room_file: Path, tmp_path: Path, saved_figures: list[Figure], capsys: pytest.CaptureFixture
) -> None:
    """viewplan-plan --plot writes its PNG (10 x 7 in at 120 dpi) with the hole open."""
    png = tmp_path / 'plan.png'
    assert plan_cli.main(['--scenario', str(room_file), '--plot', str(png)]) == 0
    assert f'plot: {png}' in capsys.readouterr().out
    assert_png_with_open_hole(png, saved_figures, (1200, 840))


def test_viewplan_evaluate_plot(
    room_file: Path, tmp_path: Path, saved_figures: list[Figure], capsys: pytest.CaptureFixture
) -> None:
    """viewplan-evaluate --plot writes its PNG of run 0 (11 x 6 in at 120 dpi), hole open."""
    png = tmp_path / 'eval.png'
    rc = monte_carlo.main(
        ['--scenario', str(room_file), '--planner', 'online', '--runs', '1', '--jobs', '1',
         '--perception', 'ideal', '--plot', str(png), '--no-progress']
    )  # fmt: skip
    assert rc == 0
    capsys.readouterr()
    assert_png_with_open_hole(png, saved_figures, (1320, 720))


def test_bringup_run_plot(room: Scenario, tmp_path: Path, saved_figures: list[Figure]) -> None:
    """viewplan-bringup's plot of a run (run_summary.plot_run, 11 x 9 in at 110 dpi) along the
    corridor writes its PNG with the hole open; ellipses are derived from the poses."""
    log = RunLog(room)
    for k in range(9):
        t = 3.0 * k
        log.triggers.append((t, float(k), 0.0))
        log.poses.append(
            PoseSample(t, np.array([float(k), 0.0, 0.0]), np.diag([0.01, 0.02, 1e-4]))
        )
        log.commands.append(CommandSample(t, np.array([1.0, 0.0, 0.0]), 1.0 / 3.0))
        log.truth.append((t, float(k), 0.01 * k, 0.0))
    log.trajectory = np.array([[0.0, 0.0], [8.0, 0.0]])
    png = tmp_path / 'run.png'
    run_summary.plot_run(log, png)
    assert_png_with_open_hole(png, saved_figures, (1210, 990))
    ellipses = [p for p in saved_figures[0].axes[0].patches if not p.get_fill()]
    assert len(ellipses) == 9 + 8  # an estimate per viewpoint, a prediction from the second on


@pytest.mark.integration  # starts a process
def test_plotting_a_scenario_imports_no_rclpy(room_file: Path, tmp_path: Path) -> None:
    """Importing the plotter loads no matplotlib (it is imported when drawing); drawing and
    saving a scenario's map loads matplotlib but no rclpy."""
    png = tmp_path / 'map.png'
    code = (
        'import sys\n'
        'from viewplan_ros.evaluation import plot\n'
        "print('matplotlib' in sys.modules)\n"
        'from viewplan_ros.core.regions import PlanningMap\n'
        'from viewplan_ros.core.scenario import load_scenario\n'
        f'sc = load_scenario({str(room_file)!r})\n'
        'fig, (ax,) = plot.new_figure((6, 4))\n'
        'plot.draw_map(ax, sc, PlanningMap.from_scenario(sc))\n'
        f'plot.save_figure(fig, {str(png)!r}, 60)\n'
        "print('matplotlib' in sys.modules, 'rclpy' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ['False', 'True', 'False']
    assert png.read_bytes()[:8] == PNG_MAGIC
