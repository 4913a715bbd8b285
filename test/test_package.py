"""The README's bench lines, as written: colcon builds the package into a workspace, the
workspace's setup.bash sources, and ``ros2 run`` finds every executable in lib/scan_ros.

The development environment has colcon with the extensions apt's colcon has on the bench
(requirements.txt); only the lines that need the bench's apt ROS (``source /opt/ros/...``,
``rosdep install``) and the nodes that run until stopped are left out. ``ros2`` itself is
not installable here: a shell function does what ``ros2 run PKG EXE`` does (look the
package's prefix up in the ament index and run lib/PKG/EXE).
"""

import ast
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROS2_RUN = r'''
ros2() {
  [ "$1" = run ] || { echo "only 'ros2 run' here" >&2; return 2; }
  local prefix
  prefix=$(python3 -c 'import sys
from ament_index_python.packages import get_package_prefix
print(get_package_prefix(sys.argv[1]))' "$2") || return 1
  "$prefix/lib/$2/$3" "${@:4}"
}
'''


def console_scripts() -> list[str]:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return [ast.literal_eval(e).split('=')[0].strip() for e in value.elts]
    raise AssertionError('no console_scripts in setup.py')


def readme_bench_lines() -> list[str]:
    """The command lines of the README's 'On the bench' block."""
    text = (ROOT / 'README.md').read_text(encoding='utf-8')
    section = text[text.index('## On the bench'):]
    block = re.search(r'```bash\n(.*?)```', section, re.S)
    assert block, 'README: no bash block under "On the bench"'
    return [line.strip() for line in block.group(1).splitlines() if line.strip()]


def test_package_xml_is_format_3_ament_python():
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'scan_ros'
    assert root.find('export/build_type').text == 'ament_python'
    assert root.findtext('license') == 'Apache-2.0'
    assert 'Apache License' in (ROOT / 'LICENSE').read_text(encoding='utf-8')[:200]


def _copy_source(dest: Path) -> None:
    """The files a clone has (tracked, plus new ones not ignored) into dest."""
    listed = subprocess.run(['git', 'ls-files', '-z', '--cached', '--others',
                             '--exclude-standard'], cwd=ROOT, capture_output=True, timeout=60)
    if listed.returncode != 0:
        pytest.fail(f'git ls-files failed: {listed.stderr.decode().strip()}')
    for name in listed.stdout.decode().split('\0'):
        source = ROOT / name
        if name and source.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / name)


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    lines = readme_bench_lines()
    build = [line for line in lines if line.startswith('colcon ')]
    source = [line for line in lines if line.startswith('source install/')]
    run = [line for line in lines if line.startswith('ros2 run scan_ros scan_model')]
    assert build and source and run, f'README bench lines changed: {lines}'
    ws = tmp_path_factory.mktemp('scan_ws')
    (ws / 'src' / 'scan_ros').mkdir(parents=True)
    _copy_source(ws / 'src' / 'scan_ros')
    script = '\n'.join([
        'set -e', ROS2_RUN, 'colcon list', *build, *source,
        'echo "AMENT_PREFIX_PATH=$AMENT_PREFIX_PATH"',
        'python3 -c "import scan_ros; print(\'MODULE=\' + scan_ros.__file__)"',
        *run]) + '\n'
    env = dict(os.environ)
    env['PATH'] = f'{Path(sys.executable).parent}{os.pathsep}{env.get("PATH", "")}'
    for var in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'PYTHONPATH'):
        env.pop(var, None)       # only what the workspace's setup.bash provides
    env['AMENT_PREFIX_PATH'] = str(Path(sys.executable).parent.parent)   # the "apt ROS"
    done = subprocess.run(['bash', '-c', script], cwd=ws, capture_output=True, text=True,
                          env=env, timeout=300)
    return ws, done


def test_readme_colcon_lines_build_and_source(workspace):
    ws, done = workspace
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert re.search(r'^scan_ros\s+src/scan_ros\s+\(ros\.ament_python\)$', done.stdout, re.M)
    assert 'Summary: 1 package finished' in done.stdout
    install = ws / 'install'
    prefix = install / 'scan_ros'
    assert (install / 'setup.bash').is_file()
    assert f'AMENT_PREFIX_PATH={prefix}' in done.stdout       # sourced: the package first
    module = re.search(r'^MODULE=(.*)$', done.stdout, re.M).group(1)
    assert Path(module).is_relative_to(prefix), f'scan_ros imported from {module}'


def test_ros2_run_finds_the_installed_scan_model(workspace):
    _, done = workspace
    assert done.returncode == 0, done.stderr[-3000:]
    assert re.search(r'bending angle.*deg', done.stdout, re.I), done.stdout[-2000:]


def test_every_executable_and_data_file_is_installed(workspace):
    ws, done = workspace
    assert done.returncode == 0, done.stderr[-3000:]
    prefix = ws / 'install' / 'scan_ros'
    lib = prefix / 'lib' / 'scan_ros'
    for script in console_scripts():
        assert (lib / script).is_file() and os.access(lib / script, os.X_OK), \
            f'{script} not installed in lib/scan_ros'
    share = prefix / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'scan_ros').exists()
    assert (share / 'scan_ros' / 'package.xml').exists()
    assert (share / 'scan_ros' / 'config' / 'scan_manipulator.yaml').exists()
    assert (share / 'scan_ros' / 'launch' / 'scan_bench.launch.py').exists()
    for installed in ('config/virtual_bench.yaml', 'launch/scan_sim.launch.py',
                      'launch/scan_view.launch.py', 'urdf/scan_manipulator.urdf',
                      'rviz/scan_view.rviz'):
        assert (share / 'scan_ros' / installed).is_file(), installed
