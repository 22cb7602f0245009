"""Scenario fuzz: mutated shipped scenarios always give one clean ScenarioError, never a crash.

Every mutation below makes the file invalid by construction (a required key dropped, an unknown
key added, a wrong type, a non-finite, negative or huge number, a bad polygon, a duplicate
landmark id, a start or goal inside an obstacle region, a document that is not a mapping, broken
YAML, an empty file, binary junk), and mutations are stacked one to three deep. The property:
``parse_scenario``/``load_scenario`` raise a :class:`ViewplanError` every time, never another
exception, and its message is one line that starts with the file and names a key. The search is
derandomized, so every run (and CI) tries exactly the same cases; the test asserts how many it
tried and that every kind of mutation was among them. A few of the cases then go through the real
command-line tools, which must exit non-zero without a traceback.
"""

from __future__ import annotations

import collections
import copy
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from viewplan_ros.core.errors import ScenarioError, ViewplanError
from viewplan_ros.core.scenario import load_scenario, parse_scenario

REPO = Path(__file__).resolve().parents[3]
SCENARIOS = REPO / 'config' / 'scenarios'
SHIPPED = {p.stem: yaml.safe_load(p.read_text()) for p in sorted(SCENARIOS.glob('*.yaml'))}
EXAMPLES = int(
    os.environ.get('VIEWPLAN_FUZZ_EXAMPLES', '500')
)  # in-process cases (each one to three stacked mutations)

# The schema's sections and which numbers must be positive / non-negative (docs/interfaces.md).
SECTIONS = {
    (): {'name', 'robot', 'camera', 'noise', 'start', 'goal', 'obstacles', 'landmarks'},
    ('robot',): {'half_width', 'wheelbase', 'max_steering_deg', 's_max', 'cycle_time'},
    ('camera',): {
        'focal_length_px',
        'baseline',
        'image_width',
        'image_height',
        'height',
        'pan_limit_deg',
    },
    ('noise',): {
        'sigma_s',
        'sigma_steering_deg',
        'sigma_pan_deg',
        'sigma_pixel',
        'truncate_sigma',
    },
    ('start',): {'x', 'y', 'theta_deg'},
    ('goal',): {'x', 'y'},
}
LANDMARK_KEYS = {'id', 'x', 'y', 'z_min', 'z_max'}
NOT_NEGATIVE = {'robot', 'camera', 'noise'}  # every number there is >= 0 (most > 0)

Path_ = tuple[Any, ...]


def get(data: Any, path: Path_) -> Any:
    for k in path:
        data = data[k]
    return data


def put(data: Any, path: Path_, value: Any) -> None:
    get(data, path[:-1])[path[-1]] = value


def mappings(data: Any) -> list[tuple[Path_, set[str]]]:
    """The schema mappings present in ``data``, with their required keys."""
    out = [(p, keys) for p, keys in SECTIONS.items() if _is_map(data, p)]
    lms = data.get('landmarks') if isinstance(data, dict) else None
    if isinstance(lms, list):
        out += [
            (('landmarks', i), LANDMARK_KEYS) for i, m in enumerate(lms) if isinstance(m, dict)
        ]
    return out


def _is_map(data: Any, path: Path_) -> bool:
    try:
        return isinstance(get(data, path), dict)
    except (KeyError, IndexError, TypeError):
        return False


def numbers(data: Any, path: Path_ = ()) -> list[Path_]:
    """Paths of every number (not bool) in ``data``."""
    if isinstance(data, dict):
        return [q for k, v in data.items() for q in numbers(v, (*path, k))]
    if isinstance(data, list):
        return [q for i, v in enumerate(data) for q in numbers(v, (*path, i))]
    if isinstance(data, int | float) and not isinstance(data, bool):
        return [path]
    return []


def must_be_non_negative(path: Path_) -> bool:
    return path[0] in NOT_NEGATIVE or (
        path[0] == 'landmarks' and len(path) == 3 and path[2] in ('id', 'z_min', 'z_max')
    )


def obstacle_polygons(data: Any) -> list[int]:
    obs = data.get('obstacles') if isinstance(data, dict) else None
    return list(range(len(obs))) if isinstance(obs, list) else []


def valid_obstacle(data: Any, i: int) -> Polygon | None:
    try:
        poly = Polygon([(float(x), float(y)) for x, y in data['obstacles'][i]])
    except (TypeError, ValueError, OverflowError):
        return None
    return poly if poly.is_valid and poly.area > 0 else None


# --- values ------------------------------------------------------------------------------------

