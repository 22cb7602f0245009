"""Scenario files: a known map plus a mission, loaded into typed, immutable values.

The format is in docs/interfaces.md ("Scenario files"). Lengths are metres; a key ending in
``_deg`` is in degrees and is converted to radians here, once, so nothing downstream sees degrees.
Every problem raises :class:`~viewplan_ros.core.errors.ScenarioError` naming the file, the key and
what is wrong, before anything starts. Missing and unknown keys are errors.

Checks that need the trajectory planner (a goal that no trajectory reaches) belong to it; this
module checks what the file alone can tell.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from viewplan_ros.core.errors import ScenarioError
from viewplan_ros.core.motion import MotionNoise
from viewplan_ros.core.stereo import StereoRig


@dataclass(frozen=True)
class Robot:
    """Robot geometry and limits; angles in radians."""

    half_width: float
    wheelbase: float
    max_steering: float
    s_max: float
    cycle_time: float


@dataclass(frozen=True)
class Camera:
    """Stereo head; ``baseline`` is 2a [m], ``height`` above the floor [m]."""

    focal_length_px: float
    baseline: float
    image_width: int
    image_height: int
    height: float
    pan_limit: float

    @property
    def rig(self) -> StereoRig:
        """The stereo geometry of Eq. (5) and (11)."""
        return StereoRig(focal_length=self.focal_length_px, half_baseline=0.5 * self.baseline)


@dataclass(frozen=True)
class Noise:
    """Eq. (4) and the pixel error of Eq. (6); ``truncate_sigma`` None means untruncated."""

    sigma_s: float
    sigma_steering: float
    sigma_pan: float
    sigma_pixel: float
    truncate_sigma: float | None


@dataclass(frozen=True)
class Pose2D:
    """A planar pose [m, m, rad]."""

    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class Landmark:
    """A known vertical segment at (x, y) spanning z_min..z_max above the floor [m]."""

    id: int
    x: float
    y: float
    z_min: float
    z_max: float


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``obstacles`` are tuples of (x, y) vertices in file order."""

    name: str
    path: str
    robot: Robot
    camera: Camera
    noise: Noise
    start: Pose2D
    goal: tuple[float, float]
    obstacles: tuple[tuple[tuple[float, float], ...], ...]
    landmarks: tuple[Landmark, ...]

    @property
    def motion_noise(self) -> MotionNoise:
        """The input-noise model of Eq. (4) for this robot."""
        return MotionNoise(
            sigma_s=self.noise.sigma_s,
            sigma_lambda=self.noise.sigma_steering,
            sigma_psi=self.noise.sigma_pan,
            s_max=self.robot.s_max,
        )

    def obstacle_polygons(self) -> list[Polygon]:
        """The obstacles as shapely polygons."""
        return [Polygon(p) for p in self.obstacles]

    def obstacle_regions(self) -> list[Polygon]:
        """Obstacle regions (section 3.1): each obstacle grown by the robot's half width."""
        return [p.buffer(self.robot.half_width) for p in self.obstacle_polygons()]


# Upper bounds: a number beyond these is a typo, not a map (and would overflow, or allocate
# gigabytes, downstream). Coordinates and angles are bounded by MAX_MAGNITUDE.
MAX_MAGNITUDE = 1.0e4  # |x|, |y| [m] (10 km: planning time grows with the map), angles [deg]
MAX_LENGTH = 100.0  # robot and camera dimensions, s_max, sigma_s [m]
MAX_CYCLE_TIME = 3600.0  # [s]
MAX_FOCAL_LENGTH = 1.0e5  # [px]
MAX_IMAGE_SIZE = 8192  # [px] per side
MAX_SIGMA_DEG = 90.0  # steering and pan noise [deg]
MAX_SIGMA_PIXEL = 1000.0  # [px]
MAX_TRUNCATE_SIGMA = 100.0
MAX_HEIGHT = 1000.0  # landmark z [m]
MAX_LANDMARK_ID = 2**31 - 1  # int32 in the detections message

# --- validation helpers ----------------------------------------------------------------------


