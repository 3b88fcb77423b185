"""Each package.xml declares its runtime dependencies by rosdep key, checked against requirements.txt.

On a full ROS 2 install ``rosdep install --from-paths src`` then ``colcon
build`` must be the whole set-up (issue 19). The keys are ros/rosdistro's
(``rosdep/python.yaml``, master of 2026-08-22, commit 662921b) except
where it has none: those are defined in this repository's
``rosdep/tankcar.yaml``.
"""
from __future__ import annotations

import ast
import re
import xml.etree.ElementTree as ET

import pytest
import yaml
from rosutil import PACKAGES, REPO

#: requirements.txt distribution -> (import name, rosdep key).
REQUIREMENT_KEYS: dict[str, tuple[str, str]] = {
    'ros-rclpy': ('rclpy', 'rclpy'),
    'ros-std-msgs': ('std_msgs', 'std_msgs'),
    'ros-sensor-msgs': ('sensor_msgs', 'sensor_msgs'),
    'ros-rosgraph-msgs': ('rosgraph_msgs', 'rosgraph_msgs'),
    'ros-builtin-interfaces': ('builtin_interfaces', 'builtin_interfaces'),
    'ros-diagnostic-msgs': ('diagnostic_msgs', 'diagnostic_msgs'),
    'ros-ament-index-python': ('ament_index_python', 'ament_index_python'),
    'numpy': ('numpy', 'python3-numpy'),
    'scipy': ('scipy', 'python3-scipy'),
    'numba': ('numba', 'python3-numba'),
    'control': ('control', 'python-control-pip'),         # rosdistro pip key
    'rosbags': ('rosbags', 'python3-rosbags-pip'),        # rosdistro pip key
    'matplotlib': ('matplotlib', 'python3-matplotlib'),
    'PyYAML': ('yaml', 'python3-yaml'),
    'dask': ('dask', 'python3-dask-pip'),                 # rosdep/tankcar.yaml
    'distributed': ('distributed', 'python3-distributed-pip'),  # rosdep/tankcar.yaml
    'psutil': ('psutil', 'python3-psutil'),
}
#: requirements that are no runtime dependency of a package, and why.
NOT_RUNTIME: dict[str, str] = {
    'ros-rmw-fastrtps-cpp': 'the middleware: whichever rmw the ROS install provides',
    'colcon-common-extensions': 'build tool',
    'pytest': 'test (python3-pytest test_depend)', 'mcap': 'test: bag cross-check',
    'mcap-ros2-support': 'test: bag cross-check', 'hypothesis': 'test',
    'pytest-timeout': 'test', 'ruff': 'lint',
}
#: pip keys that ros/rosdistro's rosdep/python.yaml defines (the rest must be ours).
ROSDISTRO_PIP_KEYS = {'python-control-pip', 'python3-rosbags-pip'}


def _requirements() -> list[str]:
    names = []
    for line in (REPO / 'requirements.txt').read_text().splitlines():
        line = line.split('#')[0].strip()
        if line:
            names.append(re.split(r'[=<>!~\[ ]', line)[0])
    return names


def _depends(pkg: str) -> dict[str, set[str]]:
    root = ET.parse(REPO / 'src' / pkg / 'package.xml').getroot()
    out: dict[str, set[str]] = {'exec': set(), 'test': set()}
    for tag in ('depend', 'exec_depend', 'test_depend'):
        for el in root.iter(tag):
            out['test' if tag == 'test_depend' else 'exec'].add(el.text.strip())
    return out


def _imports(paths) -> set[str]:
    names: set[str] = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {a.name.split('.')[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split('.')[0])
    return names


def test_every_requirement_is_mapped_to_a_rosdep_key_or_explained():
    unmapped = [r for r in _requirements() if r not in REQUIREMENT_KEYS and r not in NOT_RUNTIME]
    assert not unmapped, f'requirements.txt entries without a rosdep key here: {unmapped}'
    assert not set(REQUIREMENT_KEYS) & set(NOT_RUNTIME)


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_declares_every_dependency_its_code_imports(pkg):
    imported = _imports(sorted((REPO / 'src' / pkg / pkg).rglob('*.py')))
    declared = _depends(pkg)['exec']
    by_import = {module: key for module, key in REQUIREMENT_KEYS.values()}
    missing = sorted(by_import[m] for m in imported if m in by_import and by_import[m] not in declared)
    assert not missing, f'{pkg}/package.xml lacks exec_depend {missing}'
    ours = {p for p in PACKAGES if p != pkg and p in imported}
    assert ours <= declared, f'{pkg}/package.xml lacks our packages {sorted(ours - declared)}'


def test_requirements_used_only_by_tests_are_test_depends():
    src = _imports((REPO / 'src').rglob('*.py'))
    tests = _imports((REPO / 'tests').rglob('*.py'))
    test_depends = set().union(*(_depends(p)['test'] for p in PACKAGES))
    for requirement, (module, key) in REQUIREMENT_KEYS.items():
        if module in tests and module not in src:
            assert key in test_depends, f'{requirement} is used by the tests only: test_depend {key}'


def test_pip_keys_are_rosdistros_or_defined_in_the_repository_rosdep_file():
    ours = yaml.safe_load((REPO / 'rosdep' / 'tankcar.yaml').read_text())
    declared = set().union(*(_depends(p)['exec'] | _depends(p)['test'] for p in PACKAGES))
    for key in sorted(k for k in declared if k.endswith('-pip')):
        assert key in ROSDISTRO_PIP_KEYS or key in ours, f'rosdep key {key} is defined nowhere'
    for key, rules in ours.items():
        assert key not in ROSDISTRO_PIP_KEYS
        assert key in declared, f'rosdep/tankcar.yaml defines {key}, which no package uses'
        pip_names = {n for os_rule in rules.values() for n in os_rule['pip']['packages']}
        assert pip_names <= set(_requirements()), f'{key}: {pip_names} not in requirements.txt'
