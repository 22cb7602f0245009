"""Package hygiene: the library imports no rclpy; installed executables start and stop cleanly."""

from __future__ import annotations

import pkgutil
import shutil
import signal
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

import sim_nodes
import viewplan_ros

REPO = Path(__file__).resolve().parents[1]
# Modules allowed to import rclpy: the nodes, the node plumbing, the bringup script, and the
# message conversions at the node boundary (ros_*.py).
ROS_MODULES = ('_node', 'node_common', 'bringup', 'ros_')


def library_modules() -> list[str]:
    """Every module of the two packages that is not a node or a ROS boundary module."""
    out = []
    for pkg in (viewplan_ros, sim_nodes):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):
            leaf = info.name.rsplit('.', 1)[-1]
            if not any(leaf.endswith(m) or leaf.startswith(m) for m in ROS_MODULES):
                out.append(info.name)
    return sorted(out)


# The project's first design draft lived outside the repository (next to the work tree). A
# user's clone does not have it, so no tracked file may point to it; the repository's own docs
# (docs/interfaces.md, the README) are the contract. Spelled in pieces so that this file does
# not match itself.
OUT_OF_TREE = ('DESIGN' + '.md', '..' + '/shared')


def tracked_files() -> list[Path]:
    """Every file ``git ls-files`` lists for the checkout (skip outside a git checkout)."""
    if not (REPO / '.git').exists() or shutil.which('git') is None:
        pytest.skip('not a git checkout (or no git): there are no tracked files to check')
    result = subprocess.run(
        ['git', 'ls-files', '-z'], cwd=REPO, capture_output=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stderr.decode(errors='replace')
    names = result.stdout.decode('utf-8', errors='surrogateescape').split('\0')
    return [REPO / name for name in names if name]


def test_no_tracked_file_points_outside_the_repository() -> None:
    """No tracked file mentions the out-of-tree design draft or the directory it lives in."""
    files = tracked_files()
    assert REPO / 'README.md' in files
    hits = []
    for path in files:
        if not path.is_file():  # deleted in the work tree but not yet in git
            continue
        text = path.read_bytes().decode('utf-8', errors='replace')
        for number, line in enumerate(text.splitlines(), 1):
            found = [s for s in OUT_OF_TREE if s in line]
            if found:
                hits.append(f'{path.relative_to(REPO)}:{number}: {found}: {line.strip()[:120]}')
    assert not hits, (
        'tracked files point outside the repository (cite docs/interfaces.md or the README '
        'instead):\n' + '\n'.join(hits)
    )


def test_library_imports_without_rclpy() -> None:
    """Importing every library module leaves rclpy out of sys.modules."""
    modules = library_modules()
    assert 'viewplan_ros.motion' in modules and 'viewplan_ros.retroactive' in modules
    code = (
        'import importlib, sys\n'
        f'for m in {modules!r}:\n'
        '    importlib.import_module(m)\n'
        "bad = sorted(k for k in sys.modules if k == 'rclpy' or k.startswith('rclpy.'))\n"
        'print(bad)\n'
        'sys.exit(1 if bad else 0)\n'
    )
    result = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, cwd=REPO, timeout=120
    )
    assert result.returncode == 0, result.stdout + result.stderr


def installed_entry_points() -> dict[str, str]:
    """console_scripts of the installed viewplan_ros distribution, name -> module:function."""
    dist = metadata.distribution('viewplan_ros')
    return {ep.name: ep.value for ep in dist.entry_points if ep.group == 'console_scripts'}


def node_modules() -> list[str]:
    """The node executables installed from this checkout (module paths)."""
    return sorted(v for v in installed_entry_points().values() if v.endswith('_node:main'))


def test_every_existing_executable_is_installed() -> None:
    """Each executable of setup.py whose module exists is installed, and no other."""
    eps = installed_entry_points()
    for name, target in eps.items():
        module = target.split(':')[0]
        assert (REPO / (module.replace('.', '/') + '.py')).is_file(), (name, target)
    assert eps.get('viewplan-bench') == 'viewplan_ros.bench:main'


@pytest.mark.parametrize('target', node_modules() or ['(none yet)'])
def test_node_executable_starts_takes_ros_args_and_exits_cleanly(target, ros_env) -> None:
    """Each node starts with --ros-args (namespace and the scenario), and SIGINT ends it with 0."""
    if target == '(none yet)':
        pytest.skip('no node implemented yet')
    module = target.split(':')[0]
    scenario = REPO / 'config' / 'scenarios' / 'corridor_8m.yaml'
    proc = subprocess.Popen(
        [
            sys.executable,
            '-m',
            module,
            '--ros-args',
            '-r',
            '__ns:=/smoke',
            '-p',
            f'scenario:={scenario}',
            '--params-file',
            str(REPO / 'config' / 'viewplan.yaml'),
        ],
        env=ros_env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        # SIGINT once the node is in the graph (started), however long its imports take on a
        # loaded machine; a signal during the imports is test_bag_integrity's start-up case
        from ros_harness import probe_node

        with probe_node(ros_env, 'smoke_probe') as (probe, spin):
            started = spin(
                lambda: (
                    proc.poll() is not None
                    or any(ns == '/smoke' for _, ns in probe.get_node_names_and_namespaces())
                ),
                60.0,
            )
        assert proc.poll() is None, f'{module} exited early:\n{proc.stdout.read()}'
        assert started, f'{module} not in the graph after 60 s'
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0, f'{module} exited {proc.returncode}:\n{out}'
        assert 'Traceback' not in out, out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