class _Reader:
    """Reads typed values from nested mappings, raising ScenarioError with dotted key paths."""

    def __init__(self, path: str) -> None:
        self.path = path

    def fail(self, key: str, problem: str) -> ScenarioError:
        return ScenarioError(self.path, key, problem)

    def mapping(self, value: Any, key: str, keys: set[str]) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(
                key, f'expected a mapping with keys {sorted(keys)}, got {_kind(value)}'
            )
        unknown = sorted(_key_text(k) for k in value if k not in keys)
        if unknown:
            raise self.fail(_join(key, unknown[0]), f'unknown key (allowed: {sorted(keys)})')
        missing = sorted(keys - set(value))
        if missing:
            raise self.fail(_join(key, missing[0]), 'missing key')
        return value

    def number(
        self,
        value: Any,
        key: str,
        check: Callable[[float], bool] | None = None,
        requirement: str = '',
        limit: float = MAX_MAGNITUDE,
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f'expected a number, got {_kind(value)}')
        try:
            v = float(value)
        except OverflowError:
            v = math.inf if value > 0 else -math.inf
        if math.isnan(v) or (math.isinf(v) and isinstance(value, float)):
            raise self.fail(key, f'expected a finite number, got {value!r}')
        if not abs(v) <= limit:
            raise self.fail(key, f'must lie within +-{limit:g}, got {_short(value)}')
        if check is not None and not check(v):
            raise self.fail(key, f'must be {requirement}, got {value!r}')
        return v

    def positive(self, value: Any, key: str, limit: float = MAX_MAGNITUDE) -> float:
        return self.number(value, key, lambda v: v > 0.0, '> 0', limit)

    def non_negative(self, value: Any, key: str, limit: float = MAX_MAGNITUDE) -> float:
        return self.number(value, key, lambda v: v >= 0.0, '>= 0', limit)

    def integer(self, value: Any, key: str, minimum: int, maximum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f'expected an integer, got {_kind(value)}')
        if not minimum <= value <= maximum:
            raise self.fail(key, f'must be in [{minimum}, {maximum}], got {_short(value)}')
        return value

    def sequence(self, value: Any, key: str, min_len: int = 0) -> list[Any]:
        if not isinstance(value, list | tuple):
            raise self.fail(key, f'expected a list, got {_kind(value)}')
        if len(value) < min_len:
            raise self.fail(key, f'expected at least {min_len} entries, got {len(value)}')
        return list(value)


def _kind(value: Any) -> str:
    return 'null' if value is None else f'{type(value).__name__} {_short(value)}'