JUNK = st.one_of(
    st.text(max_size=12),
    st.booleans(),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
    st.dates(),
    st.binary(max_size=8),
)
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
NEGATIVE = st.one_of(st.floats(-1e6, -1e-9), st.integers(-(10**6), -1))
HUGE = st.one_of(
    st.floats(1e7, 1e308),
    st.floats(-1e308, -1e7),
    st.integers(2**31, 10**30),  # beyond every bound, landmark ids (int32) included
    st.integers(-(10**400), -(2**31)),
    st.just(10**400),
)
COORD = st.floats(-20, 20)


def bad_polygon() -> st.SearchStrategy[Any]:
    """Polygons that are not simple, degenerate, or not made of [x, y] vertices."""
    bowtie = st.tuples(COORD, COORD, st.floats(0.1, 5), st.floats(0.1, 5)).map(
        lambda t: [
            [t[0], t[1]],
            [t[0] + t[2], t[1] + t[3]],
            [t[0] + t[2], t[1]],
            [t[0], t[1] + t[3]],
        ]
    )
    collinear = st.tuples(COORD, COORD, st.floats(-3, 3), st.floats(-3, 3), st.integers(3, 6)).map(
        lambda t: [[t[0] + k * t[2], t[1] + k * t[3]] for k in range(t[4])]
    )
    one_point = st.tuples(COORD, COORD, st.integers(3, 5)).map(lambda t: [[t[0], t[1]]] * t[2])
    too_few = st.lists(st.tuples(COORD, COORD).map(list), max_size=2)
    bad_vertex = st.tuples(COORD, COORD, st.integers(0, 2), st.sampled_from([1, 3])).map(
        lambda t: (
            [[t[0], t[1]], [t[0] + 1, t[1]], [t[0] + 1, t[1] + 1]][: t[2]]
            + [[t[0]] * t[3]]
            + [[t[0], t[1] + 2], [t[0] - 1, t[1] + 1]]
        )
    )
    return st.one_of(bowtie, collinear, one_point, too_few, bad_vertex)


# --- mutations: each takes (draw, data) and mutates data in place; None = not applicable here ----


def drop_key(draw: Callable, data: Any) -> str | None:
    options = [(p, k) for p, keys in mappings(data) for k in sorted(keys) if k in get(data, p)]
    if not options:
        return None
    path, key = draw(st.sampled_from(options))
    del get(data, path)[key]
    return 'drop key'


def unknown_key(draw: Callable, data: Any) -> str | None:
    options = [p for p, _ in mappings(data)]
    if not options:
        return None
    path = draw(st.sampled_from(options))
    target = get(data, path)
    key = draw(st.one_of(st.text(min_size=1, max_size=30), st.integers(), st.just('a\nb')))
    if key in target:
        return None
    target[key] = draw(st.one_of(JUNK, st.floats(allow_nan=False)))
    return 'unknown key'


def wrong_type(draw: Callable, data: Any) -> str | None:
    options: list[Path_] = numbers(data)
    if isinstance(data, dict):
        options += [
            (k,) for k in ('name', 'robot', 'camera', 'noise', 'start', 'goal') if k in data
        ]
        options += [('obstacles', i) for i in obstacle_polygons(data)]
        options += [('obstacles', i, 0) for i in obstacle_polygons(data)]
        if isinstance(data.get('landmarks'), list):
            options += [('landmarks', i) for i in range(len(data['landmarks']))]
    if not options:
        return None
    path = draw(st.sampled_from(options))
    if path == ('name',):
        value = draw(st.one_of(st.integers(), st.none(), st.just('   '), st.just(''), JUNK))
        if isinstance(value, str) and value.strip():
            return None
    elif path == ('noise', 'truncate_sigma'):
        value = draw(JUNK)  # null is valid here
    elif path[0] == 'obstacles' and len(path) == 3:  # a vertex: anything but [x, y]
        value = draw(st.one_of(JUNK, st.none()).filter(lambda v: not isinstance(v, list)))
    else:
        value = draw(st.one_of(JUNK, st.none()))
    put(data, path, value)
    return 'wrong type'


def non_finite(draw: Callable, data: Any) -> str | None:
    options = numbers(data)
    if not options:
        return None
    put(data, draw(st.sampled_from(options)), draw(NON_FINITE))
    return 'non-finite number'


def negative(draw: Callable, data: Any) -> str | None:
    options = [p for p in numbers(data) if must_be_non_negative(p)]
    if not options:
        return None
    put(data, draw(st.sampled_from(options)), draw(NEGATIVE))
    return 'negative number'


def huge(draw: Callable, data: Any) -> str | None:
    options = numbers(data)
    if not options:
        return None
    put(data, draw(st.sampled_from(options)), draw(HUGE))
    return 'huge number'


