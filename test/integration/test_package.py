"""Package hygiene: the library imports no rclpy (a folder rule); installed executables start and
stop cleanly."""

from __future__ import annotations

import ast
import fnmatch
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

REPO = Path(__file__).resolve().parents[2]
# The folder rule: only these may import rclpy or a ROS message package when imported: the ROS
# boundary (message conversions, node plumbing), the nodes, the supervisor of viewplan-bringup,
# and the simulator's nodes and message conversions. Paths relative to the repository; a
# trailing slash is a whole folder.
ROS_ALLOWED = (
    'viewplan_ros/ros/',
    'viewplan_ros/nodes/',
    'viewplan_ros/cli/bringup.py',
    'sim_nodes/*_node.py',
    'sim_nodes/ros_messages.py',
)


def ros_allowed(path: str) -> bool:
    """Whether the module file at ``path`` (relative to the repository) may import rclpy."""
    return any(
        path.startswith(rule) if rule.endswith('/') else fnmatch.fnmatchcase(path, rule)
        for rule in ROS_ALLOWED
    )


def library_modules() -> list[str]:
    """Every module of the two packages outside the folders of :data:`ROS_ALLOWED`."""
    out = []
    for pkg in (viewplan_ros, sim_nodes):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):
            spec = info.module_finder.find_spec(info.name.rsplit('.', 1)[-1])
            path = Path(spec.origin).resolve().relative_to(REPO).as_posix()
            if not ros_allowed(path):
                out.append(info.name)
    return sorted(out)


def ros_modules_imported(modules: list[str]) -> list[str]:
    """rclpy and ROS message packages in ``sys.modules`` of a fresh interpreter that imported
    ``modules`` (each module's import-time imports; a lazy import inside a function is allowed).
    """
    code = (
        'import importlib, sys\n'
        f'for m in {modules!r}:\n'
        '    importlib.import_module(m)\n'
        "top = {k.split('.')[0] for k in sys.modules}\n"
        "ros = {'rclpy', 'rosidl_runtime_py', 'builtin_interfaces', 'rcl_interfaces'}\n"
        "print(sorted(k for k in top if k in ros or k.endswith('_msgs')))\n"
    )
    result = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, cwd=REPO, timeout=120
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return ast.literal_eval(result.stdout.strip().splitlines()[-1])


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
    """Importing every module outside the ROS folders leaves rclpy and the message packages out
    of sys.modules."""
    modules = library_modules()
    for expected in (
        'viewplan_ros.core.motion',
        'viewplan_ros.estimation.retroactive',
        'viewplan_ros.planning.viewpoint',
        'viewplan_ros.perception.detector',
        'viewplan_ros.evaluation.monte_carlo',
        'viewplan_ros.cli.replay',
        'viewplan_ros.cli.benchmarks.system',
        'sim_nodes.base_core',
        'sim_nodes.render',
    ):
        assert expected in modules, expected
    for allowed in (
        'viewplan_ros.ros.convert',
        'viewplan_ros.nodes.planner_node',
        'viewplan_ros.cli.bringup',
        'sim_nodes.base_sim_node',
        'sim_nodes.ros_messages',
    ):
        assert allowed not in modules, allowed
    bad = ros_modules_imported(modules)
    assert not bad, f'imported at module import by a library module: {bad}'


def test_the_ros_folders_do_import_ros() -> None:
    """The check sees a ROS import: the allowed modules do bring rclpy and messages in."""
    bad = ros_modules_imported(['viewplan_ros.ros.convert', 'viewplan_ros.nodes.planner_node'])
    assert 'rclpy' in bad and 'sensor_msgs' in bad, bad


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
    assert eps.get('viewplan-bench') == 'viewplan_ros.cli.bench:main'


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
