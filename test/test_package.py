"""The package builds with colcon as an ament_python package and installs every executable."""

import ast
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def console_scripts() -> list[str]:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return [ast.literal_eval(e).split('=')[0].strip() for e in value.elts]
    raise AssertionError('no console_scripts in setup.py')


def test_package_xml_is_format_3_ament_python():
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'scan_ros'
    assert root.find('export/build_type').text == 'ament_python'
    deps = {e.text for e in root.findall('exec_depend')}
    assert {'rclpy', 'sensor_msgs', 'dynamixel_sdk', 'python3-serial', 'python3-opencv'} <= deps


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        colcon = Path(shutil.which('colcon') or 'colcon')
    ws = tmp_path_factory.mktemp('ws')
    src = ws / 'src' / 'scan_ros'
    src.mkdir(parents=True)
    for name in ('package.xml', 'setup.py', 'setup.cfg', 'README.md'):
        if (ROOT / name).exists():
            shutil.copy(ROOT / name, src / name)
    for name in ('resource', 'scan_ros', 'config', 'launch', 'urdf', 'rviz'):
        if (ROOT / name).exists():
            shutil.copytree(ROOT / name, src / name,
                            ignore=shutil.ignore_patterns('__pycache__', '*.egg-info'))
    env = dict(os.environ)
    listing = subprocess.run([str(colcon), 'list'], cwd=ws, capture_output=True, text=True,
                             env=env, timeout=120)
    build = subprocess.run([str(colcon), 'build', '--event-handlers', 'console_direct-'],
                           cwd=ws, capture_output=True, text=True, env=env, timeout=300)
    return ws, listing, build


def test_colcon_sees_ament_python(workspace):
    _, listing, _ = workspace
    assert listing.returncode == 0, listing.stderr
    assert 'scan_ros' in listing.stdout and '(ros.ament_python)' in listing.stdout


def test_colcon_build_installs_every_executable(workspace):
    ws, _, build = workspace
    assert build.returncode == 0, build.stdout + build.stderr
    lib = ws / 'install' / 'scan_ros' / 'lib' / 'scan_ros'
    for script in console_scripts():
        assert (lib / script).is_file(), f'{script} not installed in lib/scan_ros'
    share = ws / 'install' / 'scan_ros' / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'scan_ros').exists()
    assert (share / 'scan_ros' / 'config' / 'scan_manipulator.yaml').exists()
    for installed in ('config/virtual_bench.yaml', 'launch/scan_sim.launch.py',
                      'launch/scan_view.launch.py', 'urdf/scan_manipulator.urdf',
                      'rviz/scan_view.rviz'):
        assert (share / 'scan_ros' / installed).is_file(), installed
