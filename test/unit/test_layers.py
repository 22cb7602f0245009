"""The layers import only what their ``__init__`` docstrings say they may.

Every ``import`` in every module, at the top or inside a function, is read with ``ast`` (nothing
is imported). The rclpy boundary is ``test/integration/test_package.py``'s; this is the rule
between the package's own layers: a change that makes ``core`` reach into ``planning`` (or
``perception`` into ``estimation``) fails here, and either the change or the layer's docstring
and this table must change with it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LIBRARY = {'core', 'estimation', 'perception', 'planning'}
# layer -> the other layers (or sim_nodes modules) it may import
ALLOWED: dict[str, set[str]] = {
    'core': set(),
    'estimation': {'core'},
    'perception': {'core'},
    'planning': {'core', 'estimation'},
    'evaluation': LIBRARY | {'sim_nodes.render'},
    'ros': LIBRARY,
    'nodes': LIBRARY | {'evaluation', 'ros'},
    'cli': LIBRARY | {'evaluation', 'ros', 'nodes', 'sim_nodes'},
    'sim_nodes': {'core', 'ros'},
}


def _layer(path: Path) -> str:
    rel = path.relative_to(ROOT).parts
    return 'sim_nodes' if rel[0] == 'sim_nodes' else rel[1]


def _targets(tree: ast.AST) -> set[str]:
    """The layers (``viewplan_ros.<layer>``) and sim_nodes modules a module imports."""
    out: set[str] = set()
    for node in ast.walk(tree):
        modules: list[str] = []
        if isinstance(node, ast.Import):
            modules = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module in ('viewplan_ros', 'sim_nodes'):
                modules = [f'{node.module}.{a.name}' for a in node.names]
            else:
                modules = [node.module]
        for name in modules:
            parts = name.split('.')
            if parts[0] == 'viewplan_ros' and len(parts) > 1:
                out.add(parts[1])
            elif parts[0] == 'sim_nodes':
                out.add('.'.join(parts[:2]))
    return out


def _modules() -> list[Path]:
    files = sorted((ROOT / 'viewplan_ros').glob('*/**/*.py')) + sorted(
        (ROOT / 'sim_nodes').glob('*.py')
    )
    return [p for p in files if p.parent.name != '__pycache__']


def _allowed(layer: str, target: str) -> bool:
    if target == layer or (layer == 'sim_nodes' and target.startswith('sim_nodes')):
        return True
    allowed = ALLOWED[layer]
    return target in allowed or (target.startswith('sim_nodes') and 'sim_nodes' in allowed)


@pytest.mark.parametrize('path', _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_module_imports_only_its_allowed_layers(path: Path) -> None:
    layer = _layer(path)
    assert layer in ALLOWED, f'{path}: layer {layer!r} is not in the table of test_layers.py'
    wrong = sorted(t for t in _targets(ast.parse(path.read_text())) if not _allowed(layer, t))
    assert not wrong, f'{path.relative_to(ROOT)} ({layer}) imports {wrong}'


def test_the_rule_catches_a_planted_import() -> None:
    tree = ast.parse('def f():\n    from viewplan_ros.planning import viewpoint\n')
    assert not _allowed('core', next(iter(_targets(tree))))
    tree = ast.parse('from sim_nodes import base_core\n')
    assert _targets(tree) == {'sim_nodes.base_core'}
    assert not _allowed('evaluation', 'sim_nodes.base_core')
    assert _allowed('evaluation', 'sim_nodes.render')


def test_every_layer_is_a_folder_with_a_docstring() -> None:
    folders = {p.name for p in (ROOT / 'viewplan_ros').iterdir() if (p / '__init__.py').is_file()}
    assert folders == set(ALLOWED) - {'sim_nodes'}
    for name in folders:
        doc = ast.get_docstring(
            ast.parse((ROOT / 'viewplan_ros' / name / '__init__.py').read_text())
        )
        assert doc and 'import' in doc.lower(), f'viewplan_ros/{name}/__init__.py: no import rule'
