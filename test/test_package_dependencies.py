"""package.xml: every rosdep key resolves in ros/rosdistro and every import is declared.

test/data/rosdep_keys.yaml (made by scripts/rosdep_keys.py from a ros/rosdistro checkout,
which refuses a key rosdistro does not define) records where each key is defined and which
Python modules it provides. ``rosdep install --from-paths src`` on the bench fails on the
first unknown key, so a key missing from that list fails here first.
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
KEYS_FILE = ROOT / 'test' / 'data' / 'rosdep_keys.yaml'
REGENERATE = 'python3 scripts/rosdep_keys.py <checkout of ros/rosdistro>'
ROSDISTRO_FILES = {'jazzy/distribution.yaml', 'rosdep/base.yaml', 'rosdep/python.yaml'}
RUN_TAGS = ('depend', 'exec_depend')
TEST_TAGS = RUN_TAGS + ('test_depend',)


def package_dependencies() -> dict[str, set[str]]:
    root = ET.parse(ROOT / 'package.xml').getroot()
    out: dict[str, set[str]] = {}
    for element in root:
        if element.tag.endswith('depend') and element.text:
            out.setdefault(element.tag, set()).add(element.text.strip())
    return out


@pytest.fixture(scope='module')
def keys() -> dict[str, dict]:
    return yaml.safe_load(KEYS_FILE.read_text(encoding='utf-8'))['keys']


def imported_modules(*folders: str) -> dict[str, set[str]]:
    """{top-level module: files} of every absolute import under the folders (any import,
    also inside functions and try blocks: each is needed on some path)."""
    out: dict[str, set[str]] = {}
    for folder in folders:
        for path in sorted((ROOT / folder).rglob('*.py')):
            tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    out.setdefault(name.split('.')[0], set()).add(
                        str(path.relative_to(ROOT)))
    return out


def third_party(modules: dict[str, set[str]], local: set[str]) -> dict[str, set[str]]:
    return {m: files for m, files in modules.items()
            if m not in sys.stdlib_module_names and m not in local}


def test_every_key_of_package_xml_resolves_in_rosdistro(keys):
    declared = set().union(*package_dependencies().values())
    unknown = sorted(declared - set(keys))
    assert not unknown, (f'package.xml keys not verified against ros/rosdistro: {unknown}; '
                         f'rosdep cannot install an unknown key. Run {REGENERATE}')
    stale = sorted(set(keys) - declared)
    assert not stale, f'{KEYS_FILE.name} lists keys package.xml no longer has: {stale}; ' \
                      f'run {REGENERATE}'
    for key, facts in keys.items():
        assert facts['defined_in'] in ROSDISTRO_FILES, key
        assert facts['ubuntu_noble'].split(':')[0] in ('apt', 'pip'), key


def test_the_keys_the_issue_names(keys):
    deps = package_dependencies()
    assert 'mcap-ros2-support' in deps['exec_depend']
    assert keys['mcap-ros2-support'] == {'defined_in': 'rosdep/python.yaml',
                                         'ubuntu_noble': 'pip: mcap-ros2-support',
                                         'imports': ['mcap_ros2', 'mcap']}
    for gone in ('python3-mcap-pip', 'python3-mcap-ros2-support-pip'):
        assert gone not in set().union(*deps.values())
    assert {'launch', 'launch_ros', 'ament_index_python', 'rcl_interfaces',
            'builtin_interfaces'} <= deps['exec_depend']


def test_every_import_of_the_package_is_declared(keys):
    """scan_ros/ and the launch files need only what package.xml makes rosdep install."""
    deps = package_dependencies()
    provided = {m for tag in RUN_TAGS for key in deps.get(tag, ())
                for m in keys.get(key, {}).get('imports', [])}
    modules = third_party(imported_modules('scan_ros', 'launch'), {'scan_ros'})
    assert {'rclpy', 'cv2', 'launch_ros'} <= set(modules)       # the walk sees the imports
    missing = {m: sorted(files)[:3] for m, files in modules.items() if m not in provided}
    assert not missing, f'imported but not declared as exec_depend in package.xml: {missing}'


def test_every_import_of_the_tests_is_declared(keys):
    deps = package_dependencies()
    provided = {m for tag in TEST_TAGS for key in deps.get(tag, ())
                for m in keys.get(key, {}).get('imports', [])}
    helpers = {p.stem for p in (ROOT / 'test').glob('*.py')}
    modules = third_party(imported_modules('test'), {'scan_ros'} | helpers)
    missing = {m: sorted(files)[:3] for m, files in modules.items() if m not in provided}
    assert not missing, f'imported by the tests but not in package.xml: {missing}'


def test_dev_environment_tests_the_bench_dynamixel_sdk(keys):
    """dev.sh runs the driver tests again with the dynamixel_sdk that apt has on the bench."""
    bench = keys['dynamixel_sdk']['version'].split('-')[0]           # e.g. 4.0.3-1 -> 4.0.3
    dev_sh = (ROOT / 'scripts' / 'dev.sh').read_text(encoding='utf-8')
    assert f'BENCH_DYNAMIXEL_SDK={bench}' in dev_sh, (
        f'rosdistro releases dynamixel_sdk {bench}; scripts/dev.sh tests another version')
