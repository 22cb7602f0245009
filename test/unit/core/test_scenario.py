"""Scenario files: typed, immutable values; every bad file gets its own clear error."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import pytest
import yaml

from viewplan_ros.core.errors import ScenarioError
from viewplan_ros.core.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'
BASE = yaml.safe_load((SCENARIOS / 'corridor_8m.yaml').read_text())


def write(tmp_path: Path, data: object, name: str = 'bad.yaml') -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


@pytest.mark.parametrize('path', sorted(SCENARIOS.glob('*.yaml')), ids=lambda p: p.stem)
def test_shipped_scenarios_load(path: Path) -> None:
    """Every shipped scenario loads, and its name matches its file name."""
    scenario = load_scenario(path)
    assert scenario.name == path.stem
    assert scenario.landmarks and scenario.robot.s_max > 0


def test_values_are_typed_immutable_and_in_radians() -> None:
    """Degrees become radians once; values are frozen."""
    s = load_scenario(SCENARIOS / 'corridor_8m.yaml')
    assert s.robot.max_steering == pytest.approx(0.5235987755982988)
    assert s.noise.sigma_steering == pytest.approx(0.05235987755982989)
    assert isinstance(s.camera.image_width, int)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.robot.s_max = 2.0  # type: ignore[misc]


def mutate(path: tuple, value: object, delete: bool = False) -> dict:
    data = copy.deepcopy(BASE)
    node = data
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


CASES = {
    'missing key': (
        mutate(('robot', 'wheelbase'), None, delete=True),
        'robot.wheelbase',
        'missing key',
    ),
    'unknown key': (mutate(('robot', 'wheel_base'), 0.5), 'robot.wheel_base', 'unknown key'),
    'unknown top key': (mutate(('walls',), []), 'walls', 'unknown key'),
    'wrong type': (mutate(('robot', 's_max'), 'fast'), 'robot.s_max', 'expected a number'),
    'bool is not a number': (
        mutate(('camera', 'baseline'), True),
        'camera.baseline',
        'expected a number',
    ),
    'float image size': (
        mutate(('camera', 'image_width'), 640.5),
        'camera.image_width',
        'expected an integer',
    ),
    'negative': (mutate(('noise', 'sigma_s'), -0.1), 'noise.sigma_s', 'must be >= 0'),
    'steering range': (
        mutate(('robot', 'max_steering_deg'), 95),
        'robot.max_steering_deg',
        'must be in (0, 90)',
    ),
    'self-intersecting polygon': (
        mutate(('obstacles', 0), [[3, 3], [5, 5], [5, 3], [3, 5]]),
        'obstacles[0]',
        'not simple',
    ),
    'degenerate polygon': (
        mutate(('obstacles', 0), [[3, 3], [4, 4], [5, 5]]),
        'obstacles[0]',
        'zero area',
    ),
    'bad vertex': (
        mutate(('obstacles', 0), [[3, 3], [4], [5, 5]]),
        'obstacles[0][1]',
        'expected a vertex',
    ),
    'duplicate landmark id': (
        mutate(('landmarks', 1, 'id'), 1),
        'landmarks[1].id',
        'already used by landmarks[0]',
    ),
    'landmark z order': (mutate(('landmarks', 0, 'z_max'), 0.1), 'landmarks[0].z_max', '> z_min'),
    'start inside an obstacle region': (
        mutate(('start', 'y'), 0.7),
        'start',
        'inside the obstacle region of obstacles[0]',
    ),
    'goal inside an obstacle region': (
        mutate(('goal',), {'x': 4.0, 'y': -0.8}),
        'goal',
        'inside the obstacle region',
    ),
    'not a mapping': ([1, 2, 3], '(top level)', 'expected a mapping'),
    'empty name': (mutate(('name',), ''), 'name', 'non-empty string'),
    'infinite': (mutate(('goal', 'x'), float('inf')), 'goal.x', 'finite'),
}


@pytest.mark.parametrize('case', sorted(CASES), ids=str)
def test_bad_scenario_gives_its_own_clear_error(tmp_path: Path, case: str) -> None:
    """Each defect is reported with the file, the key and what is wrong, in one line."""
    data, key, problem = CASES[case]
    path = write(tmp_path, data)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.key == key
    assert problem in err.problem
    assert str(err).startswith(f'{path}: {key}: ')
    assert '\n' not in str(err)


def test_unreadable_and_invalid_yaml(tmp_path: Path) -> None:
    """A missing file and broken YAML are ScenarioErrors too, with the line of the problem."""
    with pytest.raises(ScenarioError, match='cannot read'):
        load_scenario(tmp_path / 'nope.yaml')
    with pytest.raises(ScenarioError, match='line 2'):
        load_scenario(write(tmp_path, 'name: x\n- item\n'))


def test_paper_settings_match_the_shipped_corridor() -> None:
    """paper_settings() is section 3.2.3's setup, the same as corridor_8m's robot/camera/noise."""
    from viewplan_ros.core.scenario import paper_settings

    settings = paper_settings()
    assert {k: BASE[k] for k in ('robot', 'camera', 'noise')} == settings
    assert paper_settings(noise={'sigma_pan_deg': 2})['noise']['sigma_pan_deg'] == 2
    assert paper_settings()['noise']['sigma_pan_deg'] == 0  # fresh mappings every call