def polygon(draw: Callable, data: Any) -> str | None:
    options = obstacle_polygons(data)
    if not options:
        return None
    put(data, ('obstacles', draw(st.sampled_from(options))), draw(bad_polygon()))
    return 'bad polygon'


def duplicate_id(draw: Callable, data: Any) -> str | None:
    lms = data.get('landmarks') if isinstance(data, dict) else None
    if not isinstance(lms, list) or len(lms) < 2:
        return None
    i, j = draw(st.lists(st.integers(0, len(lms) - 1), min_size=2, max_size=2, unique=True))
    if not (isinstance(lms[i], dict) and isinstance(lms[j], dict) and 'id' in lms[i]):
        return None
    lms[j]['id'] = lms[i]['id']
    return 'duplicate landmark id'


def z_order(draw: Callable, data: Any) -> str | None:
    lms = data.get('landmarks') if isinstance(data, dict) else None
    if not isinstance(lms, list) or not lms:
        return None
    lm = lms[draw(st.integers(0, len(lms) - 1))]
    try:
        z_min = float(lm['z_min'])
    except (TypeError, ValueError, OverflowError, KeyError):
        return None
    lm['z_max'] = z_min - draw(st.floats(0, 2))
    return 'z_max not above z_min'


def inside_obstacle(draw: Callable, data: Any) -> str | None:
    polys = [p for i in obstacle_polygons(data) if (p := valid_obstacle(data, i)) is not None]
    where = draw(st.sampled_from(['start', 'goal']))
    if not polys or not isinstance(data.get(where), dict):
        return None
    pt = draw(st.sampled_from(polys)).representative_point()
    data[where]['x'], data[where]['y'] = pt.x, pt.y
    return f'{where} inside an obstacle'


MUTATIONS = (
    drop_key,
    unknown_key,
    wrong_type,
    non_finite,
    negative,
    huge,
    polygon,
    duplicate_id,
    z_order,
    inside_obstacle,
)


@st.composite
def mutated(draw: Callable) -> tuple[str, Any, list[str]]:
    """A shipped scenario with one to three mutations, or a document that is not a mapping."""
    name = draw(st.sampled_from(sorted(SHIPPED)))
    if draw(st.integers(0, 19)) == 0:
        doc = draw(st.one_of(st.none(), st.lists(st.integers(), max_size=3), st.text(), JUNK))
        return name, doc, ['not a mapping']
    data = copy.deepcopy(SHIPPED[name])
    applied: list[str] = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(MUTATIONS))(draw, data)
        if kind is not None:
            applied.append(kind)
    if not applied:  # every draw was inapplicable: fall back to one that always applies
        applied.append(drop_key(draw, data) or 'drop key')
    return name, data, applied


def broken_text() -> st.SearchStrategy[tuple[str, bytes]]:
    """File contents that are not a scenario at all: broken YAML, empty, binary junk."""
    text = (SCENARIOS / 'corridor_8m.yaml').read_text()
    lines = text.splitlines(keepends=True)
    breakers = [
        '\t- x',
        ': : :',
        '[unclosed',
        '{a: 1',
        '  bad indent: [',
        '"open',
        '*nothere',
        'when: 2001-13-45',
        'hex: !!int 0x',
        'f: !!float abc',
        'deep: ' + '[' * 3000,
        'obj: !!python/object:os.system {}',
    ]
    broken = st.tuples(st.integers(8, len(lines)), st.sampled_from(breakers)).map(
        lambda t: ('broken YAML', ''.join(lines[: t[0]] + [t[1] + '\n'] + lines[t[0] :]).encode())
    )
    keyed = [i for i, line in enumerate(lines) if ':' in line and line.lstrip()[:1] not in '#-']
    duplicate = st.sampled_from(keyed).map(
        lambda i: ('duplicate YAML key', ''.join(lines[: i + 1] + lines[i:]).encode())
    )
    empty = st.sampled_from([b'', b'\n', b'# only a comment\n', b'---\n', b'...\n'])
    junk = st.binary(min_size=1, max_size=200)
    return st.one_of(
        broken,
        duplicate,
        empty.map(lambda b: ('empty file', b)),
        junk.map(lambda b: ('binary junk', b)),
    )


def check_error(err: BaseException, path: str) -> None:
    """A ViewplanError in one line: ``FILE: KEY: problem``."""
    assert isinstance(err, ViewplanError), f'{type(err).__name__} escaped: {err!r}'
    msg = str(err)
    assert '\n' not in msg and '\r' not in msg, repr(msg)
    assert msg.startswith(f'{path}: '), msg
    assert isinstance(err, ScenarioError) and err.key.strip(), msg
    assert msg.startswith(f'{path}: {err.key}: ') and err.problem.strip(), msg
    assert len(msg) < 400, msg