def _short(value: Any, width: int = 60) -> str:
    """``repr(value)`` on one line, cut to ``width`` characters (huge integers included)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**30:
        return f'an integer of {len(str(abs(value)))} digits'
    text = repr(value)
    return text if len(text) <= width else text[: width - 3] + '...'


def _key_text(key: Any) -> str:
    """A mapping key as it appears in a message: plain names as they are, anything else quoted."""
    if isinstance(key, str) and key.isprintable() and key.strip() == key and 0 < len(key) <= 40:
        return key
    return _short(key, 40)


def _collinear(pts: list[tuple[float, float]]) -> bool:
    """All vertices on one line, to rounding (a degenerate polygon rather than a crossing one)."""
    x0, y0 = pts[0]
    scale = max(max(abs(x - x0), abs(y - y0)) for x, y in pts)
    tol = _DEGENERATE * scale * scale
    return all(
        abs((x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)) <= tol
        for (x1, y1), (x2, y2) in zip(pts[1:], pts[2:], strict=False)
    )


# A polygon whose area is below this fraction of its perimeter squared is a line, to rounding
# (a 10 m wall 1 cm thick has 2.5e-4).
_DEGENERATE = 1e-9


def _join(key: str, sub: str) -> str:
    return f'{key}.{sub}' if key and key != TOP_KEY else sub


TOP_KEY = '(top level)'  # the key named when the document itself is wrong


_TOP = {'name', 'robot', 'camera', 'noise', 'start', 'goal', 'obstacles', 'landmarks'}
_ROBOT = {'half_width', 'wheelbase', 'max_steering_deg', 's_max', 'cycle_time'}
_CAMERA = {'focal_length_px', 'baseline', 'image_width', 'image_height', 'height', 'pan_limit_deg'}
_NOISE = {'sigma_s', 'sigma_steering_deg', 'sigma_pan_deg', 'sigma_pixel', 'truncate_sigma'}
_LANDMARK = {'id', 'x', 'y', 'z_min', 'z_max'}


def paper_settings(
    robot: Mapping[str, Any] | None = None,
    camera: Mapping[str, Any] | None = None,
    noise: Mapping[str, Any] | None = None,
) -> dict[str, dict[str, Any]]:
    """The ``robot``, ``camera`` and ``noise`` sections of the paper's simulation (section
    3.2.3: s_max 1 m, sigma_s 0.1 m, 3 deg steering, 0 pan, 1 px), as scenario-file mappings
    for building scenarios in code (tests, benchmarks, generated maps); the arguments override
    single keys of each section."""
    return {
        'robot': {
            'half_width': 0.25,
            'wheelbase': 0.5,
            'max_steering_deg': 30,
            's_max': 1.0,
            'cycle_time': 3.0,
            **(robot or {}),
        },
        'camera': {
            'focal_length_px': 400,
            'baseline': 0.3,
            'image_width': 640,
            'image_height': 480,
            'height': 1.0,
            'pan_limit_deg': 90,
            **(camera or {}),
        },
        'noise': {
            'sigma_s': 0.1,
            'sigma_steering_deg': 3,
            'sigma_pan_deg': 0,
            'sigma_pixel': 1,
            'truncate_sigma': 3,
            **(noise or {}),
        },
    }


if TYPE_CHECKING:
    _SafeLoader = yaml.SafeLoader
else:  # libyaml's parser when PyYAML has it: a file nested 3000 deep is refused in 2 ms, not 1 s
    _SafeLoader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


class _StrictLoader(_SafeLoader):
    """``yaml.SafeLoader`` (libyaml's parser when present) that refuses a repeated mapping key
    (the last one would win silently) and reports a value it cannot construct (a 13th month,
    ``!!int 0x``) as a YAML error at its line, instead of letting ValueError escape."""

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)
        except (ValueError, TypeError, OverflowError) as exc:
            raise yaml.constructor.ConstructorError(
                None, None, f'cannot read {node.value!r:.40}: {exc}', node.start_mark
            ) from None

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, yaml.MappingNode):
            seen: set[Any] = set()
            for key_node, _ in node.value:
                if isinstance(key_node, yaml.ScalarNode):
                    key = self.construct_object(key_node, deep=deep)
                    if key in seen:
                        raise yaml.constructor.ConstructorError(
                            None, None, f'repeated key {_key_text(key)}', key_node.start_mark
                        )
                    seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file; raise ScenarioError naming file, key and problem."""
    p = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ScenarioError(p, '(file)', f'cannot read: {exc.strerror or exc}') from None
    try:
        text = raw.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            p, '(file)', f'not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})'
        ) from None
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 -- a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f'line {mark.line + 1}, column {mark.column + 1}' if mark else 'somewhere'
        problem = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        problem = ' '.join(str(problem).split())
        raise ScenarioError(p, '(yaml)', f'not valid YAML at {where}: {problem}') from None
    except RecursionError:
        raise ScenarioError(p, '(yaml)', 'not valid YAML: nested too deeply') from None
    return parse_scenario(data, p)


