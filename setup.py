"""ament_python package definition for viewplan_ros (also installable with plain pip)."""

from __future__ import annotations

from pathlib import Path

from setuptools import setup

PACKAGE = 'viewplan_ros'
HERE = Path(__file__).resolve().parent

# Every executable (docs/interfaces.md "Nodes", README "Commands"), as ``name -> module:function``.
# An executable is installed only once its module exists, so a fresh checkout never ships an
# entry point that cannot start.
EXECUTABLES = {
    # nodes: `ros2 run viewplan_ros <name>`
    'base_sim': 'sim_nodes.base_sim_node:main',
    'stereo_camera_sim': 'sim_nodes.stereo_camera_sim_node:main',
    'segment_detector': 'viewplan_ros.nodes.segment_detector_node:main',
    'localizer': 'viewplan_ros.nodes.localizer_node:main',
    'planner': 'viewplan_ros.nodes.planner_node:main',
    'fault_relay': 'viewplan_ros.nodes.fault_relay_node:main',
    'bringup': 'viewplan_ros.cli.bringup_cli:console',
    # command-line tools (also `ros2 run viewplan_ros viewplan-<name>`)
    'viewplan-bringup': 'viewplan_ros.cli.bringup_cli:console',
    'viewplan-evaluate': 'viewplan_ros.evaluation.monte_carlo:main',
    'viewplan-plan': 'viewplan_ros.cli.plan:main',
    'viewplan-replay': 'viewplan_ros.cli.replay:main',
    'viewplan-bench': 'viewplan_ros.cli.bench:main',
    'viewplan-sweep': 'viewplan_ros.cli.sweep:cli_main',
}


def _available(target: str) -> bool:
    module = target.split(':', 1)[0]
    return (HERE / (module.replace('.', '/') + '.py')).is_file()


def _config_files() -> list[tuple[str, list[str]]]:
    """config/ (parameter files and scenarios) into share/viewplan_ros/config/..."""
    out: dict[str, list[str]] = {}
    for f in sorted((HERE / 'config').rglob('*')):
        if f.is_file():
            rel = f.relative_to(HERE)
            out.setdefault(str(Path('share', PACKAGE, rel.parent)), []).append(str(rel))
    return sorted(out.items())


setup(
    name=PACKAGE,
    version='0.1.0',
    # the package, its layers (viewplan_ros.core, ..., viewplan_ros.cli.benchmarks) and sim_nodes
    packages=[PACKAGE, 'sim_nodes']
    + sorted(
        '.'.join(p.parent.relative_to(HERE).parts) for p in (HERE / PACKAGE).rglob('*/__init__.py')
    ),
    # PEP 561: the packages carry their type hints
    package_data={PACKAGE: ['py.typed'], 'sim_nodes': ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        *_config_files(),
    ],
    # ROS itself (rclpy and the message packages) is deliberately *not* listed: on a machine with
    # ROS from apt, pip must not pull ROS wheels over it. Pip-only users get them pinned from
    # requirements.lock (see README, "Quick start").
    install_requires=[
        'numpy',
        'scipy',
        'shapely',
        'pyyaml',
        'filterpy',
        'opencv-python-headless',
        'matplotlib',
        'rosbags',
        'tqdm',
    ],
    zip_safe=True,
    maintainer='viewplan_ros maintainers',
    maintainer_email='viewplan@example.org',
    description='On-line viewpoint and motion planning for visual navigation under uncertainty',
    license='Apache-2.0',
    python_requires='>=3.11',
    tests_require=['pytest', 'hypothesis'],
    entry_points={
        'console_scripts': [
            f'{name} = {target}' for name, target in EXECUTABLES.items() if _available(target)
        ],
    },
)