def test_mutated_scenarios_always_give_one_clean_error() -> None:
    """500 derandomized cases of stacked mutations and broken files: each one a ScenarioError
    in one line naming the file and the key; no other exception ever escapes."""
    tried: collections.Counter[str] = collections.Counter()
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / 'mutated.yaml'

        @settings(
            max_examples=EXAMPLES,
            derandomize=True,
            database=None,
            deadline=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        )
        @given(st.one_of(mutated(), broken_text()))
        def check(case: Any) -> None:
            if len(case) == 2:  # (kind, file content): a file that is not a scenario at all
                kind, content = case
                target.write_bytes(content)
                kinds = [kind]
                call = lambda: load_scenario(target)  # noqa: E731
                where = str(target)
            else:
                name, data, kinds = case
                where = f'{name}.yaml'
                call = lambda: parse_scenario(data, where)  # noqa: E731
            try:
                call()
            except Exception as exc:  # noqa: BLE001 -- any other type is the failure we hunt
                check_error(exc, where)
            else:
                pytest.fail(f'{kinds} loaded without an error:\n{case!r}'[:2000])
            tried.update(kinds)
            tried['(cases)'] += 1

        check()
    cases = tried.pop('(cases)')
    print(f'\nscenario fuzz: {cases} cases, mutations {dict(sorted(tried.items()))}')
    assert cases >= EXAMPLES
    expected = {
        'drop key',
        'unknown key',
        'wrong type',
        'non-finite number',
        'negative number',
        'huge number',
        'bad polygon',
        'duplicate landmark id',
        'z_max not above z_min',
        'start inside an obstacle',
        'goal inside an obstacle',
        'not a mapping',
        'broken YAML',
        'duplicate YAML key',
        'empty file',
        'binary junk',
    }
    assert expected <= set(tried), expected - set(tried)


# --- the real tools ----------------------------------------------------------------------------


def _bad_files(tmp: Path) -> dict[str, Path]:
    """One file per family, for the command-line runs."""
    base = SHIPPED['corridor_8m']
    files: dict[str, Any] = {}
    d = copy.deepcopy(base)
    d['robot']['s_max'] = 10**400
    files['huge integer'] = yaml.safe_dump(d)
    d = copy.deepcopy(base)
    d['obstacles'][0] = [[3, 3], [5, 5], [5, 3], [3, 5]]
    files['bowtie'] = yaml.safe_dump(d)
    d = copy.deepcopy(base)
    d['goal'] = {'x': 8.0, 'y': 0.0}
    # a wall across the corridor: the goal lies beyond it, no trajectory reaches it
    d['obstacles'].append([[4.0, -0.7], [4.2, -0.7], [4.2, 0.7], [4.0, 0.7]])
    files['unreachable goal'] = yaml.safe_dump(d)
    files['binary junk'] = b'\x00\xff\xfe\x89PNG\r\n\x1a\n\x00\x00'
    files['empty'] = ''
    out = {}
    for i, (kind, content) in enumerate(files.items()):
        p = tmp / f'bad_{i}.yaml'
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)
        out[kind] = p
    return out


@pytest.mark.integration
def test_command_line_tools_exit_cleanly_on_bad_scenarios(tmp_path: Path) -> None:
    """viewplan-plan, viewplan-evaluate and viewplan-bringup on bad files: exit status non-zero,
    an `error:` line naming the file, no traceback (all runs in parallel, bounded)."""
    files = _bad_files(tmp_path)
    tools = {
        'plan': ['viewplan_ros.cli.plan'],
        'evaluate': ['viewplan_ros.evaluation.monte_carlo', '--planner', 'online', '--runs', '2'],
        'bringup': ['viewplan_ros.cli.bringup', '--timeout', '30'],
    }
    runs = []
    for kind, path in files.items():
        for tool, (module, *extra) in tools.items():
            if tool != 'plan' and kind in ('empty', 'unreachable goal'):
                continue  # plan covers these; keep the suite short
            cmd = [sys.executable, '-m', module, '--scenario', str(path), *extra]
            proc = subprocess.Popen(
                cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
            runs.append((tool, kind, path, proc))
    problems = []
    for tool, kind, path, proc in runs:
        try:
            _, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            problems.append(f'{tool} on {kind}: timed out')
            continue
        if proc.returncode == 0 or 'Traceback' in err or str(path) not in err:
            problems.append(f'{tool} on {kind}: exit {proc.returncode}\n{err}')
    print(f'\nscenario fuzz: {len(runs)} command-line runs')
    assert not problems, '\n'.join(problems)