def parse_scenario(data: Any, path: str = '<scenario>') -> Scenario:
    """Validate an already-parsed scenario mapping (see :func:`load_scenario`)."""
    r = _Reader(path)
    if data is None:
        raise r.fail(TOP_KEY, f'the file is empty (expected a mapping with keys {sorted(_TOP)})')
    top = r.mapping(data, TOP_KEY, _TOP)

    name = top['name']
    if not isinstance(name, str) or not name.strip():
        raise r.fail('name', f'expected a non-empty string, got {_kind(name)}')

    rb = r.mapping(top['robot'], 'robot', _ROBOT)
    robot = Robot(
        half_width=r.positive(rb['half_width'], 'robot.half_width', MAX_LENGTH),
        wheelbase=r.positive(rb['wheelbase'], 'robot.wheelbase', MAX_LENGTH),
        max_steering=math.radians(
            r.number(
                rb['max_steering_deg'],
                'robot.max_steering_deg',
                lambda v: 0 < v < 90,
                'in (0, 90)',
            )
        ),
        s_max=r.positive(rb['s_max'], 'robot.s_max', MAX_LENGTH),
        cycle_time=r.positive(rb['cycle_time'], 'robot.cycle_time', MAX_CYCLE_TIME),
    )

    cm = r.mapping(top['camera'], 'camera', _CAMERA)
    camera = Camera(
        focal_length_px=r.positive(
            cm['focal_length_px'], 'camera.focal_length_px', MAX_FOCAL_LENGTH
        ),
        baseline=r.positive(cm['baseline'], 'camera.baseline', MAX_LENGTH),
        image_width=r.integer(cm['image_width'], 'camera.image_width', 16, MAX_IMAGE_SIZE),
        image_height=r.integer(cm['image_height'], 'camera.image_height', 16, MAX_IMAGE_SIZE),
        height=r.positive(cm['height'], 'camera.height', MAX_LENGTH),
        pan_limit=math.radians(
            r.number(
                cm['pan_limit_deg'], 'camera.pan_limit_deg', lambda v: 0 <= v <= 180, 'in [0, 180]'
            )
        ),
    )

    nz = r.mapping(top['noise'], 'noise', _NOISE)
    trunc = nz['truncate_sigma']
    noise = Noise(
        sigma_s=r.non_negative(nz['sigma_s'], 'noise.sigma_s', MAX_LENGTH),
        sigma_steering=math.radians(
            r.non_negative(nz['sigma_steering_deg'], 'noise.sigma_steering_deg', MAX_SIGMA_DEG)
        ),
        sigma_pan=math.radians(
            r.non_negative(nz['sigma_pan_deg'], 'noise.sigma_pan_deg', MAX_SIGMA_DEG)
        ),
        sigma_pixel=r.non_negative(nz['sigma_pixel'], 'noise.sigma_pixel', MAX_SIGMA_PIXEL),
        truncate_sigma=None
        if trunc is None
        else r.positive(trunc, 'noise.truncate_sigma', MAX_TRUNCATE_SIGMA),
    )

    st = r.mapping(top['start'], 'start', {'x', 'y', 'theta_deg'})
    start = Pose2D(
        x=r.number(st['x'], 'start.x'),
        y=r.number(st['y'], 'start.y'),
        theta=math.radians(r.number(st['theta_deg'], 'start.theta_deg')),
    )
    gl = r.mapping(top['goal'], 'goal', {'x', 'y'})
    goal = (r.number(gl['x'], 'goal.x'), r.number(gl['y'], 'goal.y'))

    obstacles: list[tuple[tuple[float, float], ...]] = []
    for i, poly in enumerate(r.sequence(top['obstacles'], 'obstacles')):
        key = f'obstacles[{i}]'
        verts = r.sequence(poly, key, min_len=3)
        pts: list[tuple[float, float]] = []
        for j, v in enumerate(verts):
            vk = f'{key}[{j}]'
            pair = r.sequence(v, vk)
            if len(pair) != 2:
                raise r.fail(vk, f'expected a vertex [x, y], got {len(pair)} values')
            pts.append((r.number(pair[0], vk + '[0]'), r.number(pair[1], vk + '[1]')))
        shape = Polygon(pts)
        degenerate = not shape.area > _DEGENERATE * shape.length**2
        if degenerate and _collinear(pts):
            raise r.fail(key, 'polygon has zero area (collinear or repeated vertices)')
        if not shape.is_valid:
            from shapely.validation import explain_validity

            raise r.fail(key, f'polygon is not simple: {explain_validity(shape)}')
        if degenerate:
            raise r.fail(key, f'polygon has almost zero area ({shape.area:.3g} m^2)')
        obstacles.append(tuple(pts))

    landmarks: list[Landmark] = []
    seen: dict[int, int] = {}
    for i, lm in enumerate(r.sequence(top['landmarks'], 'landmarks')):
        key = f'landmarks[{i}]'
        m = r.mapping(lm, key, _LANDMARK)
        lid = r.integer(m['id'], key + '.id', 0, MAX_LANDMARK_ID)
        if lid in seen:
            raise r.fail(key + '.id', f'landmark id {lid} already used by landmarks[{seen[lid]}]')
        seen[lid] = i
        z_min = r.non_negative(m['z_min'], key + '.z_min', MAX_HEIGHT)
        z_max = r.number(
            m['z_max'],
            key + '.z_max',
            functools.partial(operator.lt, z_min),  # v > z_min
            f'> z_min ({z_min})',
            MAX_HEIGHT,
        )
        landmarks.append(
            Landmark(lid, r.number(m['x'], key + '.x'), r.number(m['y'], key + '.y'), z_min, z_max)
        )

    scenario = Scenario(
        name=name.strip(),
        path=path,
        robot=robot,
        camera=camera,
        noise=noise,
        start=start,
        goal=goal,
        obstacles=tuple(obstacles),
        landmarks=tuple(landmarks),
    )
    regions = scenario.obstacle_regions()
    if regions:
        grown = unary_union(regions)
        for key, (px, py) in (('start', (start.x, start.y)), ('goal', goal)):
            if grown.intersects(Point(px, py)):
                idx = next(i for i, g in enumerate(regions) if g.intersects(Point(px, py)))
                raise r.fail(
                    key,
                    f'({px:g}, {py:g}) lies inside the obstacle region of obstacles[{idx}] '
                    f'(the obstacle grown by robot.half_width = {robot.half_width:g} m)',
                )
    return scenario
